"""The adaptive attitude controller with integral concurrent learning (ICL), docs/design.md §2.

A pure law: no I/O, no ports, no logging. Inputs and outputs are preallocated numpy views
written/read in place; ``step(t_s)`` runs one numba kernel and allocates nothing.

One step at time t_k (inputs sampled at t_k):

1. Error state: sigma_BR = sigma_BN (-) sigma_RN (shadow-switched), R~ = C(sigma_BR),
   omega~ = omega - R~ omega_d, sigma_e_dot = 1/4 B(sigma_BR) omega~, r = sigma_e_dot + alpha sigma_BR,
   exact Bdot(sigma_BR, sigma_e_dot).
2. ICL sample over [t_{k-1}, t_k] (skipped on the first step and after ``skip``):
   - Y_i  = integral of G diag(u) = G diag(u_{k-1}) dt. The wheel torque u_{k-1} is held
     constant over the control period (zero-order hold), so this rectangle rule is exact
     (any quadrature that is exact for constants is: trapezoid, midpoint, Simpson all agree).
   - U_i  = integral of omega x (J omega + J_RW G Omega), trapezoidal from the two samples.
   - D_i  = integral of the known model effects' body torque (trapezoidal), see below.
   - b_i  = J (omega_k - omega_{k-1}) + U_i - D_i, and S_YY += Y_i^T Y_i, S_YU += Y_i^T b_i.
   - residual_Nm = (b_i - Y_i theta_hat) / dt: the torque the model does not explain.
   - lambda_min = lambda_min(S_YY) (cyclic Jacobi, allocation-free); the ICL term is active
     while lambda_min >= lambda_bar. icl_mode "accumulate": samples keep being added after the
     switch (cases 1-4); "truncate": no sample is added once the switch happened (case 5).
     reset_period_s > 0 (either mode): every reset_period_s the sums are cleared and the switch
     re-armed, so that a health that changes over time is re-learnt.
3. u_d = omega x h + J R~ omega_d_dot - J (omega~ x R~ omega_d)
         + 4 J B^-1 [-1/4 Bdot omega~ - alpha sigma_e_dot - K r - beta sigma_BR] - d_known,
   with B^-1 = B^T / (1 + s.s)^2. d_known is the feed-forward of the configured effects.
4. u = (G Theta^)^+ u_d, computed as A^T (A A^T)^-1 u_d with A = G diag(theta_hat) and an
   explicit 3x3 inverse; when A A^T is (near) singular (too many theta_hat at 0), a Tikhonov
   damping 1e-9 trace(A A^T) I is added (damped least squares, the limit of the pinv).
   Optional null-space term: u += k_ns J_RW P^ (Omega - Omega_bias), P^ = I - A^+ A the
   orthogonal projector on the null space of the ESTIMATED effective array A = G diag(theta_hat)
   (= P_G, the null space of G, while theta_hat = 1; 4 wheels: n n^T, n = [1, -1, -1, 1]/2).
   Since u = -J_RW Omega_dot this gives Omega_dot = -k_ns P^ (Omega - Omega_bias): the wheels
   relax to their bias speeds along the null space, and the body torque of the term,
   G Theta P^ x = G (Theta - Theta^) P^ x, vanishes once theta_hat = theta. (With P_G instead, a
   degraded wheel turns the term into a permanent body torque: journal case 1 with k_ns = 0.1
   ended with |sigma_e| = 9e-3 instead of 1e-8.) Before convergence that leak is exactly the
   excitation ICL needs in directions the pinv allocation never excites: u = (G Theta^)^+ u_d
   lies in Theta^ range(G^T), and for the journal's 6-wheel array G diag(d) G^T = 0 for
   d = [-1, 1, -1, 1, -1, 1], so with theta_hat = 1 the data Y theta~ = G diag(u) theta~ is blind
   to theta~ = d and lambda_min(S_YY) = 0 whatever the manoeuvre (see tests/flightsw/control).
   Then each component is saturated to +-max_torque_Nm.
5. theta_hat_dot = 1/4 Gamma Y^T J^-T B^T r + Gamma K1 (S_YU - S_YY theta_hat) [if active],
   Y = G diag(u) with the saturated u. Integrator "euler" (the paper) or "rk2" (Heun: the
   ICL term is re-evaluated at the Euler predictor; the gradient term is constant over the
   period because u, omega, sigma are held). Projection: componentwise box projection,
   implemented as clipping each component to [theta_min, theta_max] after the update
   (the discrete form of zeroing the outward component of theta_hat_dot on the boundary).

Time-varying health (journal case 5; both off by default):
- ``icl_forgetting_s`` = tau > 0: exponential forgetting of the ICL memory instead of a hard
  reset: S_YY <- exp(-ds/tau) S_YY + Y_i^T Y_i, S_YU <- exp(-ds/tau) S_YU + Y_i^T b_i (a sample
  of age a weighs exp(-a/tau)). With forgetting, the ICL term stays on once lambda_min has
  reached lambda_bar (it is latched): forgetting lets lambda_min fall back in directions the
  recent data do not excite, and there the term S_YU - S_YY theta_hat is small, not wrong.
- ``null_excitation_rad_s`` = A > 0, ``null_excitation_period_s`` = T: null-motion excitation
  (Weiss, Leve, Kolmanovsky, Jah, "Reaction wheel parameter identification and control through
  receding horizon-based null motion excitation"): u += P^ x(t), x(t) = -J_RW A w cos(w t) v,
  w = 2 pi / T, v = P_G e_k / |P_G e_k| (k: the wheel with the largest diagonal of P_G, the
  first on ties), P^ the projector on the null space of the ESTIMATED array G diag(theta_hat)
  (as for the null-space term). With theta_hat = theta it moves the wheels (speed amplitude about
  A along v) and not the body; with a wrong theta_hat it moves the body by G (Theta - Theta^) P^ x,
  which is what the ICL regression measures. It cannot see theta~ parallel to theta_hat (a
  null motion of G diag(theta_hat) is one of G diag(c theta_hat) for every c): that direction
  comes from the attitude torques.
- ``null_excitation_residual_ref_Nm`` = ref > 0: the excitation only while the model fails to
  explain the data (information when it is needed, in the spirit of Weiss et al.'s receding-
  horizon rule): x(t) is scaled by g = r2 / (r2 + ref^2), r2 <- r2 + min(ds / T, 1) (|res|^2 - r2)
  the first-order low-pass (time constant T) of |residual_Nm|^2, updated with each ICL sample.
  g is 0 before the first sample, 1/2 at |res| = ref, ~ r2 / ref^2 below it (floor 0): with
  theta_hat = theta the excitation moves no body, the residual decays and the excitation with it;
  a health change shows in the residual of the attitude torques and opens the gate again.
  ref = 0 (default): g = 1 always.

Tracking a health while it changes (docs/health-tracking.md; both off by default). The lag of
theta_hat behind a health falling at rate rho is about rho (tau + 1 / (Gamma K1 lambda)), lambda the
information in S_YY, itself ~ tau: a shorter memory alone slows the ICL term down.
- ``icl_forgetting_min_s`` = tau_min > 0 (with tau and ref > 0): the memory is tied to the residual,
  S <- exp(-ds ((1 - g) / tau + g / tau_min)) S + Y_i^T Y_i, g = r2 / (r2 + ref^2) the misfit gain
  above (updated first): tau while the model explains the data, tau_min while it does not.
- ``icl_convergence_s`` = T_c > 0: the normalised, bounded ICL gain, the term
  (S_YY + lambda_bar I)^-1 (S_YU - S_YY theta_hat) / T_c instead of Gamma K1 (S_YU - S_YY theta_hat):
  theta_hat reaches the memory's least-squares solution in T_c in every direction with information
  >> lambda_bar, whatever its level; directions below lambda_bar are damped by lambda / (lambda +
  lambda_bar) (gain at most 1 / (lambda_bar T_c)). Cholesky in the state buffer (``spd_solve``).
  Gamma K1 = 0 still switches the term off (the non-adaptive baseline).

Kernels are ``@kernel`` (:mod:`flightsw.kernels`, ``docs/hotpath.md``) on plain arrays: they run
without numba's reference-counted runtime, so a call allocates nothing (with it on, the
dispatcher mallocs one MemInfo per array argument per call). The kernels never create arrays.
The parameter vector and the state buffer are declared once each (``PAR``, ``BUF`` below).

Model effects (ControllerConfig.effects; names, keys and units from flightsw/effects.py, layer
"controller"), sign conventions:
- The friction torque on wheel i opposes its spin: tau_f,wheel = -(c_i sign(Omega_i) + b_i Omega_i).
  Its reaction on the body is along the wheel's spin axis: d = sum_i s_i (c_i sign(Omega_i) +
  b_i Omega_i). (With u = -J_RW Omega_dot, a wheel then delivers phi u + c sign(Omega) + b Omega.)
  ``coulomb_friction`` {torque_Nm: c}, ``viscous_friction`` {coefficient_Nm_s_per_rad: b};
  ``wheel`` 1-based, or null for every wheel.
- ``gravity_gradient`` {scale (default 1)}: d = scale 3 n^2 r_hat x (J r_hat) with the inputs
  ``r_hat_B`` (unit position vector in B) and ``mean_motion`` (rad/s; 0 = off, the default).
- ``constant_torque`` {torque_Nm: [x, y, z]}: body-fixed torque.
- ``inertial_torque`` {torque_N_Nm: [x, y, z]}: a torque fixed in the inertial frame N, in the
  body d = C(sigma_BN) torque_N with the controller's attitude estimate sigma_BN (the input).
Each known effect is subtracted from u_d (feed-forward) and from the ICL regression (D_i), so
it no longer biases theta_hat.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightsw.control.mrp import (mrp_B_into, mrp_Bdot_into, mrp_Binv_into, mrp_C_into,
                                  mrp_subtract_into)
from flightsw.kernels import Layout, kernel
from flightsw.effects import EFFECTS as EFFECT_TABLE, names as effect_names

# the effects the law models (flightsw/effects.py, layer "controller") -> their required keys
SUPPORTED_EFFECTS = {n: EFFECT_TABLE[n].required("controller") for n in effect_names("controller")}


@dataclass(frozen=True)
class ICLParams:
    """Everything the law needs, in SI, as numpy arrays (built once, outside the hot path)."""
    J_kg_m2: np.ndarray                      # (3, 3) total inertia
    G: np.ndarray                            # (3, N) spin axes as columns
    wheel_inertia_kg_m2: float
    max_torque_Nm: float
    K: float = 0.01
    alpha: float = 0.03
    beta: float = 5e-3
    gamma: float = 100.0
    k_icl: float = 10.0
    lambda_bar: float = 1e-7
    theta_min: float = 0.0
    theta_max: float = 1.5
    theta_init: float = 1.0
    icl_mode: str = "accumulate"
    reset_period_s: float = 0.0
    integrator: str = "euler"
    null_space_gain: float = 0.0
    bias_speeds_rad_s: np.ndarray = None     # (N,)
    coulomb_Nm: np.ndarray = None            # (N,) known Coulomb friction per wheel
    viscous_Nm_s_per_rad: np.ndarray = None  # (N,) known viscous friction per wheel
    gravity_gradient_scale: float = 0.0      # 0: not modelled
    constant_torque_Nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertial_torque_N_Nm: np.ndarray = field(default_factory=lambda: np.zeros(3))  # in frame N
    icl_forgetting_s: float = 0.0            # 0 = off
    null_excitation_rad_s: float = 0.0       # 0 = off
    null_excitation_period_s: float = 60.0
    null_excitation_residual_ref_Nm: float = 0.0  # 0 = full amplitude always
    icl_forgetting_min_s: float = 0.0        # memory at full misfit (0 = the memory is icl_forgetting_s always)
    icl_convergence_s: float = 0.0           # normalised ICL gain: time constant (0 = the gain gamma k_icl)

    @property
    def n(self) -> int:
        return self.G.shape[1]

    @staticmethod
    def from_config(c) -> "ICLParams":
        """From a flightsw.config.ControllerConfig."""
        G = np.array(c.spin_axes, dtype=np.float64).T
        G = G / np.linalg.norm(G, axis=0)
        n = G.shape[1]
        coul = np.zeros(n)
        visc = np.zeros(n)
        gg = 0.0
        tc = np.zeros(3)
        tn = np.zeros(3)
        for i, e in enumerate(c.effects):
            if e.name not in SUPPORTED_EFFECTS:
                raise ValueError(f"effects[{i}].name: the controller does not model {e.name!r} "
                                 f"(supported: {', '.join(SUPPORTED_EFFECTS)})")
            wheels = range(n) if e.wheel is None else [e.wheel - 1]
            if e.wheel is not None and not 1 <= e.wheel <= n:
                raise ValueError(f"effects[{i}].wheel: {e.wheel} is not in 1..{n}")
            p = dict(e.parameters)
            if e.name == "coulomb_friction":
                for w in wheels:
                    coul[w] += float(p["torque_Nm"])
            elif e.name == "viscous_friction":
                for w in wheels:
                    visc[w] += float(p["coefficient_Nm_s_per_rad"])
            elif e.name == "gravity_gradient":
                gg += float(p.get("scale", EFFECT_TABLE["gravity_gradient"].param("scale").default))
            elif e.name == "constant_torque":
                tc += np.asarray(p["torque_Nm"], dtype=np.float64).reshape(3)
            elif e.name == "inertial_torque":
                tn += np.asarray(p["torque_N_Nm"], dtype=np.float64).reshape(3)
        return ICLParams(
            J_kg_m2=np.array(c.inertia_kg_m2, dtype=np.float64), G=G,
            wheel_inertia_kg_m2=float(c.wheel_inertia_kg_m2), max_torque_Nm=float(c.max_torque_Nm),
            K=float(c.K), alpha=float(c.alpha), beta=float(c.beta), gamma=float(c.gamma),
            k_icl=float(c.k_icl), lambda_bar=float(c.lambda_bar), theta_min=float(c.theta_min),
            theta_max=float(c.theta_max), theta_init=float(c.theta_init), icl_mode=c.icl_mode,
            reset_period_s=float(c.reset_period_s), integrator=c.integrator,
            null_space_gain=float(c.null_space_gain),
            bias_speeds_rad_s=np.array(c.bias_speeds_rad_s, dtype=np.float64),
            coulomb_Nm=coul, viscous_Nm_s_per_rad=visc, gravity_gradient_scale=gg,
            constant_torque_Nm=tc, inertial_torque_N_Nm=tn,
            icl_forgetting_s=float(getattr(c, "icl_forgetting_s", 0.0)),
            null_excitation_rad_s=float(getattr(c, "null_excitation_rad_s", 0.0)),
            null_excitation_period_s=float(getattr(c, "null_excitation_period_s", 60.0)),
            null_excitation_residual_ref_Nm=float(getattr(c, "null_excitation_residual_ref_Nm", 0.0)),
            icl_forgetting_min_s=float(getattr(c, "icl_forgetting_min_s", 0.0)),
            icl_convergence_s=float(getattr(c, "icl_convergence_s", 0.0)))


def null_excitation_vector(G: np.ndarray) -> np.ndarray:
    """v = P_G e_k / |P_G e_k|, k the wheel with the largest diagonal of P_G (first on ties);
    zeros when G has no null space."""
    P = null_space_projector(G)
    k = int(np.argmax(np.diag(P)))
    c = P[:, k]
    nrm = float(np.linalg.norm(c))
    return c / nrm if nrm > 1e-12 else np.zeros(P.shape[0])


def null_space_projector(G: np.ndarray) -> np.ndarray:
    """Orthogonal projector (N x N) on the null space of G (3 x N)."""
    G = np.asarray(G, dtype=np.float64)
    n = G.shape[1]
    _, s, vt = np.linalg.svd(G)
    rank = int(np.sum(s > 1e-10 * s[0]))
    Nb = vt[rank:].T
    return Nb @ Nb.T if Nb.size else np.zeros((n, n))


# ---- layout of the parameter vector and the state buffer ----------------------------------------
# One declaration per buffer (flightsw.kernels.Layout): each line names a field and its shape
# (n = wheels) and defines the constant the kernels index the offset table ``L`` with
# (L = PAR.offsets(n=n) followed by BUF.offsets(n=n)).

PAR = Layout("icl parameters")
P_J = PAR.field("J", 9)
P_Jinv = PAR.field("Jinv", 9)
P_G = PAR.field("G", (3, "n"))
P_Jrw = PAR.field("Jrw")
P_umax = PAR.field("umax")
P_K = PAR.field("K")
P_alpha = PAR.field("alpha")
P_beta = PAR.field("beta")
P_gamma = PAR.field("gamma")
P_kicl = PAR.field("kicl")
P_lbar = PAR.field("lbar")
P_thmin = PAR.field("thmin")
P_thmax = PAR.field("thmax")
P_trunc = PAR.field("trunc")
P_treset = PAR.field("treset")
P_rk2 = PAR.field("rk2")
P_kns = PAR.field("kns")
P_bias = PAR.field("bias", "n")
P_Pns = PAR.field("Pns", ("n", "n"))
P_coul = PAR.field("coul", "n")
P_visc = PAR.field("visc", "n")
P_gg = PAR.field("gg")
P_tc = PAR.field("tc", 3)
P_tN = PAR.field("tN", 3)                       # inertially fixed torque (frame N)
P_dt = PAR.field("dt")
P_tforget = PAR.field("tforget")                # forgetting, null-motion excitation
P_nexa = PAR.field("nexa")
P_nexw = PAR.field("nexw")
P_nexv = PAR.field("nexv", "n")
P_nexref = PAR.field("nexref")                  # residual-gated excitation
P_tfmin = PAR.field("tfmin")               # memory at full misfit (residual-tied forgetting)
P_tconv = PAR.field("tconv")                    # normalised ICL gain's time constant

BUF = Layout("icl state", first_index=len(PAR))
B_om = BUF.field("om", 3)
B_sig = BUF.field("sig", 3)
B_Om = BUF.field("Om", "n")
B_sRN = BUF.field("sRN", 3)
B_wRN = BUF.field("wRN", 3)
B_dwRN = BUF.field("dwRN", 3)
B_rhat = BUF.field("rhat", 3)
B_u = BUF.field("u", "n")
B_ud = BUF.field("ud", 3)
B_th = BUF.field("th", "n")
B_res = BUF.field("res", 3)
B_sBR = BUF.field("sBR", 3)
B_SYY = BUF.field("SYY", ("n", "n"))
B_SYU = BUF.field("SYU", "n")
B_lam = BUF.field("lam")
B_omp = BUF.field("omp", 3)
B_fp = BUF.field("fp", 3)
B_dp = BUF.field("dp", 3)
B_up = BUF.field("up", "n")
B_tp = BUF.field("tp")
B_havep = BUF.field("havep")
B_tres = BUF.field("tres")
B_frozen = BUF.field("frozen")
B_scr = BUF.field("scr", 3 * 16)
B_jac = BUF.field("jac", ("n", "n"))
B_tmpn = BUF.field("tmpn", (4, "n"))
B_latch = BUF.field("latch")                    # the latched ICL switch
B_nexg = BUF.field("nexg")                      # residual gate
B_nexr = BUF.field("nexr")
B_lsv = BUF.field("lsv", (2, "n"))              # normalised ICL gain: its two n-vectors


# ---- kernels ------------------------------------------------------------------------------------

@kernel
def sym_eig_min(A, n, work):
    """Smallest eigenvalue of the symmetric n x n matrix A (flat, row-major), cyclic Jacobi.

    ``work`` (n*n) is overwritten; A is not modified. Allocation-free.
    """
    for i in range(n * n):
        work[i] = A[i]
    for sweep in range(60):
        off = 0.0
        diag = 0.0
        for p in range(n):
            diag += work[p * n + p] * work[p * n + p]
            for q in range(p + 1, n):
                off += work[p * n + q] * work[p * n + q]
        if off <= 1e-30 * diag or off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = work[p * n + q]
                if apq == 0.0:
                    continue
                app = work[p * n + p]
                aqq = work[q * n + q]
                tau = (aqq - app) / (2.0 * apq)
                if tau >= 0.0:
                    t = 1.0 / (tau + math.sqrt(1.0 + tau * tau))
                else:
                    t = -1.0 / (-tau + math.sqrt(1.0 + tau * tau))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                for k in range(n):
                    akp = work[k * n + p]
                    akq = work[k * n + q]
                    work[k * n + p] = c * akp - s * akq
                    work[k * n + q] = s * akp + c * akq
                for k in range(n):
                    apk = work[p * n + k]
                    aqk = work[q * n + k]
                    work[p * n + k] = c * apk - s * aqk
                    work[q * n + k] = s * apk + c * aqk
    m = work[0]
    for p in range(1, n):
        if work[p * n + p] < m:
            m = work[p * n + p]
    return m


@kernel
def misfit_gain(r2, ref):
    """g = r2 / (r2 + ref^2): 0 while the model explains the data (r2 << ref^2), 1 while it does
    not (r2 >> ref^2); 0 before the first sample (r2 = 0)."""
    return r2 / (r2 + ref * ref) if r2 > 0.0 else 0.0


@kernel
def spd_solve(A, n, delta, rhs, out, work):
    """out (n) = (A + delta I)^-1 rhs for the symmetric positive semidefinite n x n A (flat,
    row-major) and delta > 0, by Cholesky in ``work`` (n*n, overwritten); A is not modified.
    Allocation-free."""
    for i in range(n):
        for j in range(i + 1):
            acc = A[i * n + j]
            if i == j:
                acc += delta
            for k in range(j):
                acc -= work[i * n + k] * work[j * n + k]
            if i == j:
                work[i * n + i] = math.sqrt(acc if acc > delta else delta)
            else:
                work[i * n + j] = acc / work[j * n + j]
    for i in range(n):                  # L y = rhs
        acc = rhs[i]
        for k in range(i):
            acc -= work[i * n + k] * out[k]
        out[i] = acc / work[i * n + i]
    for i in range(n - 1, -1, -1):      # L^T x = y
        acc = out[i]
        for k in range(i + 1, n):
            acc -= work[k * n + i] * out[k]
        out[i] = acc / work[i * n + i]


@kernel
def icl_rate_add(SYY, SYU, th, n, gk, tconv, lbar, out, e, work):
    """out += the ICL term at th: gk (S_YU - S_YY th) (tconv = 0), or with the normalised gain
    (S_YY + lbar I)^-1 (S_YU - S_YY th) / tconv (tconv > 0). gk = gamma k_icl = 0 switches the term off
    in both forms (the non-adaptive baseline, a law without ICL). e (n; it ends holding the solve's
    result), work (n*n): scratch. Allocation-free."""
    for i in range(n):
        s = SYU[i]
        for j in range(n):
            s -= SYY[i * n + j] * th[j]
        e[i] = s
    if tconv > 0.0 and gk != 0.0:
        spd_solve(SYY, n, lbar, e, e, work)
        for i in range(n):
            out[i] += e[i] / tconv
    else:
        for i in range(n):
            out[i] += gk * e[i]


@kernel
def alloc_pinv_apply(G, th, n, ud, out):
    """out (n) = (G diag(th))^+ ud via A^T (A A^T)^-1 ud; damped when A A^T is near singular.

    G is flat row-major (3 x n). Returns 1 if the damping guard was used, else 0.
    """
    m00 = 0.0
    m01 = 0.0
    m02 = 0.0
    m11 = 0.0
    m12 = 0.0
    m22 = 0.0
    for i in range(n):
        w = th[i] * th[i]
        g0 = G[i]
        g1 = G[n + i]
        g2 = G[2 * n + i]
        m00 += w * g0 * g0
        m01 += w * g0 * g1
        m02 += w * g0 * g2
        m11 += w * g1 * g1
        m12 += w * g1 * g2
        m22 += w * g2 * g2
    tr = m00 + m11 + m22
    if not tr > 1e-300:
        for i in range(n):
            out[i] = 0.0
        return 1
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    det = m00 * c00 + m01 * c01 + m02 * c02
    guard = 0
    if det < 1e-9 * (tr / 3.0) ** 3:
        d = 1e-9 * tr
        m00 += d
        m11 += d
        m22 += d
        c00 = m11 * m22 - m12 * m12
        c01 = m02 * m12 - m01 * m22
        c02 = m01 * m12 - m02 * m11
        det = m00 * c00 + m01 * c01 + m02 * c02
        guard = 1
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    inv = 1.0 / det
    v0 = (c00 * ud[0] + c01 * ud[1] + c02 * ud[2]) * inv
    v1 = (c01 * ud[0] + c11 * ud[1] + c12 * ud[2]) * inv
    v2 = (c02 * ud[0] + c12 * ud[1] + c22 * ud[2]) * inv
    for i in range(n):
        out[i] = th[i] * (G[i] * v0 + G[n + i] * v1 + G[2 * n + i] * v2)
    return guard


@kernel
def null_project(G, th, n, x, v, tmp):
    """x <- x - A^+ (A x), A = G diag(th): the part of x in the null space of the ESTIMATED
    effective array (P_G when th = 1), in place; v (3) and tmp (n) are scratch."""
    for i in range(3):
        acc = 0.0
        for j in range(n):
            acc += G[i * n + j] * th[j] * x[j]
        v[i] = acc
    alloc_pinv_apply(G, th, n, v, tmp)
    for i in range(n):
        x[i] -= tmp[i]


@kernel
def _known_torque(par, L, n, om, Om, sig, rhat, mean_motion, out):
    """Body torque of the configured effects (friction reactions, gravity gradient, constant,
    inertially fixed: C(sig) torque_N with the attitude estimate sig = sigma_BN)."""
    G = par[L[P_G]:L[P_G] + 3 * n]
    coul = par[L[P_coul]:L[P_coul] + n]
    visc = par[L[P_visc]:L[P_visc] + n]
    J = par[L[P_J]:L[P_J] + 9]
    tc = L[P_tc]
    out[0] = par[tc]
    out[1] = par[tc + 1]
    out[2] = par[tc + 2]
    for i in range(n):
        w = Om[i]
        sg = 1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0)
        f = coul[i] * sg + visc[i] * w
        if f != 0.0:
            out[0] += G[i] * f
            out[1] += G[n + i] * f
            out[2] += G[2 * n + i] * f
    gg = par[L[P_gg]]
    if gg != 0.0 and mean_motion != 0.0:
        k = 3.0 * gg * mean_motion * mean_motion
        r0 = rhat[0]
        r1 = rhat[1]
        r2 = rhat[2]
        j0 = J[0] * r0 + J[1] * r1 + J[2] * r2
        j1 = J[3] * r0 + J[4] * r1 + J[5] * r2
        j2 = J[6] * r0 + J[7] * r1 + J[8] * r2
        out[0] += k * (r1 * j2 - r2 * j1)
        out[1] += k * (r2 * j0 - r0 * j2)
        out[2] += k * (r0 * j1 - r1 * j0)
    tn = L[P_tN]
    t0 = par[tn]
    t1 = par[tn + 1]
    t2 = par[tn + 2]
    if t0 != 0.0 or t1 != 0.0 or t2 != 0.0:
        # C(s) t = t + (8 s x (s x t) - 4 (1 - s.s) s x t) / (1 + s.s)^2
        s0 = sig[0]
        s1 = sig[1]
        s2 = sig[2]
        ss = s0 * s0 + s1 * s1 + s2 * s2
        den = (1.0 + ss) * (1.0 + ss)
        a = 1.0 - ss
        c0 = s1 * t2 - s2 * t1
        c1 = s2 * t0 - s0 * t2
        c2 = s0 * t1 - s1 * t0
        out[0] += t0 + (8.0 * (s1 * c2 - s2 * c1) - 4.0 * a * c0) / den
        out[1] += t1 + (8.0 * (s2 * c0 - s0 * c2) - 4.0 * a * c1) / den
        out[2] += t2 + (8.0 * (s0 * c1 - s1 * c0) - 4.0 * a * c2) / den


@kernel
def icl_step_kernel(buf, par, L, W, n, t_s, mean_motion):
    """One controller step on the state buffer. Returns lambda_min (float)."""
    om = buf[L[B_om]:L[B_om] + 3]
    sig = buf[L[B_sig]:L[B_sig] + 3]
    Om = buf[L[B_Om]:L[B_Om] + n]
    sRN = buf[L[B_sRN]:L[B_sRN] + 3]
    wRN = buf[L[B_wRN]:L[B_wRN] + 3]
    dwRN = buf[L[B_dwRN]:L[B_dwRN] + 3]
    rhat = buf[L[B_rhat]:L[B_rhat] + 3]
    u = buf[L[B_u]:L[B_u] + n]
    ud = buf[L[B_ud]:L[B_ud] + 3]
    th = buf[L[B_th]:L[B_th] + n]
    res = buf[L[B_res]:L[B_res] + 3]
    sBR = buf[L[B_sBR]:L[B_sBR] + 3]
    SYY = buf[L[B_SYY]:L[B_SYY] + n * n]
    SYU = buf[L[B_SYU]:L[B_SYU] + n]
    omp = buf[L[B_omp]:L[B_omp] + 3]
    fp = buf[L[B_fp]:L[B_fp] + 3]
    dp = buf[L[B_dp]:L[B_dp] + 3]
    up = buf[L[B_up]:L[B_up] + n]
    s0 = L[B_scr]
    wd = buf[s0:s0 + 3]           # R~ omega_d (B frame)
    dwd = buf[s0 + 3:s0 + 6]      # R~ omega_d_dot
    wt = buf[s0 + 6:s0 + 9]       # omega~
    sed = buf[s0 + 9:s0 + 12]     # sigma_e_dot
    r = buf[s0 + 12:s0 + 15]
    h = buf[s0 + 15:s0 + 18]      # J omega + J_RW G Omega
    f = buf[s0 + 18:s0 + 21]      # omega x h
    dk = buf[s0 + 21:s0 + 24]     # known effect torque
    v = buf[s0 + 24:s0 + 27]
    w = buf[s0 + 27:s0 + 30]
    z = buf[s0 + 30:s0 + 33]
    b = buf[s0 + 33:s0 + 36]
    t0 = L[B_tmpn]
    g = buf[t0:t0 + n]
    k1 = buf[t0 + n:t0 + 2 * n]
    ths = buf[t0 + 2 * n:t0 + 3 * n]
    unull = buf[t0 + 3 * n:t0 + 4 * n]
    jac = buf[L[B_jac]:L[B_jac] + n * n]
    J = par[L[P_J]:L[P_J] + 9]
    Jinv = par[L[P_Jinv]:L[P_Jinv] + 9]
    G = par[L[P_G]:L[P_G] + 3 * n]
    Jrw = par[L[P_Jrw]]
    umax = par[L[P_umax]]
    Kg = par[L[P_K]]
    alpha = par[L[P_alpha]]
    beta = par[L[P_beta]]
    gamma = par[L[P_gamma]]
    kicl = par[L[P_kicl]]
    lbar = par[L[P_lbar]]
    thmin = par[L[P_thmin]]
    thmax = par[L[P_thmax]]
    trunc = par[L[P_trunc]] != 0.0
    treset = par[L[P_treset]]
    rk2 = par[L[P_rk2]] != 0.0
    kns = par[L[P_kns]]
    bias = par[L[P_bias]:L[P_bias] + n]
    dt = par[L[P_dt]]
    Ct = W[0]
    Bm = W[1]
    Bd = W[2]
    Bi = W[3]

    # --- 1. error state
    mrp_subtract_into(sig, sRN, sBR)
    mrp_C_into(sBR, Ct)
    for i in range(3):
        wd[i] = Ct[i, 0] * wRN[0] + Ct[i, 1] * wRN[1] + Ct[i, 2] * wRN[2]
        dwd[i] = Ct[i, 0] * dwRN[0] + Ct[i, 1] * dwRN[1] + Ct[i, 2] * dwRN[2]
        wt[i] = om[i] - wd[i]
    mrp_B_into(sBR, Bm)
    for i in range(3):
        sed[i] = 0.25 * (Bm[i, 0] * wt[0] + Bm[i, 1] * wt[1] + Bm[i, 2] * wt[2])
        r[i] = sed[i] + alpha * sBR[i]
    mrp_Bdot_into(sBR, sed, Bd)
    mrp_Binv_into(sBR, Bi)

    # gyroscopic term and known effects at t_k
    for i in range(3):
        acc = J[3 * i] * om[0] + J[3 * i + 1] * om[1] + J[3 * i + 2] * om[2]
        for j in range(n):
            acc += Jrw * G[i * n + j] * Om[j]
        h[i] = acc
    f[0] = om[1] * h[2] - om[2] * h[1]
    f[1] = om[2] * h[0] - om[0] * h[2]
    f[2] = om[0] * h[1] - om[1] * h[0]
    _known_torque(par, L, n, om, Om, sig, rhat, mean_motion, dk)

    # --- reset / 2. ICL sample
    if treset > 0.0:
        if buf[L[B_tres]] != buf[L[B_tres]]:      # NaN: first step
            buf[L[B_tres]] = t_s
        elif t_s - buf[L[B_tres]] >= treset:
            for i in range(n * n):
                SYY[i] = 0.0
            for i in range(n):
                SYU[i] = 0.0
            buf[L[B_frozen]] = 0.0
            buf[L[B_tres]] = t_s
    if buf[L[B_havep]] != 0.0:
        ds = t_s - buf[L[B_tp]]
        if ds > 0.0:
            for i in range(3):
                b[i] = (J[3 * i] * (om[0] - omp[0]) + J[3 * i + 1] * (om[1] - omp[1])
                        + J[3 * i + 2] * (om[2] - omp[2])
                        + 0.5 * ds * (fp[i] + f[i]) - 0.5 * ds * (dp[i] + dk[i]))
            # Y_i = G diag(up) ds ; residual = (b - Y_i th) / ds
            for i in range(3):
                acc = b[i]
                for j in range(n):
                    acc -= G[i * n + j] * up[j] * ds * th[j]
                res[i] = acc / ds
            if par[L[P_nexref]] > 0.0:              # r2 <- low-pass of |res|^2 (time constant T)
                kf = ds * par[L[P_nexw]] / (2.0 * math.pi)
                kf = 1.0 if kf > 1.0 else kf
                buf[L[B_nexr]] += kf * (res[0] * res[0] + res[1] * res[1] + res[2] * res[2] - buf[L[B_nexr]])
            if buf[L[B_frozen]] == 0.0:
                tforget = par[L[P_tforget]]
                if tforget > 0.0:                   # exponential forgetting
                    tfmin = par[L[P_tfmin]]
                    if tfmin > 0.0 and par[L[P_nexref]] > 0.0:
                        # residual-tied memory: the forgetting rate moves from 1/tforget (the model
                        # explains the data) to 1/tfmin (it does not) with the misfit gain
                        gm = misfit_gain(buf[L[B_nexr]], par[L[P_nexref]])
                        fac = math.exp(-ds * ((1.0 - gm) / tforget + gm / tfmin))
                    else:
                        fac = math.exp(-ds / tforget)
                    for i in range(n * n):
                        SYY[i] *= fac
                    for i in range(n):
                        SYU[i] *= fac
                for j in range(n):
                    yj0 = G[j] * up[j] * ds
                    yj1 = G[n + j] * up[j] * ds
                    yj2 = G[2 * n + j] * up[j] * ds
                    SYU[j] += yj0 * b[0] + yj1 * b[1] + yj2 * b[2]
                    for k in range(n):
                        yk0 = G[k] * up[k] * ds
                        yk1 = G[n + k] * up[k] * ds
                        yk2 = G[2 * n + k] * up[k] * ds
                        SYY[j * n + k] += yj0 * yk0 + yj1 * yk1 + yj2 * yk2
    lam = sym_eig_min(SYY, n, jac)
    active = lam >= lbar
    if par[L[P_tforget]] > 0.0:                     # latched once switched on
        if active:
            buf[L[B_latch]] = 1.0
        elif buf[L[B_latch]] != 0.0:
            active = True
    if active and trunc:
        buf[L[B_frozen]] = 1.0
    buf[L[B_lam]] = lam

    # --- 3. u_d
    for i in range(3):
        v[i] = (-0.25 * (Bd[i, 0] * wt[0] + Bd[i, 1] * wt[1] + Bd[i, 2] * wt[2])
                - alpha * sed[i] - Kg * r[i] - beta * sBR[i])
    for i in range(3):
        w[i] = 4.0 * (Bi[i, 0] * v[0] + Bi[i, 1] * v[1] + Bi[i, 2] * v[2])
    # z = J dwd - J (wt x wd) + J w
    c0 = wt[1] * wd[2] - wt[2] * wd[1]
    c1 = wt[2] * wd[0] - wt[0] * wd[2]
    c2 = wt[0] * wd[1] - wt[1] * wd[0]
    z[0] = dwd[0] - c0 + w[0]
    z[1] = dwd[1] - c1 + w[1]
    z[2] = dwd[2] - c2 + w[2]
    for i in range(3):
        ud[i] = f[i] + J[3 * i] * z[0] + J[3 * i + 1] * z[1] + J[3 * i + 2] * z[2] - dk[i]

    # --- 4. allocation, null space, saturation
    alloc_pinv_apply(G, th, n, ud, u)
    if kns != 0.0:
        # x = Omega - bias; P^ x = x - A^+ (A x), A = G diag(theta_hat): the projector on the
        # null space of the ESTIMATED effective array (P_G when theta_hat = 1)
        for i in range(n):
            unull[i] = Om[i] - bias[i]
        null_project(G, th, n, unull, v, ths)
        for i in range(n):
            u[i] += kns * Jrw * unull[i]
    nexa = par[L[P_nexa]]
    if nexa != 0.0:                                 # null-motion excitation P^ x(t)
        nexv = par[L[P_nexv]:L[P_nexv] + n]
        c = -nexa * math.cos(par[L[P_nexw]] * t_s)
        nexref = par[L[P_nexref]]
        if nexref > 0.0:                            # residual gate: g = r2 / (r2 + ref^2)
            gex = misfit_gain(buf[L[B_nexr]], nexref)
        else:
            gex = 1.0
        buf[L[B_nexg]] = gex
        c *= gex
        for i in range(n):
            unull[i] = c * nexv[i]
        null_project(G, th, n, unull, v, ths)
        for i in range(n):
            u[i] += unull[i]
    for i in range(n):
        if u[i] > umax:
            u[i] = umax
        elif u[i] < -umax:
            u[i] = -umax

    # --- 5. theta_hat update: gradient term g_i = 1/4 Gamma u_i s_i . (J^-T B^T r)
    for i in range(3):
        w[i] = Bm[0, i] * r[0] + Bm[1, i] * r[1] + Bm[2, i] * r[2]          # B^T r
    for i in range(3):
        z[i] = Jinv[i] * w[0] + Jinv[3 + i] * w[1] + Jinv[6 + i] * w[2]    # J^-T (B^T r)
    for i in range(n):
        g[i] = 0.25 * gamma * u[i] * (G[i] * z[0] + G[n + i] * z[1] + G[2 * n + i] * z[2])
    gk = gamma * kicl
    tconv = par[L[P_tconv]]
    lsv = buf[L[B_lsv]:L[B_lsv] + 2 * n]
    for i in range(n):
        k1[i] = g[i]
    if active:
        icl_rate_add(SYY, SYU, th, n, gk, tconv, lbar, k1, lsv[0:n], jac)
    if rk2:
        for i in range(n):
            x = th[i] + dt * k1[i]
            ths[i] = thmin if x < thmin else (thmax if x > thmax else x)
        k2 = lsv[n:2 * n]
        for i in range(n):
            k2[i] = g[i]
        if active:
            icl_rate_add(SYY, SYU, ths, n, gk, tconv, lbar, k2, lsv[0:n], jac)
        for i in range(n):
            th[i] = th[i] + 0.5 * dt * (k1[i] + k2[i])
    else:
        for i in range(n):
            th[i] = th[i] + dt * k1[i]
    for i in range(n):
        if th[i] < thmin:
            th[i] = thmin
        elif th[i] > thmax:
            th[i] = thmax

    # --- store the sample start for the next step
    for i in range(3):
        omp[i] = om[i]
        fp[i] = f[i]
        dp[i] = dk[i]
    for i in range(n):
        up[i] = u[i]
    buf[L[B_tp]] = t_s
    buf[L[B_havep]] = 1.0
    return lam


class ICLController:
    """The law with preallocated inputs/outputs (see the module docstring for the equations).

    Inputs (write in place): omega_BN_B, sigma_BN, Omega_rad_s, sigma_RN, omega_RN_R,
    domega_RN_R, r_hat_B (only with a gravity_gradient effect) and the float ``mean_motion``.
    Outputs (read after step): u_Nm, u_d_Nm, theta_hat, lambda_min, icl_active, residual_Nm,
    sigma_BR, S_YY, S_YU, steps.
    """

    def __init__(self, params: ICLParams, dt_s: float = 0.1):
        if not dt_s > 0:
            raise ValueError(f"dt_s: must be > 0, got {dt_s}")
        p = params
        n = p.n
        G = np.ascontiguousarray(p.G, dtype=np.float64)
        if G.shape != (3, n) or np.linalg.matrix_rank(G) < 3:
            raise ValueError("G: spin axes must be 3 x N and span 3-D")
        J = np.ascontiguousarray(p.J_kg_m2, dtype=np.float64).reshape(3, 3)
        if p.icl_mode not in ("accumulate", "truncate"):
            raise ValueError(f"icl_mode: must be 'accumulate' or 'truncate', got {p.icl_mode!r}")
        if p.integrator not in ("euler", "rk2"):
            raise ValueError(f"integrator: must be 'euler' or 'rk2', got {p.integrator!r}")
        self.params = p
        self.n = n
        self.dt_s = float(dt_s)
        self._L = np.concatenate((PAR.offsets(n=n), BUF.offsets(n=n)))
        par = PAR.allocate(n=n)

        def put(key, arr):                     # key: "P_<field>"
            v = PAR.view(par, key[2:], n=n).reshape(-1)
            a = np.asarray(arr, dtype=np.float64).ravel()
            if a.size != v.size:
                raise ValueError(f"{key}: {a.size} values for a field of {v.size}")
            v[:] = a

        put("P_J", J)
        put("P_Jinv", np.linalg.inv(J))
        put("P_G", G)
        put("P_Jrw", p.wheel_inertia_kg_m2)
        put("P_umax", p.max_torque_Nm)
        put("P_K", p.K)
        put("P_alpha", p.alpha)
        put("P_beta", p.beta)
        put("P_gamma", p.gamma)
        put("P_kicl", p.k_icl)
        put("P_lbar", p.lambda_bar)
        put("P_thmin", p.theta_min)
        put("P_thmax", p.theta_max)
        put("P_trunc", 1.0 if p.icl_mode == "truncate" else 0.0)
        put("P_treset", p.reset_period_s)
        put("P_rk2", 1.0 if p.integrator == "rk2" else 0.0)
        put("P_kns", p.null_space_gain)
        put("P_bias", np.zeros(n) if p.bias_speeds_rad_s is None else p.bias_speeds_rad_s)
        put("P_Pns", null_space_projector(G))
        put("P_coul", np.zeros(n) if p.coulomb_Nm is None else p.coulomb_Nm)
        put("P_visc", np.zeros(n) if p.viscous_Nm_s_per_rad is None else p.viscous_Nm_s_per_rad)
        put("P_gg", p.gravity_gradient_scale)
        put("P_tc", p.constant_torque_Nm)
        put("P_tN", p.inertial_torque_N_Nm)
        put("P_dt", dt_s)
        w_ex = 2.0 * math.pi / p.null_excitation_period_s if p.null_excitation_period_s > 0 else 0.0
        put("P_tforget", p.icl_forgetting_s)
        put("P_nexa", p.wheel_inertia_kg_m2 * p.null_excitation_rad_s * w_ex)
        put("P_nexw", w_ex)
        put("P_nexv", null_excitation_vector(G) if p.null_excitation_rad_s > 0 else np.zeros(n))
        put("P_nexref", p.null_excitation_residual_ref_Nm)
        put("P_tfmin", p.icl_forgetting_min_s)
        put("P_tconv", p.icl_convergence_s)
        self._par = par
        self._buf = BUF.allocate(n=n)
        self._W = np.zeros((4, 3, 3))
        buf = self._buf

        def view(key, size):                   # key: "B_<field>"; the field's flat view
            v = BUF.view(buf, key[2:], n=n).reshape(-1)
            assert v.size == size
            return v

        self.omega_BN_B = view("B_om", 3)
        self.sigma_BN = view("B_sig", 3)
        self.Omega_rad_s = view("B_Om", n)
        self.sigma_RN = view("B_sRN", 3)
        self.omega_RN_R = view("B_wRN", 3)
        self.domega_RN_R = view("B_dwRN", 3)
        self.r_hat_B = view("B_rhat", 3)
        self.u_Nm = view("B_u", n)
        self.u_d_Nm = view("B_ud", 3)
        self.theta_hat = view("B_th", n)
        self.residual_Nm = view("B_res", 3)
        self.sigma_BR = view("B_sBR", 3)
        self.S_YY = view("B_SYY", n * n).reshape(n, n)
        self.S_YU = view("B_SYU", n)
        self.excitation_gain = view("B_nexg", 1)      # the misfit gain of the last step
        self._i_havep = BUF.offset("havep", n=n)
        self._i_tres = BUF.offset("tres", n=n)
        self._i_frozen = BUF.offset("frozen", n=n)
        self._lambda_bar = float(p.lambda_bar)
        self._latching = p.icl_forgetting_s > 0.0
        self.mean_motion = 0.0
        self.reset()

    def reset(self) -> None:
        """Back to the initial state: theta_hat = theta_init, empty sums, no previous sample."""
        self._buf[:] = 0.0
        self._buf[self._i_tres] = np.nan
        self.theta_hat[:] = self.params.theta_init
        self.lambda_min = 0.0
        self.icl_active = False
        self._latched = False
        self.steps = 0.0     # a float: counting with an int would allocate past 256

    def skip(self) -> None:
        """The loop did not run the law this period (safe mode, invalid input): zero output,
        and the next step starts a fresh ICL sample (none spans the gap)."""
        self._buf[self._i_havep] = 0.0
        self.u_Nm[:] = 0.0

    def step(self, t_s: float) -> None:
        lam = icl_step_kernel(self._buf, self._par, self._L, self._W, self.n, t_s, self.mean_motion)
        self.lambda_min = lam
        self.icl_active = lam >= self._lambda_bar
        if self._latching:                     # the kernel's latch, mirrored
            if self.icl_active:
                self._latched = True
            elif self._latched:
                self.icl_active = True
        self.steps += 1.0
