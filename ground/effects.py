"""Truth-model effects, switched on per scenario (off by default).

Names, parameter keys and units are the effect table's (:data:`flightsw.effects.EFFECTS`,
layer ``truth``; the same table the identification, the emulator and the controller use)::

    - name: gravity_gradient                       # 3 mu / r^3  o x J o, o = r_hat in body
    - name: constant_torque                        # body-fixed torque
      parameters: {torque_Nm: [2.0e-5, 0, 0]}
    - name: inertial_torque                        # fixed in the inertial frame: C_BN torque_N
      parameters: {torque_N_Nm: [3.0e-5, -2.0e-5, 1.0e-5]}
    - name: coulomb_friction                       # per wheel (wheel: 1-based, null = all)
      wheel: 3
      parameters: {torque_Nm: 2.0e-4}
    - name: viscous_friction
      parameters: {coefficient_Nm_s_per_rad: 1.0e-7}
    - name: axis_misalignment                      # per wheel: the true spin axis in body
      wheel: 1
      parameters: {spin_axis_B: [0.6, 0.58, 0.55]}
    - name: inertia_error                          # J_true = J (satellite file) + delta_J
      parameters: {delta_J_kg_m2: [[0.0433, 0, 0], [0, 0, 0], [0, 0, 0]]}
    - name: wheel_imbalance                        # per wheel: a torque turning with the rotor
      wheel: 2
      parameters: {static_kg_m: 0.0, dynamic_kg_m2: 2.0e-7,
                   phase_rad: 0.3, position_m: [0.1, 0, 0]}   # the last two optional (0)

Wheel imbalance (Masterson et al., "Development and validation of reaction wheel disturbance
models", JSV 2002; Le, "Micro-vibration modelling and analysis of reaction wheels", 2017): on
wheel i with spin axis ŝ_i and rotor angle ψ_i (ψ̇_i = Ω_i, ψ_i = 0 at the start of the run),
with â_i, b̂_i completing ŝ_i (â_i = ``perp_basis(ŝ_i)[0]``, b̂_i = ŝ_i × â_i) and
e(ψ) = cos ψ â_i + sin ψ b̂_i,

    dynamic imbalance U_d (kg·m², a product of inertia of the rotor):
        torque on the body  U_d Ω_i² e(ψ_i + φ)
    static imbalance U_s = m·r (kg·m, a mass off the spin axis), wheel at position r_i:
        force on the body   F = U_s Ω_i² e(ψ_i + φ),   torque  r_i × F

both turning with the rotor at Ω_i and growing with Ω_i². The force also moves the centre of
mass (micrometres; not modelled: the attitude truth has no translation). The torque is additive
(an external-like torque of the body's equations, as the micro-vibration literature models it;
the rotor's own tilted momentum U_d Ω e⊥ is not carried, an error of order Ω̇/Ω² of the torque).

The torque a wheel delivers to the body is phi u plus its friction (friction opposes the
wheel's spin relative to the body); a wheel that cannot overcome its Coulomb friction sticks
(see :mod:`ground.dynamics`). The controller does not model any of these unless its own
config (``controller.effects``) says so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Optional

import numpy as np

from flightsw.kernels import kernel

from flightsw.configschema import rng
from flightsw.effects import EFFECTS, effects, names

MU_EARTH_M3_S2 = 3.986004418e14

# from the table: required keys -> value kind, keys that may be left out (default: the table's,
# 0 for the imbalance's phase and the wheel's position), and the wheel rule per effect
_TRUTH = effects("truth")
EFFECT_KEYS = {n: {k: e.param(k).kind for k in e.required("truth")} for n, e in _TRUTH.items()}
OPTIONAL_KEYS = {n: {k: e.param(k).kind for k in e.optional("truth")}
                 for n, e in _TRUTH.items() if e.optional("truth")}
PER_WHEEL_ONLY = tuple(n for n, e in _TRUTH.items() if e.wheel == "one")
SPACECRAFT_WIDE = tuple(n for n, e in _TRUTH.items() if e.wheel == "none")
TruthEffectName = Literal[names("truth")]


def perp_basis(s):
    """â, b̂: two unit vectors completing the unit vector s (b̂ = s × â); â = s × e_k with e_k
    the body axis least aligned with s. The same choice as the identification's columns."""
    s = np.asarray(s, dtype=float)
    s = s / np.linalg.norm(s)
    e = np.zeros(3)
    e[int(np.argmin(np.abs(s)))] = 1.0
    a = np.cross(s, e)
    a /= np.linalg.norm(a)
    return a, np.cross(s, a)


@dataclass(frozen=True)
class TruthEffectConfig:
    name: TruthEffectName
    wheel: Optional[int] = field(default=None, metadata=rng(ge=1))
    parameters: dict[str, Any] = field(default_factory=dict)

    def validate(self):
        want = EFFECT_KEYS[self.name]
        opt = OPTIONAL_KEYS.get(self.name, {})
        for k in self.parameters:
            if k not in want and k not in opt:
                known = ", ".join([*want, *opt]) or "none"
                raise ValueError(f"parameters.{k}: unknown parameter for {self.name} (known: {known})")
        for k, kind in [*want.items(), *opt.items()]:
            if k not in self.parameters and k in opt:
                continue
            if k not in self.parameters:
                raise ValueError(f"parameters.{k}: missing required key for {self.name}")
            v = self.parameters[k]
            num = lambda e: (isinstance(e, (int, float)) and not isinstance(e, bool)   # noqa: E731
                             and math.isfinite(e))
            if kind == "sym3":
                if (not isinstance(v, (list, tuple)) or len(v) != 3 or not all(
                        isinstance(r, (list, tuple)) and len(r) == 3 and all(num(e) for e in r)
                        for r in v)):
                    raise ValueError(f"parameters.{k}: must be a 3x3 list of finite numbers, got {v!r}")
                if any(abs(v[i][j] - v[j][i]) > 1e-12 for i in range(3) for j in range(3)):
                    raise ValueError(f"parameters.{k}: must be symmetric")
            elif kind in ("vec3", "direction"):
                if (not isinstance(v, (list, tuple)) or len(v) != 3 or not all(num(e) for e in v)):
                    raise ValueError(f"parameters.{k}: must be a list of 3 finite numbers, got {v!r}")
                if kind == "direction" and sum(e * e for e in v) < 1e-12:
                    raise ValueError(f"parameters.{k}: must be a nonzero direction")
            elif kind == "real":
                if not num(v):
                    raise ValueError(f"parameters.{k}: must be a finite number, got {v!r}")
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    raise ValueError(f"parameters.{k}: must be a finite number >= 0, got {v!r}")
        if self.wheel is not None and self.name in SPACECRAFT_WIDE:
            raise ValueError(f"wheel: {self.name} is a spacecraft-wide effect (no wheel)")
        if self.wheel is None and self.name in PER_WHEEL_ONLY:
            raise ValueError(f"wheel: {self.name} is per wheel: give the wheel (1-based)")


@kernel
def _gg_update(r_N, mu, gg):
    r = math.sqrt(r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2])
    gg[0] = 3.0 * mu / (r * r * r)
    gg[1] = r_N[0] / r
    gg[2] = r_N[1] / r
    gg[3] = r_N[2] / r


class TruthEffects:
    """The effects of one scenario, applied to a :class:`ground.dynamics.Propagator`."""

    def __init__(self, effects: tuple[TruthEffectConfig, ...], n_wheels: int):
        self.n = n_wheels
        self.coulomb_Nm = np.zeros(n_wheels)
        self.viscous_Nm_s_per_rad = np.zeros(n_wheels)
        self.constant_Nm = np.zeros(3)
        self.inertial_N_Nm = np.zeros(3)
        self.gravity_gradient = False
        self.spin_axes = {}                  # wheel index (0-based) -> true unit axis
        self.delta_J = np.zeros((3, 3))
        # wheel imbalance: body torque Σ_i Ω_i² (cos ψ_i imb_cos[:, i] + sin ψ_i imb_sin[:, i])
        self.imb_cos = np.zeros((3, n_wheels))
        self.imb_sin = np.zeros((3, n_wheels))
        self._imbalance = []                 # (wheel index, U_s, U_d, φ, r) until install
        for e in effects:
            if e.wheel is not None and e.wheel > n_wheels:
                raise ValueError(f"{e.name}: wheel {e.wheel} does not exist (1..{n_wheels})")
            idx = slice(None) if e.wheel is None else e.wheel - 1
            if e.name == "gravity_gradient":
                self.gravity_gradient = True
            elif e.name == "constant_torque":
                self.constant_Nm += np.array(e.parameters["torque_Nm"], dtype=float)
            elif e.name == "inertial_torque":
                self.inertial_N_Nm += np.array(e.parameters["torque_N_Nm"], dtype=float)
            elif e.name == "coulomb_friction":
                self.coulomb_Nm[idx] += float(e.parameters["torque_Nm"])
            elif e.name == "viscous_friction":
                self.viscous_Nm_s_per_rad[idx] += float(e.parameters["coefficient_Nm_s_per_rad"])
            elif e.name == "axis_misalignment":
                a = np.array(e.parameters["spin_axis_B"], dtype=float)
                self.spin_axes[e.wheel - 1] = a / np.linalg.norm(a)
            elif e.name == "inertia_error":
                self.delta_J += np.array(e.parameters["delta_J_kg_m2"], dtype=float)
            elif e.name == "wheel_imbalance":
                p = e.parameters
                d = EFFECTS["wheel_imbalance"]
                self._imbalance.append((e.wheel - 1, float(p["static_kg_m"]),
                                        float(p["dynamic_kg_m2"]),
                                        float(p.get("phase_rad", d.param("phase_rad").default)),
                                        np.array(p.get("position_m", d.param("position_m").default),
                                                 dtype=float)))

    def imbalance_columns(self, G):
        """(imb_cos, imb_sin) for the spin axes G (3×N): U_d Ω² e(ψ + φ) + r × U_s Ω² e(ψ + φ)
        written as Ω² (cos ψ c + sin ψ s), c = v(φ), s = v(φ + π/2), v(α) = U_d e(α) + U_s r × e(α)."""
        c, s = np.zeros((3, self.n)), np.zeros((3, self.n))
        for i, Us, Ud, ph, r in self._imbalance:
            a, b = perp_basis(G[:, i])
            for out, al in ((c, ph), (s, ph + 0.5 * math.pi)):
                e = math.cos(al) * a + math.sin(al) * b
                out[:, i] += Ud * e + Us * np.cross(r, e)
        return c, s

    def install(self, prop) -> None:
        """Static parts: friction coefficients and the constant torque."""
        prop.coul[:] = self.coulomb_Nm
        prop.visc[:] = self.viscous_Nm_s_per_rad
        prop.dist_Nm[:] = self.constant_Nm
        prop.dist_N_Nm[:] = self.inertial_N_Nm
        prop.gg[0] = 0.0
        # a misaligned wheel: the truth's spin axis differs from the satellite file's
        for i, a in self.spin_axes.items():
            prop.G[:, i] = a
        # an inertia error: the truth's J differs from the satellite file's
        if np.any(self.delta_J):
            J = prop.J + self.delta_J
            if np.any(np.linalg.eigvalsh(J) <= 0):
                raise ValueError("inertia_error: J + delta_J_kg_m2 is not positive definite")
            prop.J[:] = J
            prop.Jinv[:] = np.linalg.inv(J)
        # an imbalance: about the truth's spin axes (after a misalignment)
        if self._imbalance:
            c, s = self.imbalance_columns(prop.G)
            prop.imb_cos[:] = c
            prop.imb_sin[:] = s
            prop.imbalance = True

    def update(self, prop, r_N) -> None:
        """Per period: the gravity-gradient coefficient and r_hat_N (no allocation)."""
        if self.gravity_gradient:
            _gg_update(r_N, MU_EARTH_M3_S2, prop.gg)

    def describe(self) -> str:
        parts = []
        if self.gravity_gradient:
            parts.append("gravity gradient")
        if np.any(self.constant_Nm):
            parts.append(f"constant torque {self.constant_Nm.tolist()} N·m")
        if np.any(self.inertial_N_Nm):
            parts.append(f"inertially fixed torque {self.inertial_N_Nm.tolist()} N·m (frame N)")
        if np.any(self.coulomb_Nm):
            parts.append(f"Coulomb friction {self.coulomb_Nm.tolist()} N·m")
        if np.any(self.viscous_Nm_s_per_rad):
            parts.append(f"viscous friction {self.viscous_Nm_s_per_rad.tolist()} N·m·s/rad")
        for i, a in sorted(self.spin_axes.items()):
            parts.append(f"wheel {i + 1} spin axis {np.round(a, 5).tolist()}")
        if np.any(self.delta_J):
            parts.append(f"inertia error ΔJ {np.round(self.delta_J, 6).tolist()} kg·m²")
        for i, Us, Ud, ph, r in self._imbalance:
            parts.append(f"wheel {i + 1} imbalance static {Us:.3g} kg·m at {r.tolist()} m, "
                         f"dynamic {Ud:.3g} kg·m², phase {ph:.3g} rad")
        return ", ".join(parts) or "none"
