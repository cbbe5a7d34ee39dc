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

so each row is a window-mean torque in N·m and the residual b − 𝒴θ − Σ regressor·p is the
torque the model does not explain. The engine fits θ (base parameters) and the chosen
effects by exact least squares. Integrals: trapezoid on the samples (u: zero-order hold).
"""
from __future__ import annotations

import numpy as np

from ground.identify.engine import Term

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


def _window_sign(t, O, edges):
    """∫ sign(Ω) dτ over each window with Ω linear between samples: an interval whose ends
    have opposite signs contributes s_k·f + s_{k+1}·(1 − f) of its length, f the fraction
    before the crossing (the trapezoid rule is off by up to half an interval per reversal)."""
    s = np.sign(O)
    dt = np.diff(t)[:, None]
    a, b = O[:-1], O[1:]
    cross = (a * b) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(cross, a / (a - b), 0.5)
    seg = np.where(cross, s[:-1] * f + s[1:] * (1.0 - f), 0.5 * (s[:-1] + s[1:])) * dt
    c = np.vstack([np.zeros((1, O.shape[1])), np.cumsum(seg, axis=0)])
    return c[edges[1:]] - c[edges[:-1]]


def _window_zoh(t, f, edges):
    dt = np.diff(t)[:, None]
    seg = f[:-1] * dt
    c = np.vstack([np.zeros((1, f.shape[1])), np.cumsum(seg, axis=0)])
    return c[edges[1:]] - c[edges[:-1]]


class SpacecraftProblem:
    channels = ("torque_residual_Nm",)
    linear = True

    def __init__(self, log, model, declared, window_s: float = 1.0):
        self.log = log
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
        H = w @ self.J.T + self.J_RW * O @ self.G.T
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
        for e in declared:
            b = b - self._declared_torque(e)
        self._declared_keys = {(e.name, e.wheel) for e in declared}
        self.b = b

    def set_alignment(self, shift_s: float) -> None:
        """u of row k acts over [t_k + shift, t_{k+1} + shift) (0: from its own row's time on;
        minus one period: over the interval that ends at its row, i.e. the row's state already
        reflects it). Window means of the shifted zero-order hold, from its exact integral."""
        t, u, edges = self._t, self._u, self.edges
        self.align_s = float(shift_s)
        cu = np.vstack([np.zeros((1, u.shape[1])), np.cumsum(u[:-1] * np.diff(t)[:, None], axis=0)])
        ta, tb = t[edges[:-1]] - shift_s, t[edges[1:]] - shift_s

        def C(x):
            # cumulative ZOH integral at x (extended with the first/last value outside the log)
            out = np.empty((x.size, u.shape[1]))
            for i in range(u.shape[1]):
                out[:, i] = np.interp(x, t, cu[:, i])
            lo, hi = x < t[0], x > t[-1]
            out[lo] = (x[lo] - t[0])[:, None] * u[0]
            out[hi] = cu[-1] + (x[hi] - t[-1])[:, None] * u[-1]
            return out
        Uw = (C(tb) - C(ta)) / self.T
        self.Uw = Uw
        self.Y = np.einsum("ji,wi->wji", self.G, Uw)      # (nw, 3, N)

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
            sig = np.array([noise.white_sigma_from_samples(w[:, j]) for j in range(3)])
            T = float(np.median(self.T))
            self._floor_raw = np.sqrt((self.J ** 2) @ (2.0 * sig ** 2)) / T
            self._sigma_omega = sig
            self._floor = self._floor_raw
        return self._floor

    def judge(self, f) -> list[dict]:
        from ground.identify import noise
        r = f.residuals[0].reshape(-1, 3)
        fl = self.noise_floor()
        out = []
        for a, ax in enumerate("xyz"):
            ra = r[:, a]
            d = np.diff(ra)
            hp = noise.MAD_TO_SIGMA * float(np.median(np.abs(d - np.median(d)))) / np.sqrt(3.0)
            out.append(noise.judge(f"torque_residual_{ax}_Nm", ra, max(fl[a], hp),
                                   differenced=True))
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
            g.append(Group(f"wheel {k}'s torque u_{k} along each body axis (a misaligned spin "
                           "axis or a torque error)", k, along_axes(self.Uw[:, i:i + 1]), f"u{k}"))
            g.append(Group(f"Ω_{k} along each body axis", k, along_axes(self.Om[:, i:i + 1]),
                           f"Omega{k}"))
            g.append(Group(f"sign(Ω_{k}) along each body axis (a friction-like torque)", k,
                           along_axes(self.sgn[:, i:i + 1]), f"sign_Omega{k}"))
            g.append(Group(f"u_{k}·|Ω_{k}| along each body axis", k,
                           along_axes(self.window_mean((self._u[:, i] * np.abs(O[:, i]))[:, None])),
                           f"u{k}_absOmega{k}"))
        return g

    def _declared_torque(self, e):
        cols = self._column_set(e.name, e.wheel)        # (nw, 3, k)
        v = np.atleast_1d(np.asarray(next(iter(e.parameters.values())), dtype=float))
        return np.einsum("wjk,k->wj", cols, v)

    def _column_set(self, name, wheel):
        nw = self.T.shape[0]
        if name == "coulomb_friction":
            i = wheel - 1
            return (self.sgn[:, i, None] * self.G[:, i][None, :])[:, :, None]
        if name == "viscous_friction":
            i = wheel - 1
            return (self.Om[:, i, None] * self.G[:, i][None, :])[:, :, None]
        if name == "gravity_gradient":
            return self.gg[:, :, None]
        if name == "constant_torque":
            return np.broadcast_to(np.eye(3)[None], (nw, 3, 3)).copy()
        raise KeyError(name)

    def candidates(self) -> list[Term]:
        one = lambda x: np.array([float(x)])   # noqa: E731
        c = []
        for i in range(1, self.N + 1):
            c.append(Term("coulomb_friction", i, ("torque_Nm",), [one(0)], one(1e-4), one(0.0),
                          one(1.0), regressor_name=f"sign(Omega{i})"))
            c.append(Term("viscous_friction", i, ("coefficient_Nm_s_per_rad",), [one(0)],
                          one(1e-7), one(0.0), one(1.0), regressor_name=f"Omega{i}"))
        if self.has_position:
            c.append(Term("gravity_gradient", None, ("scale",), [one(0)], one(1.0), one(0.0),
                          one(100.0), regressor_name="gravity_gradient"))
        c.append(Term("constant_torque", None, ("torque_Nm[0]", "torque_Nm[1]", "torque_Nm[2]"),
                      [np.zeros(3)], np.full(3, 1e-5), np.full(3, -1.0), np.full(3, 1.0),
                      regressor_name="time"))
        for t in c:
            t.off = np.zeros(t.k)
        declared = getattr(self, "_declared_keys", set())
        return [t for t in c if t.key not in declared]

    def design(self, terms):
        cols = [self.Y] + [self._column_set(t.effect, t.wheel) for t in terms]
        A3 = np.concatenate(cols, axis=2)                  # (nw, 3, k)
        nt = getattr(self, "n_train", None)
        A3b = self.b
        if nt is not None:
            A3, A3b = A3[nt], A3b[nt]
        A = A3.reshape(-1, A3.shape[2])
        b = A3b.reshape(-1)
        slices, pos = [], self.N
        for t in terms:
            slices.append(slice(pos, pos + t.k))
            pos += t.k
        return A, b, slices

    def residual_all(self, base, terms, values) -> np.ndarray:
        """b − A x over every window (the held-out ones too), rows (nw, 3)."""
        nt = getattr(self, "n_train", None)
        self.n_train = None
        try:
            A, b, slices = self.design(terms)
        finally:
            self.n_train = nt
        x = np.concatenate([np.asarray(base, float)] + [np.asarray(v, float) for v in values])
        return (b - A @ x).reshape(-1, 3)

    def omega_error(self, residual: np.ndarray, rows=slice(None)) -> np.ndarray:
        """Window-ahead body-rate prediction error (rad/s), rows (nw, 3)."""
        r = residual.reshape(-1, 3)
        return (r * self.T[rows]) @ self.Jinv.T

    def regressor(self, term, base, terms, values):
        if term.effect == "coulomb_friction" or term.effect == "viscous_friction":
            return f"window-mean Omega{term.wheel} (rad/s)", self.Om[:, term.wheel - 1]
        if term.effect == "gravity_gradient":
            return "gravity-gradient torque |.| (N·m)", np.linalg.norm(self.gg, axis=1)
        return "time (s)", self.t_mid
