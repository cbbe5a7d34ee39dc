"""Truth dynamics: rigid body with N reaction wheels (docs/design.md §2), fixed-step RK4.

State vector ``x = [omega_BN_B (3), sigma_BN (3), Omega (N)]``::

    J omega_dot = -omega x (J omega + J_RW G Omega) + G tau + d
    sigma_dot   = 1/4 B(sigma) omega
    Omega_dot_i = -tau_i / J_RW

``tau_i`` is the torque wheel i applies to the body (the paper's u after the health factor:
``tau = phi u`` plus the wheel's friction, see :mod:`ground.effects`); J is the total inertia,
``J_RW`` the spin inertia of one wheel, G the 3 x N matrix of spin axes. The motor part of
tau is held constant over a control period (zero-order hold); the propagator takes ``nsub``
RK4 sub-steps per period and switches the MRP to its shadow set after each sub-step.

Invariants (what the tests check):
- with d = 0, the inertial angular momentum ``H_N = C(sigma)^T (J omega + J_RW G Omega)``
  is constant;
- with ``T = 1/2 omega^T J omega + 1/2 J_RW sum Omega_i^2``,
  ``dT/dt = sum_i tau_i (s_i^T omega - Omega_i) + omega^T d`` (dot the two equations of
  motion with omega and J_RW Omega; the gyroscopic term drops since omega . (omega x H) = 0).
  The integral of the first sum is the work of the wheel torques, of the second the work of
  the external torque; both are integrated alongside the state (``work[0]``, ``work[1]``).

Friction and sticking: ``tau_i = m_i + c_i sgn(Omega_i) + b_i Omega_i`` with ``m_i`` the
motor's reaction torque on the body (held), c the Coulomb and b the viscous coefficient
(friction opposes the wheel's spin relative to the body, so it pushes the body along it).
A wheel at rest whose motor torque does not exceed its Coulomb level stays stuck
(``Omega_dot = 0``, tau = 0); a wheel whose speed crosses zero within a sub-step while
``|m_i| <= c_i`` is stopped at zero and sticks.

Disturbance ``d``: the constant body torque ``dist[0:3]``, the gravity gradient, and
``C(sigma) dist[3:6]`` (a torque fixed in the inertial frame; ``dist`` of 3 entries: none).

Wheel imbalance (:mod:`ground.effects`): an additive body torque
``sum_i Omega_i^2 (cos psi_i imb_cos[:, i] + sin psi_i imb_sin[:, i])`` with the rotor angles
``psi`` (``psi_dot = Omega``, RK4 alongside the state, 0 at the start); an external-like torque,
so its work is counted in ``work[1]`` and H_N is not constant while it acts. With it on, the
sub-step is also kept below 0.2 rad of rotor angle (RK4 on a turning torque).

All kernels are numba ``@kernel`` loops over preallocated float64 arrays; nothing
is allocated per call (``Propagator.step`` is the per-period entry point).
"""
from __future__ import annotations

import numpy as np
from flightsw.kernels import kernel


@kernel
def mrp_to_dcm(s, C):
    """[BN] from sigma_BN into C (3x3): C = I + (8 S^2 - 4 (1 - s.s) S) / (1 + s.s)^2, S = s×."""
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    d = (1.0 + ss) * (1.0 + ss)
    a = 1.0 - ss
    for i in range(3):
        for j in range(3):
            C[i, j] = (1.0 if i == j else 0.0) + 8.0 * (s[i] * s[j] - (ss if i == j else 0.0)) / d
    C[0, 1] += 4.0 * a * s[2] / d
    C[0, 2] -= 4.0 * a * s[1] / d
    C[1, 0] -= 4.0 * a * s[2] / d
    C[1, 2] += 4.0 * a * s[0] / d
    C[2, 0] += 4.0 * a * s[1] / d
    C[2, 1] -= 4.0 * a * s[0] / d


@kernel
def _deriv(x, nw, m, J, Jinv, G, jrw, coul, visc, dist, gg, out, psi, imb_cos, imb_sin, use_imb):
    """out[0:6+nw] = x_dot; out[6+nw] = wheel power; out[7+nw] = external power.
    use_imb: add the imbalance torque at the rotor angles psi (see the module docstring)."""
    w0 = x[0]; w1 = x[1]; w2 = x[2]
    s0 = x[3]; s1 = x[4]; s2 = x[5]
    # wheel torques on the body
    tb0 = 0.0; tb1 = 0.0; tb2 = 0.0
    h0 = J[0, 0] * w0 + J[0, 1] * w1 + J[0, 2] * w2
    h1 = J[1, 0] * w0 + J[1, 1] * w1 + J[1, 2] * w2
    h2 = J[2, 0] * w0 + J[2, 1] * w1 + J[2, 2] * w2
    pw = 0.0
    for i in range(nw):
        Om = x[6 + i]
        mi = m[i]
        c = coul[i]
        if Om > 0.0:
            tau = mi + c + visc[i] * Om
        elif Om < 0.0:
            tau = mi - c + visc[i] * Om
        else:
            if mi > c:
                tau = mi - c
            elif mi < -c:
                tau = mi + c
            else:
                tau = 0.0
        out[6 + i] = -tau / jrw
        g0 = G[0, i]; g1 = G[1, i]; g2 = G[2, i]
        tb0 += g0 * tau; tb1 += g1 * tau; tb2 += g2 * tau
        h0 += jrw * g0 * Om; h1 += jrw * g1 * Om; h2 += jrw * g2 * Om
        pw += tau * (g0 * w0 + g1 * w1 + g2 * w2 - Om)
    # external torque: constant body torque + gravity gradient 3 mu / r^3  o x J o
    d0 = dist[0]; d1 = dist[1]; d2 = dist[2]
    if dist.shape[0] >= 6:
        # a torque fixed in the inertial frame, dist[3:6] = t_N: the body gets C(sigma) t_N
        t0 = dist[3]; t1 = dist[4]; t2 = dist[5]
        if t0 != 0.0 or t1 != 0.0 or t2 != 0.0:
            ss = s0 * s0 + s1 * s1 + s2 * s2
            den = (1.0 + ss) * (1.0 + ss)
            a = 1.0 - ss
            c0 = s1 * t2 - s2 * t1; c1 = s2 * t0 - s0 * t2; c2 = s0 * t1 - s1 * t0
            d0 += t0 + (8.0 * (s1 * c2 - s2 * c1) - 4.0 * a * c0) / den
            d1 += t1 + (8.0 * (s2 * c0 - s0 * c2) - 4.0 * a * c1) / den
            d2 += t2 + (8.0 * (s0 * c1 - s1 * c0) - 4.0 * a * c2) / den
    if use_imb:
        for i in range(nw):
            Om2 = x[6 + i] * x[6 + i]
            cp = np.cos(psi[i]) * Om2
            sp = np.sin(psi[i]) * Om2
            d0 += cp * imb_cos[0, i] + sp * imb_sin[0, i]
            d1 += cp * imb_cos[1, i] + sp * imb_sin[1, i]
            d2 += cp * imb_cos[2, i] + sp * imb_sin[2, i]
    k = gg[0]
    if k != 0.0:
        ss = s0 * s0 + s1 * s1 + s2 * s2
        den = (1.0 + ss) * (1.0 + ss)
        a = 1.0 - ss
        r0 = gg[1]; r1 = gg[2]; r2 = gg[3]
        # o_B = C(sigma) r_N ; C = I + (8 S^2 - 4 a S)/den, S v = s x v, S^2 v = s x (s x v)
        c0 = s1 * r2 - s2 * r1; c1 = s2 * r0 - s0 * r2; c2 = s0 * r1 - s1 * r0
        cc0 = s1 * c2 - s2 * c1; cc1 = s2 * c0 - s0 * c2; cc2 = s0 * c1 - s1 * c0
        o0 = r0 + (8.0 * cc0 - 4.0 * a * c0) / den
        o1 = r1 + (8.0 * cc1 - 4.0 * a * c1) / den
        o2 = r2 + (8.0 * cc2 - 4.0 * a * c2) / den
        jo0 = J[0, 0] * o0 + J[0, 1] * o1 + J[0, 2] * o2
        jo1 = J[1, 0] * o0 + J[1, 1] * o1 + J[1, 2] * o2
        jo2 = J[2, 0] * o0 + J[2, 1] * o1 + J[2, 2] * o2
        d0 += k * (o1 * jo2 - o2 * jo1)
        d1 += k * (o2 * jo0 - o0 * jo2)
        d2 += k * (o0 * jo1 - o1 * jo0)
    # J omega_dot = -omega x H + G tau + d
    q0 = -(w1 * h2 - w2 * h1) + tb0 + d0
    q1 = -(w2 * h0 - w0 * h2) + tb1 + d1
    q2 = -(w0 * h1 - w1 * h0) + tb2 + d2
    out[0] = Jinv[0, 0] * q0 + Jinv[0, 1] * q1 + Jinv[0, 2] * q2
    out[1] = Jinv[1, 0] * q0 + Jinv[1, 1] * q1 + Jinv[1, 2] * q2
    out[2] = Jinv[2, 0] * q0 + Jinv[2, 1] * q1 + Jinv[2, 2] * q2
    # sigma_dot = 1/4 [ (1 - s.s) w + 2 s x w + 2 (s.w) s ]
    ss = s0 * s0 + s1 * s1 + s2 * s2
    sw = s0 * w0 + s1 * w1 + s2 * w2
    out[3] = 0.25 * ((1.0 - ss) * w0 + 2.0 * (s1 * w2 - s2 * w1) + 2.0 * sw * s0)
    out[4] = 0.25 * ((1.0 - ss) * w1 + 2.0 * (s2 * w0 - s0 * w2) + 2.0 * sw * s1)
    out[5] = 0.25 * ((1.0 - ss) * w2 + 2.0 * (s0 * w1 - s1 * w0) + 2.0 * sw * s2)
    out[6 + nw] = pw
    out[7 + nw] = w0 * d0 + w1 * d1 + w2 * d2


@kernel
def propagate(x, m, J, Jinv, G, jrw, coul, visc, dist, gg, h, nsub, work, scr):
    """Advance x in place by nsub RK4 sub-steps of h with the motor torques m held.

    work[0] += work of the wheel torques, work[1] += work of the external torque.
    scr: scratch, shape (6, len(x) + 2). Returns nothing; allocates nothing.
    (No imbalance: :func:`propagate_imbalance` carries the rotor angles.)
    """
    # use_imb False: psi, the columns and their scratch are never read or written (scr
    # stands in for them, so that nothing is allocated)
    propagate_imbalance(x, m, J, Jinv, G, jrw, coul, visc, dist, gg, h, nsub, work, scr,
                        scr[0], scr, scr, False, scr)


@kernel
def propagate_imbalance(x, m, J, Jinv, G, jrw, coul, visc, dist, gg, h, nsub, work, scr,
                        psi, imb_cos, imb_sin, use_imb, pscr):
    """:func:`propagate` with the rotor angles psi (advanced in place when use_imb) and the
    imbalance torque. pscr: scratch, shape (6, N)."""
    nw = x.shape[0] - 6
    ns = x.shape[0]
    ne = ns + 2
    k1 = scr[0]; k2 = scr[1]; k3 = scr[2]; k4 = scr[3]; xt = scr[4]; x0 = scr[5]
    p1 = pscr[0]; p2 = pscr[1]; p3 = pscr[2]; p4 = pscr[3]; pt = pscr[4]
    for _ in range(nsub):
        for j in range(ns):
            x0[j] = x[j]
        _deriv(x, nw, m, J, Jinv, G, jrw, coul, visc, dist, gg, k1, psi, imb_cos, imb_sin, use_imb)
        if use_imb:
            for i in range(nw):
                p1[i] = x[6 + i]
                pt[i] = psi[i] + 0.5 * h * p1[i]
        for j in range(ns):
            xt[j] = x[j] + 0.5 * h * k1[j]
        _fix_stuck(x0, xt, nw, m, coul)
        _deriv(xt, nw, m, J, Jinv, G, jrw, coul, visc, dist, gg, k2, pt, imb_cos, imb_sin, use_imb)
        if use_imb:
            for i in range(nw):
                p2[i] = xt[6 + i]
                pt[i] = psi[i] + 0.5 * h * p2[i]
        for j in range(ns):
            xt[j] = x[j] + 0.5 * h * k2[j]
        _fix_stuck(x0, xt, nw, m, coul)
        _deriv(xt, nw, m, J, Jinv, G, jrw, coul, visc, dist, gg, k3, pt, imb_cos, imb_sin, use_imb)
        if use_imb:
            for i in range(nw):
                p3[i] = xt[6 + i]
                pt[i] = psi[i] + h * p3[i]
        for j in range(ns):
            xt[j] = x[j] + h * k3[j]
        _fix_stuck(x0, xt, nw, m, coul)
        _deriv(xt, nw, m, J, Jinv, G, jrw, coul, visc, dist, gg, k4, pt, imb_cos, imb_sin, use_imb)
        if use_imb:
            for i in range(nw):
                p4[i] = xt[6 + i]
                psi[i] = (psi[i] + h / 6.0 * (p1[i] + 2.0 * p2[i] + 2.0 * p3[i] + p4[i])) % (2.0 * np.pi)
        for j in range(ne):
            inc = h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            if j < ns:
                x[j] += inc
            else:
                work[j - ns] += inc
        # sticking: a wheel whose speed reaches/crosses zero while the motor cannot overcome
        # its Coulomb friction stops at zero.
        for i in range(nw):
            c = coul[i]
            if c > 0.0:
                a = x0[6 + i]; b = x[6 + i]
                if (a == 0.0 or a * b <= 0.0 or abs(b) <= 1e-12 * abs(a)) and abs(m[i]) <= c:
                    x[6 + i] = 0.0
        # MRP shadow set
        ss = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
        if ss > 1.0:
            x[3] = -x[3] / ss; x[4] = -x[4] / ss; x[5] = -x[5] / ss


@kernel
def _fix_stuck(x0, xt, nw, m, coul):
    for i in range(nw):
        c = coul[i]
        if c > 0.0 and x0[6 + i] == 0.0 and abs(m[i]) <= c:
            xt[6 + i] = 0.0


class Propagator:
    """The truth propagator of one satellite: preallocated buffers around :func:`propagate`.

    Per control period: set ``m`` (motor torque on the body per wheel, N·m), ``dist_Nm``
    (constant body torque), ``dist_N_Nm`` (a torque fixed in the inertial frame, rotated into
    the body at the sub-steps' attitudes) and ``gg`` ([3 mu / r^3, r_hat_N]; gg[0] = 0 turns gravity
    gradient off), then call ``step(dt_s)``.
    """

    def __init__(self, J, G, wheel_inertia_kg_m2: float, x0, max_step_s: float = 0.05,
                 coulomb_Nm=None, viscous_Nm_s_per_rad=None):
        self.J = np.ascontiguousarray(np.array(J, dtype=float))
        self.Jinv = np.ascontiguousarray(np.linalg.inv(self.J))
        self.G = np.ascontiguousarray(np.array(G, dtype=float))
        self.n = self.G.shape[1]
        self.jrw = float(wheel_inertia_kg_m2)
        self.x = np.array(x0, dtype=float)
        if self.x.shape != (6 + self.n,):
            raise ValueError(f"state must have {6 + self.n} entries, got {self.x.shape}")
        self.m = np.zeros(self.n)
        self.coul = np.zeros(self.n) if coulomb_Nm is None else np.array(coulomb_Nm, dtype=float)
        self.visc = np.zeros(self.n) if viscous_Nm_s_per_rad is None else np.array(viscous_Nm_s_per_rad, dtype=float)
        # the kernel's disturbance vector: [body-fixed torque (3), inertially fixed torque (3)]
        self.dist = np.zeros(6)
        self.dist_Nm = self.dist[0:3]
        self.dist_N_Nm = self.dist[3:6]
        self.gg = np.zeros(4)
        self.work = np.zeros(2)
        self.scr = np.zeros((6, 6 + self.n + 2))
        # wheel imbalance (ground.effects sets these): rotor angles and torque columns
        self.psi = np.zeros(self.n)
        self.imb_cos = np.zeros((3, self.n))
        self.imb_sin = np.zeros((3, self.n))
        self.imbalance = False
        self.pscr = np.zeros((6, self.n))
        self.max_step_s = float(max_step_s)
        self.t_s = 0.0

    @property
    def omega_BN_B(self):
        return self.x[0:3]

    @property
    def sigma_BN(self):
        return self.x[3:6]

    @property
    def Omega(self):
        return self.x[6:]

    def step(self, dt_s: float) -> None:
        nsub = int(dt_s / self.max_step_s - 1e-9) + 1
        if self.imbalance:
            # at most 0.2 rad of rotor angle per sub-step (the speed at the period's start)
            om = 0.0
            for i in range(self.n):
                om = max(om, abs(self.x[6 + i]))
            nsub = max(nsub, int(om * dt_s / 0.2) + 1)
        propagate_imbalance(self.x, self.m, self.J, self.Jinv, self.G, self.jrw, self.coul,
                            self.visc, self.dist, self.gg, dt_s / nsub, nsub, self.work,
                            self.scr, self.psi, self.imb_cos, self.imb_sin, self.imbalance,
                            self.pscr)
        self.t_s += dt_s

    # -- diagnostics (allocate; not for the loop) ---------------------------------------
    def momentum_N(self) -> np.ndarray:
        C = np.zeros((3, 3))
        mrp_to_dcm(self.x[3:6].copy(), C)
        hB = self.J @ self.x[0:3] + self.jrw * self.G @ self.x[6:]
        return C.T @ hB

    def kinetic_energy(self) -> float:
        w = self.x[0:3]
        return 0.5 * float(w @ self.J @ w) + 0.5 * self.jrw * float(self.x[6:] @ self.x[6:])
