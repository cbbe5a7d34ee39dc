"""One residual/selection engine for both identification levels.

A *problem* (wheel level: :class:`ground.identify.wheel.WheelProblem`, spacecraft level:
:class:`ground.identify.spacecraft.SpacecraftProblem`) turns a list of candidate *terms*
with parameter values into residuals, one array per channel (velocity and current at wheel
level, body torque at spacecraft level). It may also have *base* parameters that are always
fitted (the wheel health θ at spacecraft level).

Fit. The residual channels have different units and unknown noise levels, so the fit
maximises the Gaussian likelihood with one unknown variance per channel, i.e. it minimises
``L = Σ_c n_c ln(RSS_c / n_c)``. That is Gauss–Newton with per-channel weights n_c / RSS_c
recomputed at every accepted step (Levenberg–Marquardt damping, numerical Jacobian by
forward differences; linear problems use the exact least-squares solution instead).
Parameters of non-smooth terms (a quantisation step) are not differentiated: they are set by
the term's own scan and held. The parameter covariance is (Jᵀ W J)⁻¹ with W the final
weights (it assumes white residuals: the whiteness figure says how far that holds).

Selection. Greedy forward selection with BIC = L + k ln N. Before each round the residual is
judged against its noise floor, channel by channel (``problem.judge``, see
:mod:`ground.identify.noise`: a robust floor from the data, the RMS as a multiple of it, a
whiteness statistic with the null of the channel — white for output-error residuals, a
one-step difference of white noise, lag-1 −0.5, for the spacecraft level's ΔJω rows); the
selection stops as soon as every channel is consistent with noise. Otherwise each round fits
every candidate not yet chosen together with those already chosen, and adds the one that
lowers BIC most, provided (a) ΔBIC < −``bic_threshold``, (b) its parameters are significant
(Wald z > ``z_min``), (c) it explains at least ``min_gain`` of the *structured* part of the
weighted residual (what lies above the noise floors), and (d) the value is inside the term's
physical bounds and above its resolution floor (a time constant or delay below a tenth of the
log period, a torque scale within 2 % of one: the log cannot tell such an effect from the
discretisation of whatever produced it). When no candidate qualifies while structure remains,
the stop reason says so and the caller reports what the residual follows
(:mod:`ground.identify.diagnose`, ``unexplained``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np


@dataclass
class Term:
    """One candidate effect on one wheel (or spacecraft-wide)."""
    effect: str
    wheel: int | None                    # 1-based, or None
    names: tuple[str, ...]               # flat parameter names (vectors as key[0], key[1], ...)
    init: list[np.ndarray]               # starting points (the best by residual is used)
    scale: np.ndarray                    # typical magnitude (finite-difference steps, scaling)
    lower: np.ndarray
    upper: np.ndarray
    smooth: bool = True                  # False: scanned and held, never differentiated
    regressor_name: str = ""             # what to plot the residual against

    @property
    def label(self) -> str:
        return self.effect if self.wheel is None else f"{self.effect}[wheel {self.wheel}]"

    @property
    def key(self) -> tuple[str, int | None]:
        return (self.effect, self.wheel)

    @property
    def k(self) -> int:
        return len(self.names)


class Problem(Protocol):
    channels: tuple[str, ...]
    n_base: int
    base_init: np.ndarray
    base_scale: np.ndarray
    linear: bool

    def candidates(self) -> list[Term]: ...
    def residuals(self, base: np.ndarray, terms: Sequence[Term],
                  values: Sequence[np.ndarray]) -> list[np.ndarray]: ...


@dataclass
class Fit:
    terms: list[Term]
    base: np.ndarray
    values: list[np.ndarray]
    base_cov: np.ndarray
    cov: list[np.ndarray]
    residuals: list[np.ndarray]
    rss: np.ndarray               # per channel
    n: np.ndarray                 # per channel
    objective: float              # Σ n_c ln(RSS_c / n_c)
    k: int

    @property
    def bic(self) -> float:
        return self.objective + self.k * math.log(float(self.n.sum()))

    def rms(self) -> np.ndarray:
        return np.sqrt(self.rss / self.n)

    def value_of(self, key) -> np.ndarray | None:
        for t, v in zip(self.terms, self.values):
            if t.key == key:
                return v
        return None


def _gram(A, B):
    # einsum, not BLAS: tall-skinny products are faster without BLAS threads on a busy machine
    return np.einsum("ij,ik->jk", A, B)


def _objective(res: list[np.ndarray]) -> tuple[float, np.ndarray, np.ndarray]:
    n = np.array([r.size for r in res], dtype=float)
    rss = np.array([float(np.einsum("i,i->", r, r)) for r in res])
    rss_safe = np.maximum(rss, 1e-300)
    return float(np.sum(n * np.log(rss_safe / n))), rss, n


def ljung_box(r: np.ndarray, lags: int = 20) -> float:
    """Ljung–Box Q of a residual (χ² with ``lags`` degrees of freedom if white)."""
    x = r - r.mean()
    n = x.size
    if n <= lags + 2:
        return 0.0
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: lags + 1]
    if ac[0] <= 0:
        return 0.0
    rho = ac[1:] / ac[0]
    k = np.arange(1, lags + 1)
    return float(n * (n + 2) * np.sum(rho * rho / (n - k)))


def lag1(r: np.ndarray) -> float:
    x = r - r.mean()
    d = float(x @ x)
    return float(x[1:] @ x[:-1]) / d if d > 0 else 0.0


# 99.9 % quantile of χ²(20)
LB_CRIT_20 = 45.31


def is_white(res: list[np.ndarray], lags: int = 20) -> bool:
    return all(ljung_box(r, lags) < LB_CRIT_20 for r in res)


def _bt(bv, terms):
    return bv[0], terms, bv[1]


def _pack(problem, terms):
    """Free-parameter index map: base first, then each smooth term's parameters."""
    idx, pos = [], problem.n_base
    for t in terms:
        if t.smooth:
            idx.append(slice(pos, pos + t.k))
            pos += t.k
        else:
            idx.append(None)
    return idx, pos



def _weighted_jacobian(problem, terms, unpack, x, res, w, sc, hi):
    """Weighted residual vector and its forward-difference Jacobian (step 1e-3 of each
    parameter's scale, taken backwards at an upper bound)."""
    nfree = x.size
    r = np.concatenate([ri * math.sqrt(wi) for ri, wi in zip(res, w)])
    J = np.empty((r.size, nfree))
    for j in range(nfree):
        h = 1e-3 * sc[j]
        xp = x.copy()
        xp[j] += h
        if xp[j] > hi[j]:
            xp[j] = x[j] - h
            h = -h
        rp = problem.residuals(*_bt(unpack(xp), terms))
        J[:, j] = (np.concatenate([ri * math.sqrt(wi) for ri, wi in zip(rp, w)]) - r) / h
    return r, J


def fit(problem: Problem, terms: Sequence[Term], start: Sequence[np.ndarray] | None = None,
        base_start: np.ndarray | None = None, max_iter: int = 40) -> Fit:
    """Fit the base parameters and the parameters of ``terms`` (see the module docstring)."""
    terms = list(terms)
    values = [np.array(s if s is not None else t.init[0], dtype=float)
              for t, s in zip(terms, start or [None] * len(terms))]
    base = np.array(problem.base_init if base_start is None else base_start, dtype=float)
    if getattr(problem, "linear", False):
        return _fit_linear(problem, terms, values)
    idx, nfree = _pack(problem, terms)
    lo = np.concatenate([np.full(problem.n_base, -np.inf)] +
                        [t.lower for t, s in zip(terms, idx) if s is not None] or [np.zeros(0)])
    hi = np.concatenate([np.full(problem.n_base, np.inf)] +
                        [t.upper for t, s in zip(terms, idx) if s is not None] or [np.zeros(0)])
    sc = np.concatenate([np.asarray(problem.base_scale, float)] +
                        [t.scale for t, s in zip(terms, idx) if s is not None] or [np.zeros(0)])

    def unpack(x):
        vals = [x[s].copy() if s is not None else v for s, v in zip(idx, values)]
        return x[: problem.n_base].copy(), vals

    x = np.concatenate([base] + [v for v, s in zip(values, idx) if s is not None] or [np.zeros(0)])
    res = problem.residuals(*_bt(unpack(x), terms))
    L, rss, n = _objective(res)
    mu = 1e-3
    for _ in range(max_iter if nfree else 0):
        w = n / np.maximum(rss, 1e-300)
        r, J = _weighted_jacobian(problem, terms, unpack, x, res, w, sc, hi)
        D = J                               # Jacobian in scaled parameters z = x / sc
        D *= sc                             # (in place: J is not used again)
        A = _gram(D, D)
        g = _gram(D, r[:, None])[:, 0]
        improved = False
        for _ls in range(12):
            try:
                step = -np.linalg.solve(A + mu * np.diag(np.diag(A) + 1e-12), g) * sc
            except np.linalg.LinAlgError:
                mu *= 10
                continue
            xn = np.clip(x + step, lo, hi)
            rn = problem.residuals(*_bt(unpack(xn), terms))
            Ln, rssn, _ = _objective(rn)
            if Ln < L - 1e-12 * abs(L):
                dec = L - Ln
                x, res, L, rss = xn, rn, Ln, rssn
                mu = max(mu / 3, 1e-9)
                improved = True
                break
            mu *= 4
        if not improved or dec < 1e-3:
            break
    base, vals = unpack(x)
    # covariance from the final Jacobian with the final weights
    w = n / np.maximum(rss, 1e-300)
    cov_full = np.full((nfree, nfree), np.nan)
    if nfree:
        r, J = _weighted_jacobian(problem, terms, unpack, x, res, w, sc, hi)
        try:
            cov_full = np.linalg.pinv(_gram(J, J))
        except np.linalg.LinAlgError:
            pass
    covs = []
    for s, t in zip(idx, terms):
        covs.append(cov_full[s, s] if s is not None else np.full((t.k, t.k), np.nan))
    k = problem.n_base + sum(t.k for t in terms)
    return Fit(terms, base, vals, cov_full[: problem.n_base, : problem.n_base], covs, res, rss,
               n, L, k)


def _fit_linear(problem, terms, values) -> Fit:
    """Least squares: residual = b − A x with A, b from the problem. Rows may belong to
    several channels (``problem.row_channel``): then the same likelihood as the nonlinear fit
    (one unknown variance per channel) by iteratively reweighted least squares, starting from
    the problem's noise floors (``problem.channel_floors()``)."""
    A, b, slices = problem.design(terms)
    rc = getattr(problem, "row_channel", None)
    nch = 1 if rc is None else int(rc.max()) + 1
    if nch == 1:
        rc = np.zeros(b.size, dtype=int)
    k = A.shape[1]
    # per-channel normal equations, once: the reweighting then costs k×k work only
    # (einsum, not BLAS: tall-skinny products are faster without BLAS threads on a busy machine)
    Gc, gc, bb, n = [], [], [], np.zeros(nch)
    for c in range(nch):
        m = rc == c
        Ac, bc = A[m], b[m]
        Gc.append(np.einsum("ij,ik->jk", Ac, Ac))
        gc.append(np.einsum("ij,i->j", Ac, bc))
        bb.append(float(np.einsum("i,i->", bc, bc)))
        n[c] = float(m.sum())
    mins = np.asarray(problem.channel_min_floors(), float) if (
        nch > 1 and hasattr(problem, "channel_min_floors")) else np.full(nch, 1e-300)
    sig = (np.maximum(np.asarray(problem.channel_floors(), float), 1e-300) if nch > 1
           else np.ones(1))

    def solve(w):
        G = sum(wc * Gi for wc, Gi in zip(w, Gc))
        g = sum(wc * gi for wc, gi in zip(w, gc))
        d = np.sqrt(np.maximum(np.diag(G), 1e-300))
        Gs = G / np.outer(d, d)
        P = np.linalg.pinv(Gs, rcond=1e-13, hermitian=True)
        return (P @ (g / d)) / d, P, d

    def rss_of(x):
        return np.array([max(bb[c] - 2.0 * float(x @ gc[c]) + float(x @ Gc[c] @ x), 0.0)
                         for c in range(nch)])
    for _ in range(8 if nch > 1 else 1):
        x, P, d = solve(1.0 / sig ** 2)
        rss = rss_of(x)
        sig_new = np.maximum(np.sqrt(rss / n), mins)
        if np.allclose(sig_new, sig, rtol=1e-4):
            sig = sig_new
            break
        sig = sig_new
    r = b - A @ x
    res = [r[rc == c] for c in range(nch)]
    L, rss, n = _objective(res)
    if nch > 1:
        # the likelihood with each channel's variance bounded below by its floor (a
        # noise-free channel must not dominate by ln(RSS) → −∞)
        v = np.maximum(rss / n, mins ** 2)
        L = float(np.sum(n * np.log(v) + rss / v - n))
    # covariance with the final per-channel variances (dof-corrected)
    s2 = np.array([max(rss[c] / max(n[c] - x.size / nch, 1), mins[c] ** 2) for c in range(nch)])
    _, P, d = solve(1.0 / s2)
    cov = P / np.outer(d, d)
    nb = problem.n_base
    vals = [x[s] for s in slices]
    covs = [cov[s, s] for s in slices]
    return Fit(list(terms), x[:nb], vals, cov[:nb, :nb], covs, res, rss, n, L, x.size)


def wald_z(v: np.ndarray, cov: np.ndarray) -> float:
    if not np.all(np.isfinite(cov)):
        return float("inf")     # held (non-smooth) parameter: judged by BIC and gain only
    keep = np.diag(cov) > 0.0
    if not keep.all():
        # a component the data cannot estimate (its column is empty: friction of a wheel that
        # never spins, in a group term) has no variance and carries no evidence either way:
        # the joint test is over the others (a singular cov made it 0, or not, by the last
        # bits of the factorisation)
        if not keep.any():
            return 0.0
        v, cov = v[keep], cov[np.ix_(keep, keep)]
    if v.size == 1:
        s = math.sqrt(max(float(cov[0, 0]), 1e-300))
        return abs(float(v[0])) / s
    try:
        q = float(v @ np.linalg.solve(cov, v))
    except np.linalg.LinAlgError:
        return 0.0
    return math.sqrt(max(q, 0.0) / v.size)


def _best_start(problem, chosen: Fit, cand: Term) -> np.ndarray:
    """The candidate's starting point with the lowest objective (others held at their fit)."""
    if len(cand.init) == 1:
        return cand.init[0]
    best, bestL = cand.init[0], math.inf
    for s in cand.init:
        res = problem.residuals(chosen.base, chosen.terms + [cand], chosen.values + [s])
        L = _objective(res)[0]
        if L < bestL:
            best, bestL = s, L
    return best


@dataclass
class Step:
    term: Term
    fit: Fit
    delta_bic: float
    z: float
    gain: float                       # fraction of the weighted residual it explains
    tried: list[dict] = field(default_factory=list)


@dataclass
class Selection:
    baseline: Fit
    final: Fit
    steps: list[Step]
    white_before: bool
    white_after: bool
    stop_reason: str
    last_tried: list = field(default_factory=list)


def consistent_with_noise(problem, f: Fit) -> tuple[bool, list[dict]]:
    """(all channels consistent with noise, per-channel judgements) — problem.judge if the
    problem has one (both levels do), else the plain whiteness test."""
    judge = getattr(problem, "judge", None)
    if judge is None:
        return is_white(f.residuals), []
    js = judge(f)
    return all(j["consistent_with_noise"] for j in js), js


def _weights(problem, f: Fit) -> np.ndarray:
    """Per-channel weights n_c / RSS_c, with RSS_c bounded below by the channel's smallest
    credited noise (``problem.channel_min_floors``, if any)."""
    lo = np.full(f.n.size, 1e-300)
    if hasattr(problem, "channel_min_floors"):
        m = np.asarray(problem.channel_min_floors(), float)
        if m.size == f.n.size:
            lo = np.maximum(lo, f.n * m ** 2)
    return f.n / np.maximum(f.rss, lo)


def _noise_cost(problem, f: Fit) -> float:
    """Weighted cost the residual would have at its noise floors (current weights)."""
    _, js = consistent_with_noise(problem, f)
    if not js:
        return 0.0
    floors = np.array([j["noise_floor"] for j in js])
    if floors.size == f.n.size:
        rss_floor = f.n * floors ** 2
    else:   # several judged channels (e.g. body axes) inside one fitted channel
        ch = np.array([j.get("fit_channel", 0) for j in js])
        rss_floor = np.array([f.n[c] / max(int(np.sum(ch == c)), 1) *
                              float(np.sum(floors[ch == c] ** 2)) for c in range(f.n.size)])
    return float(np.sum(_weights(problem, f) * np.minimum(rss_floor, f.rss)))


def _prune(problem, current: Fit, steps: list, bic_threshold: float, z_min: float):
    """Backward pass: a chosen term whose value, refitted with the terms chosen after it, has
    fallen below its resolution floor is dropped, and one that lost its significance is
    dropped when the fit without it is not worse by more than ``bic_threshold`` (a greedy step
    can take a term that a later, better one explains: a torque scale for a torque that
    changes with speed)."""
    pruned = []
    changed = True
    while changed and len(current.terms) > 1:
        changed = False
        for i, t in enumerate(current.terms):
            v, c = current.values[i], current.cov[i]
            off = getattr(t, "off", np.zeros(t.k))
            floor = getattr(t, "floor", None)
            resolved = floor is None or bool(np.max(np.abs(v - off) / floor) >= 1.0)
            if resolved and wald_z(v - off, c) > z_min:
                continue
            terms = current.terms[:i] + current.terms[i + 1:]
            vals = current.values[:i] + current.values[i + 1:]
            f = fit(problem, terms, vals, current.base)
            # below its resolution floor a value is not told from the discretisation of
            # whatever made the log (the forward step would not have taken it): dropped
            if not resolved or f.bic - current.bic < bic_threshold:
                current = f
                steps = [s for s in steps if s.term is not t]
                pruned.append(t.label)
                changed = True
                break
    return current, steps, pruned


class _Rows:
    """A nonlinear problem seen on some of its rows only (the same rows of every channel)."""
    linear = False

    def __init__(self, problem, rows: slice):
        self.p, self.rows = problem, rows
        self.channels, self.n_base = problem.channels, problem.n_base
        self.base_init, self.base_scale = problem.base_init, problem.base_scale

    def residuals(self, base, terms, values):
        return [r[self.rows] for r in self.p.residuals(base, terms, values)]


def _heldout_objective(problem, fit_rows, test_rows, terms, values, base) -> float:
    """Objective on ``test_rows`` of the model ``terms`` fitted on ``fit_rows`` (from the
    given values: a few iterations suffice)."""
    f = fit(_Rows(problem, fit_rows), terms, values, base, max_iter=HOLDOUT_ITER)
    return _objective(_Rows(problem, test_rows).residuals(f.base, terms, f.values))[0]


HOLDOUT_ITER = 8


def _holdout_check(problem, current: Fit, steps: list):
    """Each chosen term must improve the prediction of data its fit did not see: two folds
    (the first and the second half of the rows), the model with and without the term fitted on
    one and its objective taken on the other; a term whose summed held-out gain is not
    positive is dropped (it fits something particular to the rows it saw: a drift, one
    stretch's mismatch). Only for problems that ask for it (``problem.holdout_check``)."""
    n = int(current.n[0])
    if len(current.terms) == 0 or n < 200:
        return current, steps, []
    a, b = slice(0, n // 2), slice(n // 2, n)
    folds = ((a, b), (b, a))
    dropped = []
    changed = True
    while changed and current.terms:
        changed = False
        full = [_heldout_objective(problem, f, t, current.terms, current.values, current.base)
                for f, t in folds]
        worst, worst_gain = None, 0.0
        for i, t in enumerate(current.terms):
            terms = current.terms[:i] + current.terms[i + 1:]
            vals = current.values[:i] + current.values[i + 1:]
            gain = sum(_heldout_objective(problem, f, te, terms, vals, current.base) - L
                       for (f, te), L in zip(folds, full))
            if gain <= worst_gain:
                worst, worst_gain = i, gain
        if worst is not None:
            t = current.terms[worst]
            current = fit(problem, current.terms[:worst] + current.terms[worst + 1:],
                          current.values[:worst] + current.values[worst + 1:], current.base)
            steps = [s for s in steps if s.term is not t]
            dropped.append(t.label)
            changed = True
    return current, steps, dropped


def select(problem: Problem, bic_threshold: float = 10.0, z_min: float = 4.0,
           min_gain: float = 0.05, max_effects: int = 4) -> Selection:
    """Greedy forward selection (see the module docstring)."""
    current = fit(problem, [])
    baseline = current
    white0 = is_white(baseline.residuals)
    steps: list[Step] = []
    reason = ""
    while len(steps) < max_effects:
        ok_noise, js = consistent_with_noise(problem, current)
        if ok_noise:
            reason = "residual consistent with noise on every channel (" + ", ".join(
                f"{j['channel']} {j['rms_over_floor']:.3g}x floor" for j in js) + ")"
            last_tried = []
            break
        taken = {t.key for t in current.terms}
        w = _weights(problem, current)
        cost_cur = float(w @ current.rss)
        # the gain is judged against the structured part (what is above the noise floor)
        excess = max(cost_cur - _noise_cost(problem, current), 1e-12 * cost_cur)
        best: Step | None = None
        tried = []
        groups = {t.effect for t in current.terms if getattr(t, "group", False)}
        singles = {t.effect for t in current.terms if not getattr(t, "group", False)}
        for cand in problem.candidates():
            if cand.key in taken:
                continue
            # a group term (one effect in every wheel) and its single-wheel terms exclude
            # each other (the same columns)
            if (cand.effect in groups) or (getattr(cand, "group", False) and cand.effect in singles):
                continue
            # a problem may rule out combinations (one model structure per wheel)
            compatible = getattr(problem, "compatible", None)
            if compatible is not None and not compatible(current.terms, cand):
                continue
            s0 = _best_start(problem, current, cand)
            f = fit(problem, current.terms + [cand], current.values + [s0], current.base)
            dbic = f.bic - current.bic
            v, c = f.values[-1], f.cov[-1]
            off = getattr(cand, "off", np.zeros(cand.k))
            z = wald_z(v - off, c)
            gain = (cost_cur - float(w @ f.rss)) / excess
            inside = bool(np.all(v > cand.lower) and np.all(v < cand.upper))
            floor = getattr(cand, "floor", None)
            # a vector effect (ΔJ, a tilt) is resolved when its largest part is
            resolved = floor is None or bool(np.max(np.abs(v - off) / floor) >= 1.0)
            ok = dbic < -bic_threshold and z > z_min and gain > min_gain and inside and resolved
            tried.append({"effect": cand.effect, "wheel": cand.wheel,
                          "parameters": [float(x) for x in v], "delta_bic": float(dbic),
                          "z": float(z) if math.isfinite(z) else None, "gain": float(gain),
                          "qualifies": bool(ok)})
            if ok and (best is None or dbic < best.delta_bic):
                best = Step(cand, f, dbic, z, gain)
        if best is None:
            reason = ("no candidate of the library explains the structured residual left ("
                      + ", ".join(f"{j['channel']} {j['rms_over_floor']:.3g}x floor"
                                  for j in js) + "): see unexplained")
            last_tried = tried
            break
        best.tried = tried
        steps.append(best)
        current = best.fit
    else:
        reason = f"stopped at max_effects={max_effects}"
    current, steps, pruned = _prune(problem, current, steps, bic_threshold, z_min)
    if pruned:
        reason += "; dropped after the later terms were added: " + ", ".join(pruned)
    if getattr(problem, "holdout_check", False):
        current, steps, unseen = _holdout_check(problem, current, steps)
        if unseen:
            reason += ("; dropped, no better on rows their fit did not see: "
                       + ", ".join(unseen))
    sel = Selection(baseline, current, steps, white0, is_white(current.residuals), reason)
    sel.last_tried = locals().get("last_tried", [])
    return sel
