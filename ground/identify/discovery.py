"""Discovery at the spacecraft level: an effect no list names, modelled, added and measured.

When the residual left by the vocabulary (:mod:`ground.identify.spacecraft`) is still
structured, a library of *generic* candidate terms is searched by a group-sparse regression in
which each physical term stays whole (a group of columns): every group is screened by the drop
it buys in the residual (in floor units, less k·ln n: :func:`screen`), and the best few are
added to the vocabulary's model by the selection engine's rules (forward, each fitted with the
health θ and the terms already chosen; ΔBIC, Wald z, share of the structured part, resolution:
:func:`extend`), after which the engine's backward pass drops a vocabulary term a discovered
one made redundant. Each candidate is linear in its parameters, built from what the log holds:

* fields and frames along the logged orbit: a residual **magnetic dipole** m (A·m², body
  frame) in the tilted-dipole field of :mod:`ground.environment` (IGRF-13 n = 1, turning with
  the Earth from the Greenwich angle of the model file's ``gmst0_rad``, default 0), τ = m × B;
  a torque **fixed in the orbit frame** (LVLH: x along-track, z nadir) τ_O (N·m);
* channels × time: a body torque **growing linearly in time** (N·m/s), a wheel's torque per
  command **drifting in time** (1/s);
* products of logged channels, per wheel (the wheel's own torque, so its rows and the body
  rows along ŝ_i see it): u_i·|Ω_i| (a torque per command changing with speed: a back-EMF
  droop, its speed scale in rad/s), Ω_i·|Ω_i| (a drag growing with the square of the speed,
  N·m·s²/rad²), u_i·|u_i| (a torque not proportional to the command, 1/(N·m));
* the response of a **second-order filter** (ζ = 0.7, natural frequencies ``FILTER_HZ``) to a
  logged signal: wheel i's torque following its command through the filter (the fraction
  delivered through it, and its natural frequency in Hz).

Where a term plugs in: :data:`BUILDERS` is the list of discovered spacecraft term builders;
each takes the problem and returns :class:`Candidate` objects (columns, parameter names,
units, and how to turn the fitted values into physical parameters). Adding a builder is all
a new kind of term needs (a torque fixed in the inertial frame is another helper's).

A term that the selection takes is reported as an effect with ``"discovered": true``, its
physical parameters and units, and the held-out error before and after; it explains its
residual when the held-out error after is within ``FLOOR_MAX`` of the floor. Otherwise it is
not added: the ``unexplained`` entry stays and says what the term left.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ground.identify.engine import Term

FLOOR_MAX = 1.3
FILTER_HZ = (0.05, 0.15, 0.5)
FILTER_ZETA = 0.7


@dataclass
class Candidate:
    name: str                                   # effect name, "discovered_..."
    wheel: int | None
    A3: np.ndarray                              # body columns (nw, 3, k)
    AW: np.ndarray                              # wheel-row columns (nw, N, k)
    keys: tuple[str, ...]                       # flat parameter names (the fit vector's)
    scale: np.ndarray                           # typical magnitude per parameter
    signature: str                              # what the residual follows, in words
    form: str                                   # the term's equation
    meaning: str
    # fitted values, their covariance, the fitted health → (parameters, uncertainty, units)
    physical: Callable = field(default=None)
    key_suffix: str = ""                        # tells apart candidates of one name and wheel

    @property
    def effect(self) -> str:
        return self.name + self.key_suffix


def _sd(cov, i):
    c = float(np.asarray(cov, float)[i, i])
    return math.sqrt(c) if np.isfinite(c) and c >= 0 else None


def _vector(key, unit):
    def phys(v, cov, theta):
        return ({key: [float(x) for x in v]}, {key: [_sd(cov, i) for i in range(len(v))]},
                {key: unit})
    return phys


def _scalar(key, unit):
    def phys(v, cov, theta):
        return {key: float(v[0])}, {key: _sd(cov, 0)}, {key: unit}
    return phys


# ----- fields and frames along the logged orbit -------------------------------------------
def field_B_T(prob) -> np.ndarray:
    """The tilted-dipole field along the logged orbit, in body axes (T), per sample."""
    from ground.environment import OMEGA_EARTH_RAD_S, R_REF_M, dipole_moment_E
    from ground.identify.spacecraft import mrp_to_dcm
    t, r = prob._t, prob.log.r_m
    th = float(getattr(prob, "gmst0_rad", 0.0)) + OMEGA_EARTH_RAD_S * t
    mE = dipole_moment_E()
    c, s = np.cos(th), np.sin(th)
    mN = np.column_stack([c * mE[0] - s * mE[1], s * mE[0] + c * mE[1], np.full(t.size, mE[2])])
    rn = np.linalg.norm(r, axis=1)[:, None]
    rh = r / rn
    BN = (R_REF_M / rn) ** 3 * (3.0 * np.sum(mN * rh, axis=1)[:, None] * rh - mN) * 1e-9
    return np.einsum("nij,nj->ni", mrp_to_dcm(prob.log.mrp), BN)


def magnetic_dipole(prob) -> list[Candidate]:
    if not prob.has_position:
        return []
    B = field_B_T(prob)
    E = np.eye(3)
    A3 = np.stack([prob.window_mean(np.cross(E[k][None, :], B)) for k in range(3)], axis=2)
    nw, N = prob.T.shape[0], prob.N
    return [Candidate("discovered_magnetic_dipole", None, A3, np.zeros((nw, N, 3)),
                      ("dipole_Am2[0]", "dipole_Am2[1]", "dipole_Am2[2]"), np.full(3, 0.01),
                      "a torque m × B with the geomagnetic field along the orbit (a residual "
                      "magnetic dipole)",
                      "τ = m × B_B, B the tilted-dipole field (IGRF-13 n = 1) along the logged "
                      "orbit, turning with the Earth", "a residual magnetic dipole of the spacecraft",
                      _vector("dipole_Am2", "A·m²"))]


def orbit_frame_torque(prob) -> list[Candidate]:
    """A torque fixed in the orbit frame (LVLH from the logged position and its derivative)."""
    if not prob.has_position:
        return []
    from ground.identify.spacecraft import mrp_to_dcm
    r = prob.log.r_m
    v = np.gradient(r, prob._t, axis=0)
    o3 = -r / np.linalg.norm(r, axis=1)[:, None]
    h = np.cross(r, v)
    o2 = -h / np.linalg.norm(h, axis=1)[:, None]
    o1 = np.cross(o2, o3)
    C = mrp_to_dcm(prob.log.mrp)
    A3 = np.stack([prob.window_mean(np.einsum("nij,nj->ni", C, o)) for o in (o1, o2, o3)], axis=2)
    nw, N = prob.T.shape[0], prob.N
    return [Candidate("discovered_orbit_frame_torque", None, A3, np.zeros((nw, N, 3)),
                      ("torque_O_Nm[0]", "torque_O_Nm[1]", "torque_O_Nm[2]"), np.full(3, 1e-5),
                      "a torque fixed in the orbit frame (LVLH)",
                      "τ_B = C_BN [ô_1 ô_2 ô_3] τ_O (ô_3 nadir, ô_2 against the orbit normal)",
                      "a torque constant in the orbit frame (e.g. aerodynamic for a nadir pointer)",
                      _vector("torque_O_Nm", "N·m"))]


def body_torque_drift(prob) -> list[Candidate]:
    """A body-frame torque growing linearly in time (about the log's middle)."""
    tc = prob.t_mid - prob.t_mid.mean()
    nw, N = prob.T.shape[0], prob.N
    A3 = np.einsum("w,ab->wab", tc, np.eye(3))
    return [Candidate("discovered_body_torque_drift", None, A3, np.zeros((nw, N, 3)),
                      ("rate_Nm_per_s[0]", "rate_Nm_per_s[1]", "rate_Nm_per_s[2]"),
                      np.full(3, 1e-8), "a body torque changing linearly in time",
                      "τ_B = ṫ (t − t_mid), t_mid the middle of the log",
                      "a body-frame disturbance torque that grows in time",
                      _vector("rate_Nm_per_s", "N·m/s"))]


# ----- per-wheel torque terms: products of channels, channels × time, filtered commands -----
def _wheel_term(prob, i, x, name, key, scale, signature, form, meaning, physical, suffix=""):
    """A torque x·p on wheel i (the sign of the friction columns): the body sees it along ŝ_i
    and the wheel's own rows see it."""
    nw, N = prob.T.shape[0], prob.N
    AW = np.zeros((nw, N, 1))
    AW[:, i, 0] = x
    return Candidate(name, i + 1, (x[:, None] * prob.G[:, i][None, :])[:, :, None], AW, (key,),
                     np.array([scale]), signature, form, meaning, physical, suffix)


def _second_order_response(t, u, f_hz, zeta=FILTER_ZETA):
    """The response y of ÿ + 2ζω_n ẏ + ω_n² y = ω_n² u to u held over each interval (u: one
    value per interval, (n − 1,); exact per interval: the state-transition matrix of each held
    step), sampled at t (n,), from rest at u's first value."""
    from scipy.linalg import expm
    from scipy.signal import lfilter, ss2tf
    wn = 2.0 * math.pi * f_hz
    A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
    dt = float(np.median(np.diff(t)))
    M = expm(np.block([[A, np.array([[0.0], [wn * wn]])], [np.zeros((1, 3))]]) * dt)
    Phi, Gam = M[:2, :2], M[:2, 2:3]
    # x_{k+1} = Φ x_k + Γ u_k, y_k = x_k[0], from rest at u_0
    num, den = ss2tf(Phi, Gam, np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    # y_k = x_k, the state before interval k's input acts (strictly proper: y_k needs u up
    # to k − 1); one input more (not used by any y) gives y at the last sample too
    uu = np.concatenate([u, u[-1:]])
    return u[0] + lfilter(num[0], den, uu - u[0])


def _held_command(prob) -> np.ndarray:
    """The command held over each sample interval under the log's fitted alignment (the
    mean of the shifted zero-order hold over [t_k, t_k+1]), (n − 1, N)."""
    t = prob._t
    return prob._u_integral(t[:-1] - prob.align_s, t[1:] - prob.align_s) / np.diff(t)[:, None]


def _window_of_intervals(prob, seg):
    """Window means of per-interval integrals seg (n − 1,)."""
    c = np.concatenate([[0.0], np.cumsum(seg)])
    return (c[prob.edges[1:]] - c[prob.edges[:-1]]) / prob.T[:, 0]


def wheel_torque_terms(prob) -> list[Candidate]:
    out = []
    O = prob.log.Omega_rad_s
    t = prob._t
    dt = np.diff(t)
    ubar = _held_command(prob)
    t_int = 0.5 * (t[1:] + t[:-1]) - t.mean()
    for i in range(prob.N):
        k = i + 1
        ub = ubar[:, i]
        aO = np.abs(O[:, i])
        mean_aO = 0.5 * (aO[1:] + aO[:-1])
        mean_OaO = 0.5 * (O[1:, i] * aO[1:] + O[:-1, i] * aO[:-1])

        def droop(v, cov, theta, i=i):
            p = float(v[0])
            th = float(theta[i])
            s = -th / p if p != 0 else math.inf
            sd = _sd(cov, 0)
            return ({"coefficient_per_rad_s": p, "speed_rad_s": s},
                    {"coefficient_per_rad_s": sd,
                     "speed_rad_s": (abs(s / p) * sd if sd is not None and p != 0 else None)},
                    {"coefficient_per_rad_s": "s/rad", "speed_rad_s": "rad/s"})
        out.append(_wheel_term(
            prob, i, _window_of_intervals(prob, ub * mean_aO * dt), "discovered_torque_speed_droop",
            "coefficient_per_rad_s", 1e-3, f"u_{k}·|Ω_{k}| (wheel {k}'s torque per command "
            "changing with speed)", f"wheel {k} delivers θ u (1 − |Ω|/speed_rad_s)",
            "a back-EMF-like droop of the wheel's torque with speed (speed_rad_s > 0)", droop))
        out.append(_wheel_term(
            prob, i, _window_of_intervals(prob, mean_OaO * dt), "discovered_quadratic_drag",
            "coefficient_Nm_s2_per_rad2", 1e-9, f"Ω_{k}·|Ω_{k}| (a drag on wheel {k} growing "
            "with the square of its speed)", "drag torque on the wheel −c Ω|Ω|",
            "a drag growing with the square of the speed (aerodynamic-like)",
            _scalar("coefficient_Nm_s2_per_rad2", "N·m·s²/rad²")))
        out.append(_wheel_term(
            prob, i, _window_of_intervals(prob, ub * np.abs(ub) * dt), "discovered_torque_nonlinearity",
            "coefficient_per_Nm", 1.0, f"u_{k}·|u_{k}| (wheel {k}'s torque not proportional to "
            "its command)", f"wheel {k} delivers θ u + c u|u|",
            "a torque that grows faster (c > 0) or slower than the command",
            _scalar("coefficient_per_Nm", "1/(N·m)")))
        out.append(_wheel_term(
            prob, i, _window_of_intervals(prob, ub * t_int * dt), "discovered_torque_scale_drift",
            "coefficient_per_s", 1e-5, f"u_{k}·t (wheel {k}'s torque per command drifting in "
            "time)", f"wheel {k} delivers (θ + c (t − t_mid)) u",
            "a torque constant (or health) drifting in time", _scalar("coefficient_per_s", "1/s")))
        for f_hz in FILTER_HZ:
            y = _second_order_response(t, ub, f_hz)

            def filt(v, cov, theta, i=i, f_hz=f_hz):
                th = float(theta[i])
                g = float(v[0]) / th if th != 0 else math.nan
                sd = _sd(cov, 0)
                return ({"fraction_filtered": g, "natural_frequency_Hz": f_hz, "damping": FILTER_ZETA},
                        {"fraction_filtered": (sd / abs(th) if sd is not None and th else None),
                         "natural_frequency_Hz": None, "damping": None},
                        {"fraction_filtered": "", "natural_frequency_Hz": "Hz", "damping": ""})
            out.append(_wheel_term(
                prob, i, _window_of_intervals(prob, (0.5 * (y[1:] + y[:-1]) - ub) * dt),
                "discovered_command_filter", "coefficient_Nm_per_Nm", 1.0,
                f"wheel {k}'s command through a second-order filter ({f_hz:g} Hz)",
                f"wheel {k} delivers θ [u + g (y − u)], y = u through ω_n²/(s² + 2ζω_n s + ω_n²)",
                "the wheel's torque follows its command with a lag (a torque loop or filter)",
                filt, suffix=f"@{f_hz:g}Hz"))
    return out


# The discovered spacecraft term builders: each takes the problem and returns candidates.
# A new kind of term plugs in here (e.g. a torque fixed in the inertial frame).
BUILDERS: list[Callable] = [magnetic_dipole, orbit_frame_torque, body_torque_drift,
                            wheel_torque_terms]


def _resolution(c: Candidate, floors) -> np.ndarray:
    """Per parameter, the value whose torque has an RMS of ``MIN_RMS_OVER_FLOOR`` noise floors
    over the rows it acts on (body rows and the wheel's own rows, each in units of its floor):
    a smaller value is not told from the noise (nor, on a noise-free log, from its
    discretisation), whatever a fit to a structured residual makes of it."""
    from ground.identify.diagnose import MIN_RMS_OVER_FLOOR
    fb, fw = float(floors[0]), float(floors[1])
    out = np.empty(len(c.keys))
    for k in range(len(c.keys)):
        parts = [np.sum(c.A3[:, :, k] ** 2) / fb ** 2]
        n = c.A3.shape[0] * c.A3.shape[1]
        if c.wheel is not None:
            parts.append(np.sum(c.AW[:, c.wheel - 1, k] ** 2) / fw ** 2)
            n += c.AW.shape[0]
        per_unit = math.sqrt(sum(parts) / n)
        out[k] = MIN_RMS_OVER_FLOOR / per_unit if per_unit > 0 else np.inf
    return out


def candidates(prob, builders=None) -> list[Term]:
    """The discovered candidates as engine terms, their columns registered with the problem."""
    terms = []
    floors = prob.channel_floors()
    for b in (BUILDERS if builders is None else builders):
        for c in b(prob):
            prob.register_columns(c.effect, c.wheel, c.A3, c.AW, c.keys)
            t = Term(c.effect, c.wheel, c.keys, [np.zeros(len(c.keys))], np.asarray(c.scale, float),
                     np.full(len(c.keys), -np.inf), np.full(len(c.keys), np.inf),
                     regressor_name=c.signature)
            t.off = np.zeros(t.k)
            t.floor = _resolution(c, floors)
            t.discovered = True
            t.candidate = c
            terms.append(t)
    return terms


SCREEN_KEEP = 6


def screen(prob, terms, fit, js, rows, bic_threshold: float) -> list[Term]:
    """The candidates worth a full fit: each group's drop in the residual of ``fit`` (rows in
    units of their floors, body axes and wheel rows), least squares on its own columns, less
    k·ln n; those above ``bic_threshold``, the best ``SCREEN_KEEP``. (The residual is already
    orthogonal to θ's columns and the chosen terms': the full fit decides.)"""
    from ground.identify.diagnose import _lstsq_drop
    fb = np.array([j["noise_floor"] for j in js if j["channel"].startswith("torque_residual_")])
    fw = np.array([j["noise_floor"] for j in js if j["channel"].startswith("wheel")])
    r = np.concatenate([(fit.residuals[0].reshape(-1, 3) / fb).ravel(),
                        (fit.residuals[1].reshape(-1, prob.N) / fw).ravel()])
    n = r.size
    scored = []
    for t in terms:
        A3, AW, _ = prob._columns(t.effect, t.wheel)
        X = np.vstack([(A3[rows] / fb[None, :, None]).reshape(-1, t.k),
                       (AW[rows] / fw[None, :, None]).reshape(-1, t.k)])
        drop = _lstsq_drop(r, X)[0]
        score = drop - t.k * math.log(n)
        if score > bic_threshold:
            scored.append((score, t))
    scored.sort(key=lambda x: -x[0])
    return [t for _, t in scored[:SCREEN_KEEP]]


MAX_NEW = 3


def extend(prob, sel, extras, bic_threshold: float = 10.0, z_min: float = 4.0,
           min_gain: float = 0.05):
    """Forward selection of discovered terms onto the vocabulary's model ``sel.final`` (the
    engine's rules: ΔBIC < −bic_threshold, Wald z > z_min, at least ``min_gain`` of the
    structured part, resolved), then the engine's backward pass (a vocabulary term that a
    discovered one makes redundant is dropped). Returns a new engine.Selection, or None when
    no discovered term qualifies."""
    from ground.identify import engine
    current, steps = sel.final, list(sel.steps)
    added = 0
    while added < MAX_NEW:
        ok_noise, _ = engine.consistent_with_noise(prob, current)
        if ok_noise:
            break
        w = engine._weights(prob, current)
        cost = float(w @ current.rss)
        excess = max(cost - engine._noise_cost(prob, current), 1e-12 * cost)
        best = None
        taken = {t.key for t in current.terms}
        for t in extras:
            if t.key in taken:
                continue
            f = engine.fit(prob, current.terms + [t], current.values + [t.init[0]], current.base)
            v, c = f.values[-1], f.cov[-1]
            dbic = f.bic - current.bic
            z = engine.wald_z(v, c)
            gain = (cost - float(w @ f.rss)) / excess
            resolved = bool(np.max(np.abs(v) / t.floor) >= 1.0)
            if dbic < -bic_threshold and z > z_min and gain > min_gain and resolved and \
                    (best is None or dbic < best.delta_bic):
                best = engine.Step(t, f, dbic, z, gain)
        if best is None:
            break
        steps.append(best)
        current = best.fit
        added += 1
    if not added:
        return None
    current, steps, pruned = engine._prune(prob, current, steps, bic_threshold, z_min)
    if not any(getattr(t, "discovered", False) for t in current.terms):
        return None
    ok_noise, js = engine.consistent_with_noise(prob, current)
    reason = ("residual consistent with noise on every channel" if ok_noise else
              "discovered terms added; a structured residual remains: see unexplained")
    if pruned:
        reason += "; dropped after the discovered terms were added: " + ", ".join(pruned)
    return engine.Selection(sel.baseline, current, steps, sel.white_before,
                            engine.is_white(current.residuals), reason)


def record(rec: dict, term, fit_values, fit_cov, theta) -> dict:
    """A discovered term's effect record (in place): its name, physical parameters, units."""
    c = term.candidate
    params, unc, units = c.physical(np.asarray(fit_values, float), np.asarray(fit_cov, float),
                                    np.asarray(theta, float))
    rec.update({"name": c.name, "wheel": c.wheel, "discovered": True, "parameters": params,
                "uncertainty": unc, "units": units, "form": c.form, "meaning": c.meaning,
                "signature": c.signature})
    return rec
