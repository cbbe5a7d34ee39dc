"""Spacecraft level: the ICL regression ΔJω + 𝒰 = 𝒴θ, augmented with candidate regressors.

Over each window [t_a, t_b] of the log (``window_s``, default 1 s; the sums telescope, so the
noise of ΔJω does not grow with the window), with u held between samples:

    b = (J (ω_b − ω_a) + ∫ ω × (J ω + J_RW G Ω) dτ − Σ declared effects' ∫ torque) / (t_b − t_a)
    𝒴 = ∫ G diag(u) dτ / (t_b − t_a)            (the health θ multiplies it)
    regressors, each ∫ (...) dτ / (t_b − t_a):
      coulomb_friction[i]   sign(Ω_i) ŝ_i         parameter τ_c   (N·m)
      viscous_friction[i]   Ω_i ŝ_i               parameter b     (N·m·s/rad)
      gravity_gradient      3μ/|r|⁵ r_B × (J r_B) parameter scale (1 = the true field)
      constant_torque       e_x, e_y, e_z         parameters torque_Nm[0..2]
      wheel_imbalance[i]    Ω_i² [cos ψ_i â_i + sin ψ_i b̂_i],  Ω_i² [cos ψ_i b̂_i − sin ψ_i â_i]
                                                  parameters U_d (cos φ, sin φ)   (kg·m²)

Wheel imbalance (Masterson et al. 2002; Le 2017; the truth model in ground/effects.py): the
rotor of wheel i turns at ψ̇_i = Ω_i, and an imbalance gives the body the turning torque
Ω_i² (U_d e(ψ_i + φ_d) + r_i × U_s e(ψ_i + φ_s)), e(ψ) = cos ψ â_i + sin ψ b̂_i, â_i, b̂_i
completing ŝ_i (``_perp_basis``). What body rates can tell: the torque's projection on the
plane ⊥ ŝ_i turning with the rotor, U e(ψ + φ) (two numbers per wheel), which is the dynamic
imbalance U_d *plus* the static one times the wheel's axial offset from the centre of mass
(r_i·ŝ_i) ŝ_i × U_s e = U_s (r_i·ŝ_i) e(ψ + φ_s + π/2): a log of the attitude cannot separate
them, nor give U_s alone (its force needs the lever arm, which no model file states). So the
fit reports ``dynamic_kg_m2`` = U (the equivalent dynamic imbalance), ``phase_rad`` = φ
(relative to the rotor angle integrated from the log's first sample), ``static_kg_m`` = 0
with a note saying why. (A static imbalance with a transverse lever arm also turns a torque
along ŝ_i: the diagnostics' rotor-angle group shows it under ``unexplained``.)

Rotor angle and aliasing: ψ_i is integrated from the logged Ω_i by the trapezoid rule (exact
for a speed linear between samples, as a held torque gives); each interval's ∫ Ω² cos ψ dτ
is integrated by parts, Ω sin ψ |ₖᵏ⁺¹ − Ω̇ ∫ sin ψ dτ (and likewise for sin), so a rotor that
turns a radian or more per sample is integrated exactly too. But the log follows the rotor's
phase only while the rotor turns less than half a revolution per sample, |Ω_i|·dt < π (the
spin line below the log's Nyquist frequency): beyond it the angle depends on the speed path
between samples, which the log does not show. Intervals beyond that contribute no column
(zero); a wheel with fewer than ``IMBALANCE_COHERENT_MIN`` of its intervals inside is not a
candidate and ``imbalance_sampling`` says it is unidentifiable at this sample rate.

so each row is a window-mean torque in N·m and the residual b − 𝒴θ − Σ regressor·p is the
torque the model does not explain. The engine fits θ (base parameters) and the chosen
effects by exact least squares. Integrals: trapezoid on the samples (u: zero-order hold).
"""
from __future__ import annotations

import numpy as np

from ground.identify.engine import Term
from ground.identify.engine import fit as engine_fit

MU_EARTH = 3.986004418e14


def mrp_to_dcm(s: np.ndarray) -> np.ndarray:
    """[BN] for each row of s (n, 3): C = I + (8 S² − 4 (1 − σᵀσ) S) / (1 + σᵀσ)²."""
    n = s.shape[0]
    S = np.zeros((n, 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -s[:, 2], s[:, 1], -s[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = s[:, 2], -s[:, 1], s[:, 0]
    ss = (s * s).sum(axis=1)[:, None, None]
    return np.eye(3)[None] + (8 * S @ S - 4 * (1 - ss) * S) / (1 + ss) ** 2


def _window_integral(t, f, edges):
    """∫ f dτ over each window [t[edges[j]], t[edges[j+1]]] by the trapezoid rule. f: (n, m)."""
    dt = np.diff(t)[:, None]
    seg = 0.5 * (f[1:] + f[:-1]) * dt
    c = np.vstack([np.zeros((1, f.shape[1])), np.cumsum(seg, axis=0)])
    return c[edges[1:]] - c[edges[:-1]]


def _interval_sign(O):
    """The mean of sign(Ω) over each interval between samples, Ω linear between them: an
    interval whose ends have opposite signs gives s_k·f + s_{k+1}·(1 − f), f the fraction before
    the crossing (the trapezoid rule is off by up to half an interval per reversal)."""
    s = np.sign(O)
    a, b = O[:-1], O[1:]
    cross = (a * b) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(cross, a / (a - b), 0.5)
    return np.where(cross, s[:-1] * f + s[1:] * (1.0 - f), 0.5 * (s[:-1] + s[1:]))


def _window_sign(t, O, edges):
    """∫ sign(Ω) dτ over each window (:func:`_interval_sign` times each interval's length)."""
    seg = _interval_sign(O) * np.diff(t)[:, None]
    c = np.vstack([np.zeros((1, O.shape[1])), np.cumsum(seg, axis=0)])
    return c[edges[1:]] - c[edges[:-1]]


def _window_zoh(t, f, edges):
    dt = np.diff(t)[:, None]
    seg = f[:-1] * dt
    c = np.vstack([np.zeros((1, f.shape[1])), np.cumsum(seg, axis=0)])
    return c[edges[1:]] - c[edges[:-1]]


def _rotor_integrals(t, O):
    """(ψ at the samples (n, N), ∫ Ω² cos ψ dτ and ∫ Ω² sin ψ dτ per interval (n−1, N), phase
    step |Ω|·dt per interval (n−1, N)); see the module docstring."""
    dt = np.diff(t)[:, None]
    Om = 0.5 * (O[1:] + O[:-1])
    psi = np.vstack([np.zeros((1, O.shape[1])), np.cumsum(Om * dt, axis=0)])
    c, s = np.cos(psi), np.sin(psi)
    acc = (O[1:] - O[:-1]) / dt
    step = np.abs(Om) * dt
    big = step > 0.3
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(big, 1.0 / np.where(big, Om, 1.0), 0.0)
    # by parts (ψ̇ = Ω): ∫Ω² cos ψ dτ = [Ω sin ψ] − Ω̇ ∫ sin ψ dτ, ∫ sin ψ dτ ≈ (cos ψ_k − cos ψ_k+1)/Ω
    Ic_parts = (O[1:] * s[1:] - O[:-1] * s[:-1]) - acc * (c[:-1] - c[1:]) * inv
    Is_parts = -(O[1:] * c[1:] - O[:-1] * c[:-1]) + acc * (s[1:] - s[:-1]) * inv
    # a slow rotor (under 0.3 rad per sample): the trapezoid rule
    Ic_tr = 0.5 * (O[1:] ** 2 * c[1:] + O[:-1] ** 2 * c[:-1]) * dt
    Is_tr = 0.5 * (O[1:] ** 2 * s[1:] + O[:-1] ** 2 * s[:-1]) * dt
    return psi, np.where(big, Ic_parts, Ic_tr), np.where(big, Is_parts, Is_tr), step


IMBALANCE_COHERENT_MIN = 0.95     # share of intervals with |Ω|·dt < π a wheel's imbalance needs
# a wheel's spin line in the logged rates (its own spectral bins, folded into the log's band)
# counts as a periodic torque the log does not follow when its mean power is this multiple of
# the white floor, over at least LINE_MIN_OWN_BINS bins (white noise: 1 ± 1/√bins)
LINE_POWER_MIN = 3.0
LINE_MIN_OWN_BINS = 50


_SYM_NAMES = ("xx", "yy", "zz", "xy", "xz", "yz")
REL_FLOOR = 1e-6           # see SpacecraftProblem.channel_min_floors
SCALE_SD_MAX = 0.005       # 1σ of the J scale above which it is called not separable (θ trades 1:1 with it)
_SYM_BASIS = []
for _i, _j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
    _E = np.zeros((3, 3))
    _E[_i, _j] = _E[_j, _i] = 1.0
    _SYM_BASIS.append(_E)


def _perp_basis(s):
    """Two unit vectors perpendicular to s (and to each other)."""
    s = s / np.linalg.norm(s)
    a = np.eye(3)[int(np.argmin(np.abs(s)))]
    e1 = np.cross(s, a)
    e1 /= np.linalg.norm(e1)
    return [e1, np.cross(s, e1)]


def sym_from_vector(v) -> list[list[float]]:
    M = np.zeros((3, 3))
    for x, E in zip(v, _SYM_BASIS):
        M += x * E
    return M.tolist()


def _effect_vector(name, params, prob, wheel):
    """A declared effect's parameter vector in the column order of ``_columns``."""
    if name == "axis_misalignment":
        s_true = np.asarray(params["spin_axis_B"], float)
        s_true = s_true / np.linalg.norm(s_true)
        return np.array([e @ s_true for e in _perp_basis(prob.G[:, wheel - 1])])
    if name == "inertia_error":
        M = np.asarray(params["delta_J_kg_m2"], float)
        return np.array([M[0, 0], M[1, 1], M[2, 2], M[0, 1], M[0, 2], M[1, 2]])
    if name == "wheel_imbalance":
        U, ph = float(params["dynamic_kg_m2"]), float(params["phase_rad"])
        return np.array([U * np.cos(ph), U * np.sin(ph)])
    return np.atleast_1d(np.asarray(next(iter(params.values())), dtype=float))


class SpacecraftProblem:
    channels = ("torque_residual_Nm", "wheel_torque_residual_Nm")
    linear = True

    def __init__(self, log, model, declared, window_s: float = 1.0, wheel_speed: str = "inertial"):
        self.log = log
        # the logged wheel speed: inertial (the paper's Ω) or relative to the body (tachometers,
        # Basilisk's Omega: the wheel's absolute spin is ĝᵢᵀω + Ωᵢ, docs/design.md §7); friction acts on
        # the relative speed, momentum and the wheel's own equation on the absolute one
        self.wheel_speed = wheel_speed
        self.J = np.array(model.inertia_kg_m2, dtype=float)
        self.Jinv = np.linalg.inv(self.J)
        self.G = np.array(model.wheels.spin_axes, dtype=float).T
        self.J_RW = float(model.wheels.inertia_kg_m2)
        N = self.G.shape[1]
        self.N = N
        self.n_base = N
        self.base_init = np.ones(N)
        self.base_scale = np.ones(N)
        t = log.t_s
        dt = float(np.median(np.diff(t)))
        W = max(1, int(round(window_s / dt)))
        edges = np.arange(0, t.size, W)
        if edges[-1] != t.size - 1 and t.size - 1 - edges[-1] >= 1:
            edges = np.append(edges, t.size - 1)
        self.edges = edges
        self.T = (t[edges[1:]] - t[edges[:-1]])[:, None]
        self.t_mid = 0.5 * (t[edges[1:]] + t[edges[:-1]])
        w, O, u = log.omega_rad_s, log.Omega_rad_s, log.u_Nm
        O_abs = O + w @ self.G if wheel_speed == "relative" else O
        H = w @ self.J.T + self.J_RW * O_abs @ self.G.T
        gyro = np.cross(w, H)
        self.omega_step = w[edges[1:]] - w[edges[:-1]]
        b = (self.omega_step @ self.J.T + _window_integral(t, gyro, edges)) / self.T
        # 𝒴: columns ŝ_i u_i (zero-order hold of u, shifted by the log's alignment)
        self._t, self._u = t, u
        self.align_s = 0.0
        self.set_alignment(0.0)
        self.sgn = _window_sign(t, O, edges) / self.T
        self.Om = _window_integral(t, O, edges) / self.T
        C = mrp_to_dcm(log.mrp)
        self.has_position = bool(np.all(np.isfinite(log.r_m)))
        if self.has_position:
            rB = np.einsum("nij,nj->ni", C, log.r_m)
            rn = np.linalg.norm(log.r_m, axis=1)[:, None]
            gg = 3 * MU_EARTH / rn ** 5 * np.cross(rB, rB @ self.J.T)
        else:      # a run's time series: no position, so no gravity gradient to try
            gg = np.zeros_like(w)
        self.gg = _window_integral(t, gg, edges) / self.T
        self.mean_speed = np.abs(O).mean(axis=0)
        # rotor angles and the window means of Ω² cos/sin ψ (wheel imbalance)
        _, Ic, Is, step = _rotor_integrals(t, O)
        coherent = step < np.pi
        Ic, Is = np.where(coherent, Ic, 0.0), np.where(coherent, Is, 0.0)

        def wsum(f):
            cs = np.vstack([np.zeros((1, f.shape[1])), np.cumsum(f, axis=0)])
            return cs[edges[1:]] - cs[edges[:-1]]
        self.imb_c, self.imb_s = wsum(Ic) / self.T, wsum(Is) / self.T
        # the wheels whose rotor the log follows (only their columns mean anything)
        frac = coherent.mean(axis=0)
        self._imb_ok = frac >= IMBALANCE_COHERENT_MIN
        ok2 = np.concatenate([self._imb_ok, self._imb_ok])
        self._imb_cum = np.vstack([np.zeros((1, int(ok2.sum()))),
                                   np.cumsum(np.hstack([Ic, Is])[:, ok2], axis=0)])
        self.imbalance_sampling = []
        for i in range(N):
            ok = bool(frac[i] >= IMBALANCE_COHERENT_MIN)
            mx = float(step[:, i].max()) if step.size else 0.0
            self.imbalance_sampling.append({
                "wheel": i + 1, "max_phase_step_rad": mx,
                "fraction_phase_coherent": float(frac[i]), "identifiable": ok,
                "note": ("the log follows the rotor's phase (|Ω|·dt < π on "
                         f"{100 * frac[i]:.3g} % of the intervals)" if ok else
                         "wheel_imbalance unidentifiable at this sample rate: the rotor turns "
                         f"more than half a revolution per sample on {100 * (1 - frac[i]):.3g} % "
                         f"of the intervals (|Ω|·dt up to {mx:.3g} rad > π); following it "
                         f"needs dt < π/max|Ω| = {np.pi / max(np.abs(O[:, i]).max(), 1e-12):.3g} s. "
                         "An imbalance there aliases: the window means of a torque turning "
                         "several radians per sample are nearly uncorrelated, so it looks like "
                         "white noise and the noise judgement cannot tell it either")})
        # wheel rows: J_RW Ω̇_i = −(φ_i u_i + f_i(Ω_i)), window means: the wheel speeds carry
        # the health and the friction directly (also what the body cannot see: friction torques
        # that cancel through G's null space, the scale of J against θ)
        self._O_abs = O_abs
        self.Omega_step = O_abs[edges[1:]] - O_abs[edges[:-1]]
        bw = -self.J_RW * self.Omega_step / self.T               # (nw, N)
        # the gyroscopic columns of a misaligned axis and of an inertia error need ω, Ω
        self._w, self._O = w, O
        self.theta_ref = np.ones(N)          # θ used in the misalignment columns (set by the caller)
        self.declared = list(declared)
        # discovered terms (ground/identify/discovered_spacecraft.py): name -> columns of this
        # problem, and the terms candidates() offers beside the library
        self.discovered_columns = {}
        self.discovered_terms = []
        self._declared_keys = {(e.name, e.wheel) for e in declared}
        self.b, self.bw = b, bw
        for e in declared:
            tb, tw = self._declared_torque(e)
            self.b, self.bw = self.b - tb, self.bw - tw

    def set_alignment(self, shift_s: float) -> None:
        """u of row k acts over [t_k + shift, t_{k+1} + shift) (0: from its own row's time on;
        minus one period: over the interval that ends at its row, i.e. the row's state already
        reflects it). Window means of the shifted zero-order hold, from its exact integral."""
        t, u, edges = self._t, self._u, self.edges
        self.align_s = float(shift_s)
        Uw = self._u_integral(t[edges[:-1]] - shift_s, t[edges[1:]] - shift_s) / self.T
        self.Uw = Uw
        self.Y = np.einsum("ji,wi->wji", self.G, Uw)      # (nw, 3, N)

    def _u_integral(self, ta, tb):
        """∫ u dτ over each [ta, tb] of the zero-order hold of u (exact; extended with the
        first/last value outside the log)."""
        t, u = self._t, self._u
        cu = np.vstack([np.zeros((1, u.shape[1])), np.cumsum(u[:-1] * np.diff(t)[:, None], axis=0)])

        def C(x):
            # cumulative ZOH integral at x (extended with the first/last value outside the log)
            out = np.empty((x.size, u.shape[1]))
            for i in range(u.shape[1]):
                out[:, i] = np.interp(x, t, cu[:, i])
            lo, hi = x < t[0], x > t[-1]
            out[lo] = (x[lo] - t[0])[:, None] * u[0]
            out[hi] = cu[-1] + (x[hi] - t[-1])[:, None] * u[-1]
            return out
        return C(tb) - C(ta)

    def set_train(self, train_rows) -> None:
        """Fit and select on these windows only (an index array; None: all)."""
        self.n_train = train_rows

    # ----- noise judgement and diagnostics -------------------------------------------------
    def noise_floor(self) -> np.ndarray:
        """Per-axis floor of the window torque residual: the rate noise σ_j of the logged ω
        (Δ³ of the raw samples), differenced over a window and multiplied by J:
        √(Σ_j J_aj² 2σ_j²)/T; not below what the residual's own differences show (a log
        whose rates are noise-free still has integration error)."""
        if getattr(self, "_floor", None) is None:
            from ground.identify import noise
            w = self.log.omega_rad_s
            # a torque turning with a rotor (an imbalance) moves the rates at the spin rate,
            # aliased to high frequencies: Δ³ of the raw rates would count it as noise (and
            # hide it). Its part is removed first: Δ³ω regressed on Δ³ of ∫Ω²cos ψ, ∫Ω²sin ψ
            # (2N columns against ~10⁴ samples: clean data lose a negligible share)
            d3 = lambda x: x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]   # noqa: E731
            K = d3(self._imb_cum)
            keep = np.abs(K).max(axis=0) > 0 if K.size else np.zeros(0, bool)
            sig = np.empty(3)
            for j in range(3):
                y = d3(w[:, j])
                if keep.any() and y.size > 10 * keep.sum():
                    Kk = K[:, keep]
                    sc = np.sqrt(np.einsum("ij,ij->j", Kk, Kk))
                    c = np.linalg.lstsq(Kk / sc, y, rcond=None)[0]
                    y = y - (Kk / sc) @ c
                sig[j] = noise.MAD_TO_SIGMA * float(np.median(np.abs(y - np.median(y)))) / np.sqrt(20.0) \
                    if y.size >= 10 else noise.white_sigma_from_samples(w[:, j])
            # a torque turning with a rotor the log does not follow (several radians per
            # sample) aliases into lines at the rotor's spin frequency folded into the log's
            # band: structure, not noise. Where the log is long enough, σ comes from the
            # spectrum's high band with every rotor's line left out (noise.white_sigma_without_lines)
            dt = float(np.median(np.diff(self._t)))
            rotor_hz = np.abs(self.log.Omega_rad_s) / (2.0 * np.pi)
            self._sigma_method = []
            lines = np.full((3, self.N), np.nan)
            for j in range(3):
                est = noise.white_sigma_without_lines(w[:, j], dt, rotor_hz)
                if est["sigma"] is not None:
                    sig[j] = est["sigma"]
                    for i, e in enumerate(est["line_power_over_floor"]):
                        if e["ratio"] is not None and e["bins"] >= LINE_MIN_OWN_BINS:
                            lines[j, i] = e["ratio"]
                self._sigma_method.append(est["method"] if est["sigma"] is not None else
                                          "time-domain: robust scale (MAD) of Δ³ω, the "
                                          "rotor-angle columns of the wheels the log follows "
                                          "taken out")
            self.rotor_line_power = lines
            T = float(np.median(self.T))
            self._floor_raw = np.sqrt((self.J ** 2) @ (2.0 * sig ** 2)) / T
            self._sigma_omega = sig
            self._floor = self._floor_raw
        return self._floor

    def aliased_rotor_lines(self) -> list[dict]:
        """The wheels whose spin line stands out in the logged rates (folded into the log's
        band: the rotor turns faster than the log's Nyquist frequency), as a torque turning
        with the rotor puts it; one record per wheel: {wheel, line_power_over_floor (per body
        axis), ...}. A line counts when its mean power, over the rate noise credited to the
        body rows (the white floor, or the smallest noise credited to a noise-free log), is at
        least ``LINE_POWER_MIN``."""
        self.noise_floor()
        J = float(np.sqrt(np.mean(np.diag(self.J) ** 2)))
        sig_min = self.channel_min_floors()[0] * float(np.median(self.T)) / (np.sqrt(2.0) * J)
        sig = self._sigma_omega
        cred = np.maximum(sig, sig_min)
        out = []
        for i in range(self.N):
            ratio = self.rotor_line_power[:, i] * (sig / cred) ** 2
            if np.all(np.isnan(ratio)) or not np.nanmax(ratio) >= LINE_POWER_MIN:
                continue
            out.append({"wheel": i + 1,
                        "line_power_over_floor": [None if np.isnan(x) else float(x) for x in ratio],
                        "coherent": bool(self._imb_ok[i])})
        return out

    def judge(self, f) -> list[dict]:
        """Body axes (x, y, z) and wheel rows (one per wheel): differenced channels."""
        from ground.identify import noise

        def hp(x):
            d = np.diff(x)
            return noise.MAD_TO_SIGMA * float(np.median(np.abs(d - np.median(d)))) / np.sqrt(3.0)
        r = f.residuals[0].reshape(-1, 3)
        fl = self.noise_floor()
        mins = self.channel_min_floors()
        out = []
        # the residual's own differences (noise.credited_floor): a turning torque's window
        # means look white (the rotor turns by unrelated angles per window): its part (the
        # rotor columns) is taken out of them first, as in noise_floor
        nt = getattr(self, "n_train", None)
        rows = slice(None) if nt is None else nt
        # where the rates carry a rotor's aliased line, the residual's differences are that
        # torque (it turns by unrelated angles from window to window): not credited as noise
        aliased = bool(self.aliased_rotor_lines())
        X = np.hstack([self.imb_c[rows][:, self._imb_ok], self.imb_s[rows][:, self._imb_ok]])
        X = X[:, np.abs(X).max(axis=0) > 0] if X.size else X
        for a, ax in enumerate("xyz"):
            ra = r[:, a]
            rh = ra
            if X.shape[1] and X.shape[0] == ra.size and ra.size > 10 * X.shape[1]:
                sc = np.sqrt(np.einsum("ij,ij->j", X, X))
                rh = ra - (X / sc) @ np.linalg.lstsq(X / sc, ra, rcond=None)[0]
            j = noise.judge(f"torque_residual_{ax}_Nm", ra,
                            noise.credited_floor(fl[a], 0.0 if aliased else hp(rh), mins[0]),
                            differenced=True)
            j["fit_channel"] = 0
            out.append(j)
        if len(f.residuals) > 1:
            rw = f.residuals[1].reshape(-1, self.N)
            fw = self.wheel_noise_floor()
            for i in range(self.N):
                j = noise.judge(f"wheel{i + 1}_torque_residual_Nm", rw[:, i],
                                noise.credited_floor(fw[i], hp(rw[:, i]), mins[1]),
                                differenced=True)
                j["fit_channel"] = 1
                out.append(j)
        return out

    def window_mean(self, f):
        return _window_integral(self._t, f, self.edges) / self.T

    def diagnostic_groups(self, rows=slice(None)):
        from ground.identify.diagnose import Group
        t = self._t
        nw = self.T.shape[0]
        E = np.eye(3)

        def along_axes(x):                       # (nw, m) -> (nw*3, 3m): x_k e_a
            x = x[rows]
            return np.einsum("wk,ab->wakb", x, E).reshape(x.shape[0] * 3, -1)
        w = self.log.omega_rad_s
        tm = self.t_mid
        tt = (tm - tm.mean()) / max(np.ptp(tm), 1e-9)
        g = [Group("a constant body torque", None, along_axes(np.ones((nw, 1))), "constant"),
             Group("a slow drift in time", None, along_axes(np.column_stack([tt, tt ** 2])), "drift")]
        C = mrp_to_dcm(self.log.mrp)
        if self.has_position:
            n_orb = np.sqrt(MU_EARTH / np.mean(np.linalg.norm(self.log.r_m, axis=1)) ** 3)
            g.append(Group("orbit-rate harmonics (n, 2n) in body axes", None,
                           along_axes(np.column_stack([np.cos(n_orb * tm), np.sin(n_orb * tm),
                                                       np.cos(2 * n_orb * tm),
                                                       np.sin(2 * n_orb * tm)])),
                           "orbit_harmonics"))
            rB = np.einsum("nij,nj->ni", C,
                           self.log.r_m / np.linalg.norm(self.log.r_m, axis=1)[:, None])
            g.append(Group("the orbit position seen in body axes (r̂_B: a field-linked torque "
                           "such as a residual magnetic dipole)", None,
                           along_axes(self.window_mean(rB)), "position_body"))
        g += [Group("ω̇ (each body rate's change, as an inertia error would give)", None,
                   along_axes(self.omega_step / self.T), "omega_dot")]
        # ω × (E_k ω) for the six symmetric basis matrices E_k
        cols = []
        for (i, j) in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
            Ek = np.zeros((3, 3))
            Ek[i, j] = Ek[j, i] = 1.0
            cols.append(self.window_mean(np.cross(w, w @ Ek.T)))
        g.append(Group("ω × (ΔJ ω) (a gyroscopic torque of an inertia error)", None,
                       np.stack(cols, axis=2)[rows].reshape(-1, 6), "omega_cross_dJ_omega"))
        g.append(Group("a torque fixed in the inertial frame (e.g. solar pressure over a short arc)",
                       None, np.stack([self.window_mean(C[:, :, j]) for j in range(3)],
                                      axis=2)[rows].reshape(-1, 3), "inertial_fixed"))
        O = self.log.Omega_rad_s
        du = np.vstack([self._u[self.edges[1:]] - self._u[self.edges[:-1]]])
        steps = np.einsum("ji,wi->wji", self.G, du / self.T)[rows].reshape(-1, self.N)
        g.append(Group("the command steps (a sample-alignment difference)", None, steps,
                       "command_steps"))
        for i in range(self.N):
            k = i + 1
            if self._imb_ok[i]:        # a wheel whose rotor the log follows
                g.append(Group(f"rotor-angle harmonic 1 × Ω_{k}² of wheel {k} along each body "
                               "axis (a torque turning with the rotor: an imbalance)", k,
                               np.concatenate([along_axes(self.imb_c[:, i:i + 1]),
                                               along_axes(self.imb_s[:, i:i + 1])], axis=1),
                               f"rotor_harmonic_1_Omega{k}2"))
            g.append(Group(f"wheel {k}'s torque u_{k} along each body axis (a misaligned spin "
                           "axis or a torque error)", k, along_axes(self.Uw[:, i:i + 1]), f"u{k}"))
            g.append(Group(f"Ω_{k} along each body axis", k, along_axes(self.Om[:, i:i + 1]),
                           f"Omega{k}"))
            g.append(Group(f"sign(Ω_{k}) along each body axis (a friction-like torque)", k,
                           along_axes(self.sgn[:, i:i + 1]), f"sign_Omega{k}"))
            g.append(Group(f"u_{k}·|Ω_{k}| along each body axis", k,
                           along_axes(self.window_mean((self._u[:, i] * np.abs(O[:, i]))[:, None])),
                           f"u{k}_absOmega{k}"))
            low = self.low_speed_signals(i)
            if low is not None:
                band, X = low
                g.append(Group(f"wheel {k} at rest or near zero speed (|Ω_{k}| ≤ {band:.3g} rad/s): "
                               "stick-slip, where friction holds the wheel and neither u_{k} nor "
                               f"sign(Ω_{k}) acts as the model says (stiction)", k, along_axes(X),
                               f"low_speed{k}"))
        return g

    def wheel_diagnostic_groups(self, i, rows=slice(None)):
        """The diagnostic library on wheel i's own rows (−J_RW ΔΩ_i/T against θ_i u_i and the
        friction in the model): what a wheel-local residual follows (every entry carries the
        wheel). Window means of generic signals of that wheel: a constant, a drift, Ω, sign Ω,
        products of its channels (u|Ω|, Ω|Ω|, u|u|), its command steps, the body's
        acceleration along its axis, its rotor-angle harmonic, its low-speed intervals."""
        from ground.identify.diagnose import Group
        k = i + 1
        nw = self.T.shape[0]
        tm = self.t_mid
        tt = (tm - tm.mean()) / max(np.ptp(tm), 1e-9)
        O, u = self.log.Omega_rad_s[:, i:i + 1], self._u[:, i:i + 1]
        du = (self._u[self.edges[1:], i] - self._u[self.edges[:-1], i]) / self.T[:, 0]
        g = [Group(f"a constant torque on wheel {k} (a bias of its drive or bearing)", k,
                   np.ones((nw, 1)), f"wheel{k}_constant"),
             Group(f"a slow drift in time of wheel {k}'s torque", k, np.column_stack([tt, tt ** 2]),
                   f"wheel{k}_drift"),
             Group(f"Ω_{k} (a torque on wheel {k} linear in its speed)", k, self.Om[:, i:i + 1],
                   f"wheel{k}_Omega"),
             Group(f"sign(Ω_{k}) (a friction-like torque on wheel {k})", k, self.sgn[:, i:i + 1],
                   f"wheel{k}_sign_Omega"),
             Group(f"u_{k}·|Ω_{k}| (wheel {k}'s torque per command changing with speed: a "
                   "back-EMF-like droop)", k, self.window_mean(u * np.abs(O)),
                   f"wheel{k}_u_absOmega"),
             Group(f"Ω_{k}·|Ω_{k}| (a drag on wheel {k} growing with the square of its speed)", k,
                   self.window_mean(O * np.abs(O)), f"wheel{k}_Omega_absOmega"),
             Group(f"u_{k}·|u_{k}| (wheel {k}'s torque not proportional to its command)", k,
                   self.window_mean(u * np.abs(u)), f"wheel{k}_u_absu"),
             Group(f"wheel {k}'s command steps (a sample-alignment or delay difference)", k,
                   du[:, None], f"wheel{k}_command_steps"),
             Group(f"the body's acceleration along ŝ_{k} (a wheel speed logged relative to the "
                   "body, or a wheel inertia error)", k,
                   (self.omega_step @ self.G[:, i] / self.T[:, 0])[:, None], f"wheel{k}_gdot_omega")]
        if self._imb_ok[i]:
            g.append(Group(f"rotor-angle harmonic 1 × Ω_{k}² of wheel {k} (a torque ripple with "
                           "the rotor angle)", k,
                           np.column_stack([self.imb_c[:, i], self.imb_s[:, i]]),
                           f"wheel{k}_rotor_harmonic_1"))
        low = self.low_speed_signals(i)
        if low is not None:
            band, X = low
            g.append(Group(f"wheel {k} at rest or near zero speed (|Ω_{k}| ≤ {band:.3g} rad/s): "
                           "stick-slip", k, X, f"wheel{k}_low_speed"))
        return [Group(x.signature, x.wheel, x.X[rows], x.key) for x in g]

    def low_speed_signals(self, i):
        """(band, window means while wheel i is near zero speed) for wheel i, or None.

        Two kinds of interval: *at rest* (both ends within three standard deviations of the
        wheel's speed noise from zero, the noise from the speed's second differences), where a
        wheel held by friction puts no torque on the body, so the model's u_i and sign(Ω_i)
        there are wrong by what they predict; and *near zero* (an end within ``band``, the
        0.99 quantile of the speed's change per sample: a wheel that close can reach zero, and
        stick, between two samples, which sign(Ω) on the samples' line does not follow).
        Columns: u_i and the model's sign integral over the rest intervals, and 1, u_i, sign(Ω_i)
        over the near-zero ones. None for a wheel that never moves, never comes near zero, or
        is near zero nearly all the time (then the columns are its u and sign columns)."""
        O = self.log.Omega_rad_s[:, i]
        step = np.abs(np.diff(O))
        moving = step[step > 0]
        if moving.size < 10:
            return None
        band = float(np.quantile(moving, 0.99))
        t = self._t
        dt = np.diff(t)
        # the speed noise from its second differences, less the change the commands make in them
        # (J_RW ΔΩ = −θ u dt over an interval: held torques that change would count as noise)
        d2 = np.diff(O, 2) + float(self.theta_ref[i]) / self.J_RW * np.diff(dt * self._u[:-1, i])
        sigma = float(np.median(np.abs(d2))) / 0.6745 / np.sqrt(6.0) if d2.size else 0.0
        rest = (np.abs(O[:-1]) <= 3.0 * sigma) & (np.abs(O[1:]) <= 3.0 * sigma)
        near = (np.abs(O[:-1]) <= band) | (np.abs(O[1:]) <= band)
        if not 0.0 < float(near.mean()) <= 0.95:
            return None
        seg_sign = _interval_sign(O)             # the model's sign, as _window_sign takes it
        u = self._u[:-1, i]
        per = np.column_stack([rest * u, rest * seg_sign, near, near * u, near * seg_sign])
        # per-interval values, held over each interval: the window means as _window_zoh takes them
        X = _window_zoh(t, np.vstack([per, np.zeros((1, per.shape[1]))]), self.edges) / self.T
        return band, X

    def absorb_unresolved_inertia(self, bic_threshold: float) -> dict | None:
        """An inertia difference below the inertia candidate's resolution floor (0.5 % of the
        largest inertia) that the data still see (a noise-free log from another simulator,
        whose mass properties include its wheels' transverse inertia and the like) is not an
        effect the tool can claim, nor an unknown one: it is fitted once, on the nominal model,
        added to the model as declared (so that it does not bias θ or hide an effect), and
        reported under ``below_resolution``. None when it is resolved (then it is a candidate
        like any other) or not significant."""
        cand = [t for t in self.candidates() if t.effect == "inertia_error"]
        if not cand:
            return None
        # fitted together with the library's other spacecraft-wide terms (a constant torque,
        # the gravity gradient, friction of every wheel), so that what they explain is not
        # taken for an inertia difference; only the inertia part is kept
        others = [t for t in self.candidates() if t.wheel is None and t.effect != "inertia_error"]
        f0 = engine_fit(self, others)
        f1 = engine_fit(self, others + cand)
        v = np.asarray(f1.values[-1], float)
        resolved = bool(np.max(np.abs(v) / cand[0].floor) >= 1.0)
        gain = f0.objective - f1.objective
        n = float(f0.n.sum())
        if resolved or not gain > bic_threshold + cand[0].k * np.log(n):
            return None
        from ground.identify.model import EffectSpec
        M = np.asarray(sym_from_vector(v))
        e = EffectSpec("inertia_error", None, {"delta_J_kg_m2": M.tolist()})
        tb, tw = self._declared_torque(e)
        self.b, self.bw = self.b - tb, self.bw - tw
        self.declared.append(e)
        self._declared_keys.add(("inertia_error", None))
        self._minfloor = None
        return {"name": "inertia_error", "parameters": {"delta_J_kg_m2": M.tolist()},
                "resolution_kg_m2": float(cand[0].floor[0]), "objective_gain": float(gain),
                "note": "an inertia difference below the resolution of the inertia_error "
                        "candidate, seen by a log with (nearly) no noise: taken into the model "
                        "as declared, not reported as an effect"}

    def _declared_torque(self, e):
        A3, AW, names = self._columns(e.name, e.wheel)
        v = _effect_vector(e.name, e.parameters, self, e.wheel)
        return np.einsum("wjk,k->wj", A3, v), np.einsum("wjk,k->wj", AW, v)

    def register_columns(self, name, wheel, A3, AW, names) -> None:
        """Columns of a term outside the vocabulary (a discovered candidate,
        :mod:`ground.identify.discovery`), looked up by :meth:`_columns`."""
        if getattr(self, "_extra_columns", None) is None:
            self._extra_columns = {}
        self._extra_columns[(name, wheel)] = (A3, AW, tuple(names))

    def _columns(self, name, wheel):
        """(body columns (nw, 3, k), wheel-row columns (nw, N, k), parameter names)."""
        extra = getattr(self, "_extra_columns", None)
        if extra and (name, wheel) in extra:
            return extra[(name, wheel)]
        nw, N = self.T.shape[0], self.N
        zW = lambda k: np.zeros((nw, N, k))   # noqa: E731
        if name in self.discovered_columns:
            return self.discovered_columns[name](self)
        if name in ("coulomb_friction", "viscous_friction") and wheel is None:
            # the group hypothesis: the same kind of friction in every wheel (own values)
            parts = [self._columns(name, i + 1) for i in range(N)]
            return (np.concatenate([p[0] for p in parts], axis=2),
                    np.concatenate([p[1] for p in parts], axis=2),
                    tuple(f"{p[2][0]}[wheel {i + 1}]" for i, p in enumerate(parts)))
        if name in ("coulomb_friction", "viscous_friction"):
            i = wheel - 1
            x = self.sgn[:, i] if name == "coulomb_friction" else self.Om[:, i]
            AW = zW(1)
            AW[:, i, 0] = x
            key = "torque_Nm" if name == "coulomb_friction" else "coefficient_Nm_s_per_rad"
            return (x[:, None] * self.G[:, i][None, :])[:, :, None], AW, (key,)
        if name == "gravity_gradient":
            return self.gg[:, :, None], zW(1), ("scale",)
        if name == "constant_torque":
            return (np.broadcast_to(np.eye(3)[None], (nw, 3, 3)).copy(), zW(3),
                    ("torque_Nm[0]", "torque_Nm[1]", "torque_Nm[2]"))
        if name == "axis_misalignment":
            # the true axis ŝ_i + a e1 + b e2 (e1, e2 ⊥ ŝ_i): torque θ_i u_i Δŝ_i (θ̂ from the
            # nominal fit: the product is what the body sees) and the gyroscopic part
            # −ω × (J_RW Δŝ_i Ω_i)
            i = wheel - 1
            E = _perp_basis(self.G[:, i])
            th = self.theta_ref[i]
            cols = []
            AW = zW(2)
            for k, e in enumerate(E):
                gy = self.window_mean(np.cross(self._w, self.J_RW * self._O[:, i:i + 1] * e[None, :]))
                cols.append(th * self.Uw[:, i:i + 1] * e[None, :] - gy)
                if self.wheel_speed == "relative":
                    # the wheel's absolute speed is Ω_i + ŝ_iᵀω with the true axis: its row
                    # −J_RW ΔΩ_abs/T, built with the nominal axis, is off by J_RW Δŝᵀ Δω/T
                    AW[:, i, k] = self.J_RW * (self.omega_step @ e) / self.T[:, 0]
            return np.stack(cols, axis=2), AW, ("spin_axis_B_perp[0]", "spin_axis_B_perp[1]")
        if name == "wheel_imbalance":
            # U_d e(ψ + φ) Ω² = p_a Ω² (cos ψ â + sin ψ b̂) + p_b Ω² (cos ψ b̂ − sin ψ â)
            i = wheel - 1
            a, bb = _perp_basis(self.G[:, i])
            c, sn = self.imb_c[:, i:i + 1], self.imb_s[:, i:i + 1]
            cols = [c * a[None, :] + sn * bb[None, :], c * bb[None, :] - sn * a[None, :]]
            return np.stack(cols, axis=2), zW(2), ("dynamic_kg_m2_cos", "dynamic_kg_m2_sin")
        if name == "inertia_error":
            # J_true = J + ΔJ: the residual is −(ΔJ Δω/T + ∫ ω × (ΔJ ω) dτ / T); six ΔJ terms
            cols = []
            for Ek in _SYM_BASIS:
                gy = self.window_mean(np.cross(self._w, self._w @ Ek.T))
                cols.append(-(self.omega_step @ Ek.T / self.T + gy))
            return np.stack(cols, axis=2), zW(6), tuple(f"delta_J[{k}]" for k in _SYM_NAMES)
        raise KeyError(name)

    def inertia_scale_note(self, v, cov) -> dict:
        """Can the data tell the scale of J from the health θ? (J → (1+ε)J with θ → θ/(1+ε)
        leaves the body rows nearly unchanged; only the wheel-speed rows and the wheel-momentum
        term tell them apart.) ε̂ = ⟨ΔJ, J⟩/⟨J, J⟩ (Frobenius) and its 1σ from the fit; above
        ``SCALE_SD_MAX`` the scale component is removed from the reported ΔJ and said so."""
        Jv = np.array([self.J[0, 0], self.J[1, 1], self.J[2, 2],
                       2 * self.J[0, 1], 2 * self.J[0, 2], 2 * self.J[1, 2]])
        JJ = float(np.sum(self.J * self.J))
        eps = float(Jv @ v) / JJ
        c = np.asarray(cov, float)
        sd = float(np.sqrt(max(Jv @ c @ Jv, 0.0))) / JJ if np.all(np.isfinite(c)) else float("inf")
        out = {"inertia_scale": {"epsilon": eps, "epsilon_sd": sd,
                                 "meaning": "ΔJ's component along J: J_true ≈ (1 + ε) J + shape"}}
        if not sd < SCALE_SD_MAX:
            shape = np.asarray(sym_from_vector(v)) - eps * self.J
            out["inertia_scale"]["separable"] = False
            out["inertia_scale"]["note"] = (
                "the data cannot separate the scale of J from the health θ (1σ of the scale "
                f"{100 * sd:.3g} %): the reported ΔJ has no component along J; θ carries the scale")
            out["scale_removed"] = shape.tolist()
        else:
            out["inertia_scale"]["separable"] = True
            out["inertia_scale"]["note"] = ("the wheel-speed rows fix θ, so the scale of J is "
                                            f"determined: ε = {eps:.4g} ± {sd:.2g}")
        return out

    def _column_set(self, name, wheel):
        return self._columns(name, wheel)[0]

    def candidates(self) -> list[Term]:
        one = lambda x: np.array([float(x)])   # noqa: E731
        c = []
        for i in range(1, self.N + 1):
            c.append(Term("coulomb_friction", i, ("torque_Nm",), [one(0)], one(1e-4), one(0.0),
                          one(1.0), regressor_name=f"sign(Omega{i})"))
            c.append(Term("viscous_friction", i, ("coefficient_Nm_s_per_rad",), [one(0)],
                          one(1e-7), one(0.0), one(1.0), regressor_name=f"Omega{i}"))
        # group hypotheses: friction of one kind in every wheel (its own value per wheel). A
        # greedy search one wheel at a time can be led astray when every wheel has it (the
        # unmodelled friction of all wheels biases θ, and an inertia or constant-torque term
        # then fits the bias); the group is reported wheel by wheel
        N = self.N
        c.append(Term("coulomb_friction", None, tuple(f"torque_Nm[wheel {i}]" for i in range(1, N + 1)),
                      [np.zeros(N)], np.full(N, 1e-4), np.full(N, -1.0), np.ones(N),
                      regressor_name="sign(Omega)"))
        c[-1].group = True
        c.append(Term("viscous_friction", None,
                      tuple(f"coefficient_Nm_s_per_rad[wheel {i}]" for i in range(1, N + 1)),
                      [np.zeros(N)], np.full(N, 1e-7), np.full(N, -1.0), np.ones(N),
                      regressor_name="Omega"))
        c[-1].group = True
        if self.has_position:
            c.append(Term("gravity_gradient", None, ("scale",), [one(0)], one(1.0), one(0.0),
                          one(100.0), regressor_name="gravity_gradient"))
        c.append(Term("constant_torque", None, ("torque_Nm[0]", "torque_Nm[1]", "torque_Nm[2]"),
                      [np.zeros(3)], np.full(3, 1e-5), np.full(3, -1.0), np.full(3, 1.0),
                      regressor_name="time"))
        for i in range(1, self.N + 1):
            c.append(Term("axis_misalignment", i, ("spin_axis_B_perp[0]", "spin_axis_B_perp[1]"),
                          [np.zeros(2)], np.full(2, 1e-2), np.full(2, -1.0), np.full(2, 1.0),
                          regressor_name=f"u{i}"))
        for i in range(1, self.N + 1):
            if self.imbalance_sampling[i - 1]["identifiable"]:
                c.append(Term("wheel_imbalance", i, ("dynamic_kg_m2_cos", "dynamic_kg_m2_sin"),
                              [np.zeros(2)], np.full(2, 1e-7), np.full(2, -1e-2), np.full(2, 1e-2),
                              regressor_name=f"rotor angle {i}"))
        # an inertia error beyond 30 % of the largest inertia is not an error of the model but
        # the θ–J scale trade (J → (1+ε)J, θ → θ/(1+ε)) running away: out of bounds
        jmax = 0.3 * float(np.max(np.abs(self.J)))
        c.append(Term("inertia_error", None, tuple(f"delta_J[{k}]" for k in _SYM_NAMES),
                      [np.zeros(6)], np.full(6, 1e-2), np.full(6, -jmax), np.full(6, jmax),
                      regressor_name="omega_dot"))
        for t in c:
            t.off = np.zeros(t.k)
            # resolution floors: an inertia error below 0.5 % of the largest inertia, a tilt
            # below 0.1° (1.7e-3 rad) are not told from the discretisation of the log
            if t.effect == "inertia_error":
                t.floor = np.full(t.k, 5e-3 * float(np.max(np.abs(self.J))))
            elif t.effect == "axis_misalignment":
                t.floor = np.full(t.k, 1.7e-3)
            elif t.effect == "gravity_gradient":
                # the field's own scale is 1; a scale below 2 % of it is a rounding of whatever
                # else the log holds (a noise-free log resolves any torque), not the field
                t.floor = np.full(t.k, 0.02)
        c += self.discovered_terms
        declared = getattr(self, "_declared_keys", set())
        return [t for t in c if t.key not in declared]

    def design(self, terms):
        """A, b (body rows, then wheel rows), parameter slices; ``row_channel`` says which."""
        parts = [self._columns(t.effect, t.wheel) for t in terms]
        YW = np.einsum("ij,wj->wij", np.eye(self.N), self.Uw)          # (nw, N, N)
        A3 = np.concatenate([self.Y] + [p[0] for p in parts], axis=2)    # (nw, 3, k)
        AW = np.concatenate([YW] + [p[1] for p in parts], axis=2)        # (nw, N, k)
        b3, bw = self.b, self.bw
        nt = getattr(self, "n_train", None)
        if nt is not None:
            A3, AW, b3, bw = A3[nt], AW[nt], b3[nt], bw[nt]
        k = A3.shape[2]
        A = np.vstack([A3.reshape(-1, k), AW.reshape(-1, k)])
        b = np.concatenate([b3.reshape(-1), bw.reshape(-1)])
        self.row_channel = np.concatenate([np.zeros(b3.size, dtype=int),
                                           np.ones(bw.size, dtype=int)])
        slices, pos = [], self.N
        for t in terms:
            slices.append(slice(pos, pos + t.k))
            pos += t.k
        return A, b, slices

    def channel_min_floors(self) -> np.ndarray:
        """The smallest noise level each row group is credited with: ``REL_FLOOR`` of the RMS
        of its data (a noise-free log, e.g. a simulation's own state, is explained to one part
        in 10⁶ of its signal, not to the digits it was printed with)."""
        if getattr(self, "_minfloor", None) is None:
            self._minfloor = np.array([REL_FLOOR * float(np.sqrt(np.mean(self.b ** 2))),
                                       REL_FLOOR * float(np.sqrt(np.mean(self.bw ** 2)))]) + 1e-300
        return self._minfloor

    def channel_floors(self) -> np.ndarray:
        """Starting weights of the two row groups: their noise floors (N·m)."""
        fb = float(np.sqrt(np.mean(self.noise_floor() ** 2)))
        # (starting weights only: the floor of the last alignment serves while an alignment
        # is scanned; judge takes the one of the current alignment)
        fw = self._wfloor if getattr(self, "_wfloor", None) is not None else self.wheel_noise_floor()
        return np.maximum(np.array([fb, float(np.sqrt(np.mean(fw ** 2)))]),
                          self.channel_min_floors())

    def wheel_noise_floor(self) -> np.ndarray:
        """Per-wheel floor of the wheel rows: J_RW √2 σ_Ω / T, σ_Ω the white noise of the
        logged speed. What the model cannot predict in principle: per sample interval, the
        wheel's own equation J_RW ΔΩ_k = −θ ∫u dτ + (friction, smooth or stepping where the
        speed reverses) leaves J_RW Δn; θ and a constant are fitted per wheel by least squares
        (the commands change every sample: Δ³ of the raw speeds counts their changes as noise,
        10³ times the noise of a noise-free log), and σ_Ω = MAD(Δe)/(√6 J_RW) of what is left
        (its first difference removes what is smooth, the median ignores the steps)."""
        if getattr(self, "_wfloor", None) is None or self._wfloor_shift != self.align_s:
            from ground.identify import noise
            t = self._t
            U = self._u_integral(t[:-1] - self.align_s, t[1:] - self.align_s)
            d = self.J_RW * np.diff(self._O_abs, axis=0)
            sig = np.empty(self.N)
            for i in range(self.N):
                X = np.column_stack([U[:, i], np.ones(U.shape[0])])
                e = d[:, i] - X @ np.linalg.lstsq(X, d[:, i], rcond=None)[0]
                de = np.diff(e)
                sig[i] = (noise.MAD_TO_SIGMA * float(np.median(np.abs(de - np.median(de))))
                          / (np.sqrt(6.0) * self.J_RW)) if de.size >= 10 else \
                    noise.white_sigma_from_samples(self._O[:, i])
            self._sigma_Omega = sig
            self._wfloor = self.J_RW * np.sqrt(2.0) * sig / float(np.median(self.T))
            self._wfloor_shift = self.align_s
        return self._wfloor

    def _all(self, terms):
        nt = getattr(self, "n_train", None)
        self.n_train = None
        try:
            return self.design(terms)
        finally:
            self.n_train = nt

    def residual_all(self, base, terms, values) -> np.ndarray:
        """Body rows of b − A x over every window (the held-out ones too), (nw, 3)."""
        A, b, _ = self._all(terms)
        x = np.concatenate([np.asarray(base, float)] + [np.asarray(v, float) for v in values])
        r = b - A @ x
        nw = self.T.shape[0]
        return r[: nw * 3].reshape(-1, 3)

    def wheel_residual_all(self, base, terms, values) -> np.ndarray:
        A, b, _ = self._all(terms)
        x = np.concatenate([np.asarray(base, float)] + [np.asarray(v, float) for v in values])
        r = b - A @ x
        nw = self.T.shape[0]
        return r[nw * 3:].reshape(-1, self.N)

    def omega_error(self, residual: np.ndarray, rows=slice(None)) -> np.ndarray:
        """Window-ahead body-rate prediction error (rad/s), rows (nw, 3)."""
        r = residual.reshape(-1, 3)
        return (r * self.T[rows]) @ self.Jinv.T

    def regressor(self, term, base, terms, values):
        if term.effect in ("coulomb_friction", "viscous_friction") and term.wheel is None:
            return "window-mean |Omega| of all wheels (rad/s)", np.abs(self.Om).mean(axis=1)
        if term.effect == "coulomb_friction" or term.effect == "viscous_friction":
            return f"window-mean Omega{term.wheel} (rad/s)", self.Om[:, term.wheel - 1]
        if term.effect == "axis_misalignment":
            return f"window-mean u{term.wheel} (N·m)", self.Uw[:, term.wheel - 1]
        if term.effect == "wheel_imbalance":
            i = term.wheel - 1
            return (f"window-mean |Ω{term.wheel}² e(ψ{term.wheel})| (rad²/s²)",
                    np.hypot(self.imb_c[:, i], self.imb_s[:, i]))
        if term.effect == "inertia_error":
            return "|window-mean ω̇| (rad/s²)", np.linalg.norm(self.omega_step / self.T, axis=1)
        if term.effect == "gravity_gradient":
            return "gravity-gradient torque |.| (N·m)", np.linalg.norm(self.gg, axis=1)
        return "t [s]", self.t_mid
