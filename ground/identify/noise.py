"""Judging a residual against its noise floor (docs/design.md §7).

Two questions per channel, answered from the data alone:

* **How big is the noise?** ``floor``: a robust estimate of the measurement noise. Output-error
  channels (wheel level) carry the measurement noise itself, white: the floor is
  1.4826·MAD(Δ²r)/√6 (the second difference removes whatever is smooth at the sample rate,
  the median ignores sparse spikes such as command steps). Differenced channels (spacecraft
  level: J Δω over a window) carry the difference of two samples of white rate noise; their
  floor comes from the raw rate samples (Δ³, :func:`white_sigma_from_samples`) through J.
* **Is what is left white, with the right null?** A one-step difference of white noise has
  lag-1 autocorrelation −0.5 (docs/design.md §7): a plain Ljung–Box test calls every clean
  spacecraft log coloured. :func:`whiteness` tests the lags 2..L with Bartlett's variance
  (1 + 2ρ₁²)/n, the variance of an MA(1) process's autocorrelations, and (for the white
  null of an output-error residual) lag 1 as well; the statistic is χ² with (L−1) or L
  degrees of freedom under the null.

A channel is *consistent with noise* when its RMS is within ``RATIO_MAX`` of its floor and
the whiteness statistic is below its 99.9 % quantile. The structured part's size is
floor·√(ratio² − 1).
"""
from __future__ import annotations

import math

import numpy as np

MAD_TO_SIGMA = 1.4826
BINS = 20                # white_sigma_binned: at least this many quantile bins of the signal
BIN_ROWS = 50            # ... and one per this many rows
# a bin's σ above this multiple of the median bin's: the noise depends on the signal (50-row
# bins of noise that does not scatter to about 1.5 at most)
HETERO_RATIO = 2.0
BIN_CLIP = 5.0
RATIO_MAX = 1.1          # RMS within 10 % of the floor: the structured part is < 46 % of the noise
LAGS = 20
# 99.9 % quantiles of χ²(k), k = 19, 20
_CHI2_999 = {19: 43.82, 20: 45.31}


def white_sigma(r: np.ndarray) -> float:
    """σ of white noise in ``r`` that also carries a signal smooth at the sample rate."""
    r = np.asarray(r, dtype=float)
    if r.size < 8:
        return float(np.std(r))
    d2 = r[2:] - 2.0 * r[1:-1] + r[:-2]
    return MAD_TO_SIGMA * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)


def white_sigma_binned(r: np.ndarray, by: np.ndarray, bins: int | None = None) -> float:
    """RMS noise level of ``r`` when the noise depends on another signal ``by`` (a Hall speed
    estimate is noisier near zero speed): the rows are split into ``bins`` quantile bins of
    |by|, the robust Δ² σ is taken in each (a sparse spike, e.g. a step, does not move it), and
    the floor is the RMS of the rows' σ (``bins``: default one per ``BIN_ROWS`` rows, at
    least ``BINS``: the noise can change steeply with |by|). Equal to :func:`white_sigma` for noise that does not
    depend on ``by``; for noise that does, it is the noise's RMS, which the median over all
    rows underestimates (measured on an independent drive simulator's speeds: kurtosis 27,
    MAD floor 0.218 rad/s where white residuals have RMS 0.318)."""
    r = np.asarray(r, dtype=float)
    n = r.size
    if bins is None:
        bins = max(BINS, n // BIN_ROWS)
    if n < 20 * BINS:
        return white_sigma(r)
    return float(np.sqrt(np.mean(row_sigmas(r, by, bins) ** 2)))


def row_sigmas(r: np.ndarray, by: np.ndarray, bins: int | None = None) -> np.ndarray:
    """Each row's noise σ for :func:`white_sigma_binned` (the σ of its |by| bin)."""
    r = np.asarray(r, dtype=float)
    n = r.size
    if bins is None:
        bins = max(BINS, n // BIN_ROWS)
    if n < 20 * BINS:
        return np.full(n, white_sigma(r))
    d2 = r[2:] - 2.0 * r[1:-1] + r[:-2]
    key = np.abs(np.asarray(by, dtype=float))
    order = np.argsort(key[1:-1], kind="stable")
    sig_d2 = np.empty(d2.size)
    # equal bins of m rows (the last takes the remainder), all at once
    m = d2.size // bins
    X = d2[order[: bins * m]].reshape(bins, m)
    dev = np.abs(X - np.median(X, axis=1, keepdims=True))
    s_mad = MAD_TO_SIGMA * np.median(dev, axis=1)
    # the RMS of each bin's Δ² within BIN_CLIP robust σ (the noise can still vary inside a
    # bin, which the median alone would underestimate; a sparse spike stays out)
    keep = dev <= BIN_CLIP * s_mad[:, None]
    cnt = keep.sum(axis=1)
    ms = np.where(cnt > 0, (np.where(keep, dev, 0.0) ** 2).sum(axis=1) / np.maximum(cnt, 1),
                  s_mad ** 2)
    sig = np.sqrt(ms / 6.0)
    sig_d2[order[: bins * m]] = np.repeat(sig, m)
    sig_d2[order[bins * m:]] = sig[-1]
    out = np.empty(n)
    out[1:-1] = sig_d2
    out[0], out[-1] = sig_d2[0], sig_d2[-1]
    return out


def white_sigma_from_samples(x: np.ndarray) -> float:
    """σ of white noise on raw samples (third difference: removes a smooth signal with kinks
    at torque steps better than Δ²; Var Δ³n = 20 σ²)."""
    x = np.asarray(x, dtype=float)
    if x.size < 10:
        return float(np.std(x))
    d3 = x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]
    return MAD_TO_SIGMA * float(np.median(np.abs(d3 - np.median(d3)))) / math.sqrt(20.0)


def credited_floor(white: float, residual_hp: float, minimum: float) -> float:
    """The floor a differenced channel is judged against. ``white``: the measurement noise
    from the raw samples (what no model predicts); ``residual_hp``: the scale of the
    residual's own differences; ``minimum``: the smallest noise credited to the channel.
    Where the log carries measurable noise (white > minimum), the residual's differences may
    refine the floor only within the judgement's own tolerance (RATIO_MAX): beyond it they
    carry what the model misses (a wheel-local torque changing from window to window, an
    aliased rotor torque), which a floor must not swallow. On a noise-free log (white at or
    below the minimum) they are the discretisation of the log, credited in full."""
    if white > minimum:
        return max(white, min(residual_hp, RATIO_MAX * white))
    return max(residual_hp, minimum)


def autocorr(r: np.ndarray, lags: int = LAGS) -> np.ndarray:
    x = np.asarray(r, dtype=float) - float(np.mean(r))
    n = x.size
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: lags + 1]
    if ac[0] <= 0:
        return np.zeros(lags)
    return ac[1:] / ac[0]


def whiteness(r: np.ndarray, differenced: bool, lags: int = LAGS) -> dict:
    """Portmanteau statistic with the null of the channel (see the module docstring)."""
    n = int(np.size(r))
    if n <= lags + 2:
        return {"statistic": 0.0, "dof": 0, "critical_999": 0.0, "lag1": 0.0, "white": True,
                "null": "too short"}
    rho = autocorr(r, lags)
    k = np.arange(1, lags + 1)
    if differenced:
        var = (1.0 + 2.0 * rho[0] ** 2)
        q = float(n * np.sum(rho[1:] ** 2) / var)
        dof, null = lags - 1, ("one-step difference of white noise (MA(1), lag-1 -0.5 when "
                               "purely differenced): lags 2..L with Bartlett variance (1+2ρ1²)/n")
    else:
        q = float(n * (n + 2) * np.sum(rho * rho / (n - k)))
        dof, null = lags, "white (Ljung-Box, lags 1..L)"
    crit = _CHI2_999[dof]
    return {"statistic": q, "dof": dof, "critical_999": crit, "lag1": float(rho[0]),
            "white": bool(q < crit), "null": null}


def judge(name: str, r: np.ndarray, floor: float, differenced: bool,
          extra_structure: str | None = None, row_sigma: np.ndarray | None = None) -> dict:
    """Per-channel judgement: RMS, floor, ratio, whiteness, consistent-with-noise.
    ``row_sigma``: each row's noise σ where it varies (the whiteness test is then on the
    standardised residual: a few noisy rows must not decide the autocorrelations)."""
    r = np.asarray(r, dtype=float)
    rms = float(np.sqrt(np.mean(r * r))) if r.size else 0.0
    floor = float(max(floor, 1e-300))
    ratio = rms / floor
    if row_sigma is not None and r.size:
        w = whiteness(r / np.maximum(row_sigma, 1e-300 + 1e-12 * floor), differenced)
    else:
        w = whiteness(r, differenced)
    consistent = ratio <= RATIO_MAX and (w["white"] or ratio <= 1.02) and extra_structure is None
    out = {"channel": name, "rms": rms, "noise_floor": floor, "rms_over_floor": ratio,
           "structured_rms": floor * math.sqrt(max(ratio * ratio - 1.0, 0.0)),
           "whiteness": w, "consistent_with_noise": bool(consistent)}
    if extra_structure:
        out["structure_note"] = extra_structure
    return out


# white_sigma_without_lines: segments of the raw samples (Hann window), the high band of the
# spectrum of Δ³x (f ≥ fs/6: the motion a model predicts lies far below), and the bins within
# LINE_MARGIN_BINS of a known periodic source's line (and harmonics) left out
LINE_SEGMENT = 256
LINE_BAND_LOW = 1.0 / 6.0            # cycles per sample
LINE_MARGIN_BINS = 6
LINE_HARMONICS = 2
LINE_MIN_BINS = 400                  # fewer bins left: the time-domain Δ³ estimate instead


def folded_line_mask(f_lo: np.ndarray, f_hi: np.ndarray, seg: int,
                     margin_bins: int = LINE_MARGIN_BINS) -> np.ndarray:
    """(nseg, seg//2 + 1) mask of the rfft bins a source covers when its frequency (in
    cycles per sample) runs over [f_lo, f_hi] in a segment (f_lo, f_hi: (nseg, m) for m sources),
    folded into [0, ½] (a line above the Nyquist frequency shows at its alias), widened by
    ``margin_bins`` on each side. A source that sweeps a whole cycle per sample covers every bin."""
    g = np.arange(seg // 2 + 1) / seg                          # bin centres, cycles/sample
    w = margin_bins / seg
    a = (f_lo - w)[:, :, None]
    b = (f_hi + w)[:, :, None]
    # g is covered when m ± g falls inside [a, b] for some integer m
    hit = (np.ceil(a - g) <= np.floor(b - g)) | (np.ceil(a + g) <= np.floor(b + g))
    return hit.any(axis=1)


def _delta3_periodogram(x: np.ndarray, seg: int, p: int):
    """(periodogram of Δ³x per segment divided by the response |2 sin πf|^(2(3+p)) of Δ³ to
    the p-th difference of white noise (nseg, seg//2+1), bin frequencies in cycles/sample), or
    None when the log has fewer than two segments."""
    x = np.asarray(x, dtype=float)
    y = x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]
    nseg = y.size // seg
    if nseg < 2:
        return None
    Y = y[: nseg * seg].reshape(nseg, seg)
    win = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(seg) / seg)
    P = np.abs(np.fft.rfft((Y - Y.mean(axis=1, keepdims=True)) * win, axis=1)) ** 2 / float(win @ win)
    f = np.arange(seg // 2 + 1) / seg
    H = np.ones_like(f)
    H[1:] = (2.0 * np.sin(np.pi * f[1:])) ** (2 * (3 + p))
    return P / H, f


def _source_masks(source_hz, dt, nseg, seg, harmonics):
    """Per source (m), the (nseg, nbins) mask of the bins its lines (harmonics 1..h) cover."""
    S = np.abs(np.asarray(source_hz, float))[3: 3 + nseg * seg]
    S = S.reshape(nseg, seg, -1) * dt                        # cycles per sample
    lo, hi = S.min(axis=1), S.max(axis=1)
    out = []
    for i in range(S.shape[2]):
        m = np.zeros((nseg, seg // 2 + 1), dtype=bool)
        for h in range(1, harmonics + 1):
            m |= folded_line_mask(h * lo[:, i:i + 1], h * hi[:, i:i + 1], seg)
        out.append(m)
    return out


def white_sigma_without_lines(x: np.ndarray, dt: float, source_hz: np.ndarray | None = None,
                              seg: int = LINE_SEGMENT, harmonics: int = LINE_HARMONICS,
                              noise_differenced: int = 0, min_bins: int = LINE_MIN_BINS) -> dict:
    """σ of white noise on raw samples that also carry periodic signals at known frequencies.

    A periodic torque above the log's Nyquist frequency (a rotor turning several radians per
    sample) is not noise: it aliases into lines at frequencies the log itself tells (each
    source's |Ω|/2π folded into [0, fs/2]), which a time-domain scale (Δ³, MAD) counts as
    noise. Here the samples are cut into segments of ``seg``, Δ³ taken (it removes what is
    smooth at the sample rate), each segment's periodogram (Hann window) divided by the
    response of Δ³ to white noise, |2 sin πf|⁶, and the bins of the high band (f ≥ fs/6) that
    no source's line (harmonics 1..``harmonics``) comes near are kept. Their median over all
    segments is σ²·ln 2 for white noise (each bin is σ² times an exponential variable), and a
    line no source explains moves a median little. ``source_hz``: (n, m) instantaneous
    frequencies of the known sources (None: none). ``noise_differenced``: x carries the
    p-th difference of white noise, whose RMS is returned (√2 σ for p = 1). Returns
    {sigma, bins, fraction_kept, method, line_power_over_floor}: the last, per source, the
    mean of its own bins (those no other source covers) over σ² (1 for white noise; an
    aliased rotor torque puts it far above), None where it has none; with fewer than
    ``min_bins`` bins left (a short log, or sources sweeping the whole band) sigma is None
    (the caller keeps its time-domain estimate)."""
    p = int(noise_differenced)
    out = {"sigma": None, "bins": 0, "fraction_kept": 0.0,
           "method": "too few spectral bins free of known lines", "line_power_over_floor": []}
    spec = _delta3_periodogram(x, seg, p)
    if spec is None:
        return out
    R, f = spec
    nseg = R.shape[0]
    band = np.broadcast_to((f >= LINE_BAND_LOW) & (f < 0.5), R.shape)
    keep = band.copy()
    masks = []
    if source_hz is not None and np.size(source_hz):
        masks = _source_masks(source_hz, dt, nseg, seg, harmonics)
        for m in masks:
            keep &= ~m
    if int(keep.sum()) < min_bins:
        return out
    s2 = float(np.median(R[keep]) / math.log(2.0))
    excess = []
    for i, m in enumerate(masks):
        own = m & band
        for j, m2 in enumerate(masks):
            if j != i:
                own = own & ~m2
        excess.append({"ratio": float(np.mean(R[own]) / s2) if own.any() and s2 > 0 else None,
                       "bins": int(own.sum())})
    # Var Δᵖn = C(2p, p) σ²
    gain = math.sqrt(math.comb(2 * p, p))
    out.update({"sigma": gain * math.sqrt(s2), "bins": int(keep.sum()),
                "fraction_kept": float(keep.sum() / band.sum()),
                "method": "spectral: median of the high band of Δ³'s periodogram, the bins near "
                          "each rotor's spin line (folded into the log's band) left out",
                "line_power_over_floor": excess})
    return out
