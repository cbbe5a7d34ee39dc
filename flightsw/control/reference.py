"""A straightforward numpy implementation of the ICL law (docs/design.md §2).

The benchmark's yardstick and an independent check in the tests. Written from the formula
text, not from :mod:`flightsw.control.icl`: matrices are built explicitly (skew matrices,
outer products), the error MRP comes from the DCM product C(sigma) C(sigma_d)^T, B^-1 from
``numpy.linalg.inv``, the allocation from ``numpy.linalg.pinv`` and lambda_min from
``numpy.linalg.eigvalsh``. It allocates freely. Same inputs/outputs as ICLController.
"""
from __future__ import annotations

import numpy as np

from flightsw.control.icl import ICLParams, null_space_projector

I3 = np.eye(3)


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def B_of(s):
    return (1.0 - s @ s) * I3 + 2.0 * skew(s) + 2.0 * np.outer(s, s)


def Bdot_of(s, sd):
    return -2.0 * (s @ sd) * I3 + 2.0 * skew(sd) + 2.0 * (np.outer(sd, s) + np.outer(s, sd))


def C_of(s):
    S = skew(s)
    return I3 + (8.0 * S @ S - 4.0 * (1.0 - s @ s) * S) / (1.0 + s @ s) ** 2


def mrp_from_dcm(C):
    """|sigma| <= 1 MRP of a rotation matrix via its quaternion (largest-component branch)."""
    tr = np.trace(C)
    K = np.array([[tr, C[1, 2] - C[2, 1], C[2, 0] - C[0, 2], C[0, 1] - C[1, 0]],
                  [C[1, 2] - C[2, 1], 2 * C[0, 0] - tr, C[0, 1] + C[1, 0], C[2, 0] + C[0, 2]],
                  [C[2, 0] - C[0, 2], C[0, 1] + C[1, 0], 2 * C[1, 1] - tr, C[1, 2] + C[2, 1]],
                  [C[0, 1] - C[1, 0], C[2, 0] + C[0, 2], C[1, 2] + C[2, 1], 2 * C[2, 2] - tr]])
    w, V = np.linalg.eigh(K)          # Bar-Itzhack: the quaternion is the top eigenvector
    q = V[:, -1]
    if q[0] < 0:
        q = -q
    return q[1:] / (1.0 + q[0])


class ReferenceICLController:
    def __init__(self, params: ICLParams, dt_s: float = 0.1):
        self.p = params
        self.n = params.n
        self.dt_s = dt_s
        n = self.n
        self.J = np.array(params.J_kg_m2, dtype=float)
        self.G = np.array(params.G, dtype=float)
        self.Pns = null_space_projector(self.G)
        self.omega_BN_B = np.zeros(3)
        self.sigma_BN = np.zeros(3)
        self.Omega_rad_s = np.zeros(n)
        self.sigma_RN = np.zeros(3)
        self.omega_RN_R = np.zeros(3)
        self.domega_RN_R = np.zeros(3)
        self.r_hat_B = np.zeros(3)
        self.mean_motion = 0.0
        self.reset()

    def reset(self):
        n = self.n
        self.u_Nm = np.zeros(n)
        self.u_d_Nm = np.zeros(3)
        self.theta_hat = np.full(n, self.p.theta_init)
        self.residual_Nm = np.zeros(3)
        self.sigma_BR = np.zeros(3)
        self.S_YY = np.zeros((n, n))
        self.S_YU = np.zeros(n)
        self.lambda_min = 0.0
        self.icl_active = False
        self.steps = 0
        self._prev = None
        self._frozen = False
        self._t_reset = None
        self._latched = False
        self.excitation_gain = 0.0
        self._r2 = 0.0

    def excitation_vector(self):
        """Issue 17: v = P_G e_k / |P_G e_k|, k = argmax diag(P_G) (numpy.argmax: first on ties)."""
        k = int(np.argmax(np.diag(self.Pns)))
        return self.Pns[:, k] / np.linalg.norm(self.Pns[:, k])

    def skip(self):
        self._prev = None
        self.u_Nm = np.zeros(self.n)

    def known_torque(self, w, W):
        p = self.p
        d = np.array(p.constant_torque_Nm, dtype=float).copy()
        coul = np.zeros(self.n) if p.coulomb_Nm is None else p.coulomb_Nm
        visc = np.zeros(self.n) if p.viscous_Nm_s_per_rad is None else p.viscous_Nm_s_per_rad
        d += self.G @ (coul * np.sign(W) + visc * W)
        if p.gravity_gradient_scale != 0.0 and self.mean_motion != 0.0:
            r = self.r_hat_B
            d += p.gravity_gradient_scale * 3.0 * self.mean_motion ** 2 * np.cross(r, self.J @ r)
        tN = np.asarray(p.inertial_torque_N_Nm, dtype=float)
        if np.any(tN != 0.0):        # fixed in N: into the body by the attitude estimate
            d += C_of(np.asarray(self.sigma_BN, dtype=float)) @ tN
        return d

    def step(self, t_s):
        p, J, G = self.p, self.J, self.G
        w = self.omega_BN_B.copy()
        W = self.Omega_rad_s.copy()
        # error MRP from the DCM product, the DCM of B relative to R
        Rt = C_of(self.sigma_BN) @ C_of(self.sigma_RN).T
        se = mrp_from_dcm(Rt)
        wd = Rt @ self.omega_RN_R
        dwd = Rt @ self.domega_RN_R
        wt = w - wd
        B = B_of(se)
        sed = 0.25 * B @ wt
        r = sed + p.alpha * se
        Bd = Bdot_of(se, sed)
        H = J @ w + p.wheel_inertia_kg_m2 * G @ W
        f = np.cross(w, H)
        dk = self.known_torque(w, W)
        if p.reset_period_s > 0:
            if self._t_reset is None:
                self._t_reset = t_s
            elif t_s - self._t_reset >= p.reset_period_s:
                self.S_YY = np.zeros((self.n, self.n))
                self.S_YU = np.zeros(self.n)
                self._frozen = False
                self._t_reset = t_s
        if self._prev is not None:
            tp, wp, fp, dp, up = self._prev
            ds = t_s - tp
            if ds > 0:
                Yi = G @ np.diag(up) * ds
                bi = J @ (w - wp) + 0.5 * ds * (fp + f) - 0.5 * ds * (dp + dk)
                self.residual_Nm = (bi - Yi @ self.theta_hat) / ds
                if p.null_excitation_residual_ref_Nm > 0:     # low-pass of |residual|^2, time constant T
                    kf = min(ds / p.null_excitation_period_s, 1.0)
                    self._r2 += kf * (float(self.residual_Nm @ self.residual_Nm) - self._r2)
                if not self._frozen:
                    keep = np.exp(-ds / p.icl_forgetting_s) if p.icl_forgetting_s > 0 else 1.0
                    ref = p.null_excitation_residual_ref_Nm
                    if p.icl_forgetting_s > 0 and p.icl_forgetting_min_s > 0 and ref > 0:
                        # residual-tied memory: rate 1/tau_max (fit) .. 1/tau_min (misfit)
                        g = self._r2 / (self._r2 + ref ** 2) if self._r2 > 0 else 0.0
                        keep = np.exp(-ds * ((1.0 - g) / p.icl_forgetting_s + g / p.icl_forgetting_min_s))
                    self.S_YY = keep * self.S_YY + Yi.T @ Yi
                    self.S_YU = keep * self.S_YU + Yi.T @ bi
        lam = float(np.linalg.eigvalsh(self.S_YY)[0])
        active = lam >= p.lambda_bar
        if p.icl_forgetting_s > 0:          # on for good once switched on
            self._latched = self._latched or active
            active = self._latched
        if active and p.icl_mode == "truncate":
            self._frozen = True
        inner = -0.25 * Bd @ wt - p.alpha * sed - p.K * r - p.beta * se
        ud = (f + J @ dwd - J @ (skew(wt) @ wd) + 4.0 * J @ np.linalg.inv(B) @ inner - dk)
        A = G @ np.diag(self.theta_hat)
        u = np.linalg.pinv(A) @ ud
        if p.null_space_gain:
            bias = np.zeros(self.n) if p.bias_speeds_rad_s is None else p.bias_speeds_rad_s
            Phat = np.eye(self.n) - np.linalg.pinv(A) @ A     # null space of G diag(theta_hat)
            u = u + p.null_space_gain * p.wheel_inertia_kg_m2 * Phat @ (W - bias)
        if p.null_excitation_rad_s > 0:     # null-motion excitation
            w_ex = 2.0 * np.pi / p.null_excitation_period_s
            x = -p.wheel_inertia_kg_m2 * p.null_excitation_rad_s * w_ex * np.cos(w_ex * t_s) * self.excitation_vector()
            self.excitation_gain = 1.0
            ref = p.null_excitation_residual_ref_Nm
            if ref > 0:                             # residual gate: g = r2 / (r2 + ref^2)
                self.excitation_gain = self._r2 / (self._r2 + ref ** 2) if self._r2 > 0 else 0.0
            x = self.excitation_gain * x
            Phat = np.eye(self.n) - np.linalg.pinv(A) @ A
            u = u + Phat @ x
        u = np.clip(u, -p.max_torque_Nm, p.max_torque_Nm)
        Y = G @ np.diag(u)
        grad = 0.25 * p.gamma * Y.T @ np.linalg.inv(J).T @ B.T @ r

        def rate(th):
            out = grad.copy()
            if active and p.icl_convergence_s > 0 and p.gamma * p.k_icl != 0:   # normalised: (S_YY + lambda_bar I)^-1 / T_c
                M = self.S_YY + p.lambda_bar * np.eye(self.n)
                out = out + np.linalg.solve(M, self.S_YU - self.S_YY @ th) / p.icl_convergence_s
            elif active:
                out = out + p.gamma * p.k_icl * (self.S_YU - self.S_YY @ th)
            return out

        th = self.theta_hat
        k1 = rate(th)
        if p.integrator == "rk2":
            pred = np.clip(th + self.dt_s * k1, p.theta_min, p.theta_max)
            th_new = th + 0.5 * self.dt_s * (k1 + rate(pred))
        else:
            th_new = th + self.dt_s * k1
        self.theta_hat = np.clip(th_new, p.theta_min, p.theta_max)
        self.u_Nm, self.u_d_Nm, self.sigma_BR = u, ud, se
        self.lambda_min, self.icl_active = lam, active
        self._prev = (t_s, w, f, dk, u)
        self.steps += 1
