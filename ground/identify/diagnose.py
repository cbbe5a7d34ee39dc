"""`unexplained`: what a structured residual follows, when no effect of the library explains it.

The residual of one channel (scaled by its noise floor σ) is regressed, group by group, on a
library of generic diagnostic signals (built by each level: rotor-angle harmonics, wheel
torques along each body axis, ω̇, ω × (·) ω, Ω_i, sign(Ω_i), constant, drift, orbit-rate
harmonics, command steps, ...). A group of m columns is *significant* when the drop in
Σ r²/σ² it buys exceeds m·ln(n) + ``MARGIN`` (a BIC rule with a margin, so that clean data,
tried on every group of the library, gives no entry) and the part it explains is at least
``MIN_RMS_OVER_FLOOR`` of σ (smaller structure is "consistent with noise"). The best group is taken, its fit
subtracted, and the search repeated (at most ``MAX_ENTRIES`` per channel). A channel judged
structured (:mod:`ground.identify.noise`) on which no group is significant still gets an
entry, "matches no diagnostic signal", with the dominant frequency of what is left: the list
is never empty while structure remains.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ground.identify.noise import RATIO_MAX

MARGIN = 30.0
MAX_ENTRIES = 3
# the part a group explains must be at least this fraction of the noise floor (RMS): the same
# line as noise.RATIO_MAX (a structured part below √(1.1² − 1) = 0.46 σ is "consistent with noise")
MIN_RMS_OVER_FLOOR = math.sqrt(RATIO_MAX ** 2 - 1.0)


@dataclass
class Group:
    signature: str                 # what the residual follows, in words
    wheel: int | None              # 1-based, or None
    X: np.ndarray                  # (n, m) columns, aligned with the channel's residual
    key: str = ""                  # short machine name


def _lstsq_drop(r, X):
    """(drop in Σ r², coefficients, fitted) of the least-squares fit of r on X (normal
    equations on the column-scaled X, pseudo-inverse for rank deficiency: the groups are a
    few columns wide)."""
    # einsum, not BLAS: tall-skinny products are faster without BLAS threads on a busy machine
    G = np.einsum("ij,ik->jk", X, X)
    d = np.sqrt(np.maximum(np.diag(G), 0.0))
    keep = d > 1e-150 * max(1.0, float(d.max(initial=0.0)))
    coef = np.zeros(X.shape[1])
    if not keep.any():
        return 0.0, coef, np.zeros_like(r)
    dk = d[keep]
    Gs = G[np.ix_(keep, keep)] / np.outer(dk, dk)
    g = np.einsum("ij,i->j", X[:, keep], r) / dk
    c = np.linalg.pinv(Gs, rcond=1e-10) @ g
    coef[keep] = c / dk
    drop = float(c @ g)                      # Σr² − Σ(r − Xc)² at the least-squares c
    return drop, coef, None


def dominant_frequency(r: np.ndarray, dt: float, series: int = 1) -> float:
    """Frequency of the largest spectral peak. ``series``: r interleaves that many series
    (spacecraft rows: x, y, z of each window); the spectrum is each series' own, summed (the
    flattened array's spectrum would put a line f at (k + f)/series)."""
    x = np.asarray(r, float)
    x = x[: x.size - x.size % series].reshape(-1, series)
    x = x - x.mean(axis=0)
    p = (np.abs(np.fft.rfft(x, axis=0)) ** 2).sum(axis=1)
    if p.size < 3:
        return 0.0
    k = int(np.argmax(p[1:])) + 1
    return float(k / (x.shape[0] * dt))


def diagnose(channel: str, r: np.ndarray, sigma: float, groups: list[Group],
             structured: bool, dt: float, series: int = 1) -> list[dict]:
    """Entries for one channel (see the module docstring)."""
    r = np.asarray(r, dtype=float).copy()
    n = r.size
    if n < 20 or sigma <= 0:
        return []
    s2 = sigma * sigma
    entries: list[dict] = []
    used: set[int] = set()
    total0 = float(np.einsum("i,i->", r, r))
    excess0 = max(total0 - n * s2, 0.0)
    for _ in range(MAX_ENTRIES):
        best = None
        for gi, g in enumerate(groups):
            if gi in used:
                continue
            drop, coef, fitted = _lstsq_drop(r, g.X)
            m = g.X.shape[1]
            score = drop / s2 - m * math.log(n)
            if score > MARGIN and drop >= MIN_RMS_OVER_FLOOR ** 2 * n * s2 and (best is None or score > best[0]):
                best = (score, gi, drop, coef, fitted)
        if best is None:
            break
        score, gi, drop, coef, _ = best
        g = groups[gi]
        used.add(gi)
        r -= np.einsum("ij,j->i", g.X, coef)
        entries.append({"signature": g.signature, "wheel": g.wheel, "channel": channel,
                        "rms": math.sqrt(max(drop, 0.0) / n),
                        "evidence": {"signal": g.key, "columns": int(g.X.shape[1]),
                                     "delta_chi2": drop / s2, "bic_score": score,
                                     "fraction_of_structured_part":
                                         (drop / excess0 if excess0 > 0 else None),
                                     "coefficients": [float(c) for c in coef[:12]],
                                     "noise_floor": sigma}})
    rest = float(np.einsum("i,i->", r, r))
    if structured and (not entries or rest > n * s2 * 1.21):
        f = dominant_frequency(r, dt, series)
        entries.append({"signature": "structured residual that matches no diagnostic signal "
                                     f"(dominant frequency {f:.4g} Hz)",
                        "wheel": None, "channel": channel,
                        "rms": math.sqrt(max(rest / n - s2, 0.0)),
                        "evidence": {"signal": "none", "rms_over_floor": math.sqrt(rest / n) / sigma,
                                     "dominant_frequency_Hz": f, "noise_floor": sigma}})
    return entries
