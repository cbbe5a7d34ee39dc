"""summary.md and the plots of a campaign.

Success rate of a criterion: met / runs (a failed run meets no criterion), with the Wilson
score interval at 95 % (z = 1.959964): for n runs and p = met / n,
``(p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``. Unlike p +- z sqrt(p(1-p)/n) it
stays inside [0, 1] and does not collapse to zero width at p = 0 or 1.

Plots (``plots/``): histograms of the key metrics, success rate of each criterion against each
varied parameter (binned: quantile bins for continuous draws, one bin per value for a choice),
and the envelope (median, 5-95 %) over runs of theta_hat - phi per wheel (runs where that wheel
is healthy and where it is degraded, apart), of the estimation error
|theta_hat - phi| of the degraded wheels, and of the attitude error |sigma_BR| over time.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

Z95 = 1.959963984540054
HIST_METRICS = ("degraded_within_0p05_time_s", "mean_error_degraded_pct", "mean_error_healthy_pct",
                "lambda_cross_time_s", "attitude_error_final", "max_abs_torque_Nm", "wall_time_s")


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def criterion_rates(camp, records) -> list[dict]:
    n = len(records)
    out = []
    for c in camp.criteria:
        met = sum(1 for r in records if r["row"].get("criteria", {}).get(c.name))
        lo, hi = wilson(met, n)
        out.append({"name": c.name, "condition": c.text, "met": met, "runs": n,
                    "rate": met / n if n else float("nan"), "ci95": (lo, hi)})
    return out


def _num(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _stats(vals):
    a = np.array([v for v in vals if v is not None], dtype=float)
    if a.size == 0:
        return None
    return a.size, float(np.median(a)), float(np.percentile(a, 5)), float(np.percentile(a, 95))


def describe_parameter(pc) -> str:
    if pc.dist == "uniform":
        return f"uniform [{pc.low:g}, {pc.high:g}]"
    if pc.dist == "normal":
        return f"normal mean {pc.mean:g}, std {pc.std:g}"
    if pc.dist == "choice":
        return f"choice {list(pc.values)}"
    if pc.dist == "grid":
        return f"grid {list(pc.values)}"
    return f"fixed {pc.value!r}"


def write_summary(out: Path, camp, records, engine_desc: str, wall_s: float | None, plots: list[str]) -> str:
    cf = camp.file
    n = len(records)
    ok = sum(1 for r in records if r["row"]["status"] == "ok")
    failed = [r["row"] for r in records if r["row"]["status"] != "ok"]
    lines = [f"# Campaign {cf.name}", "", cf.description.strip(), "",
             f"- base scenario: `{camp.scenario_path}`, mode {cf.mode}, campaign seed {cf.seed}",
             f"- runs: {n} of {cf.runs} on disk, {ok} ok, {len(failed)} failed",
             f"- engine: {engine_desc}" + (f", wall time of this session {wall_s:.0f} s" if wall_s else ""),
             f"- SPEC fingerprint {camp.fingerprint}", "",
             "## Success rate per criterion", "",
             "Rate over all runs on disk (a failed run meets no criterion); 95 % Wilson score interval.", "",
             "| criterion | condition | met / runs | rate | 95 % CI |", "|---|---|---|---|---|"]
    for r in criterion_rates(camp, records):
        lo, hi = r["ci95"]
        lines.append(f"| {r['name']} | `{r['condition']}` | {r['met']} / {r['runs']} | {100 * r['rate']:.1f} % | "
                     f"{100 * lo:.1f} – {100 * hi:.1f} % |")
    lines += ["", "## Parameters", "", "| parameter | distribution |", "|---|---|"]
    for key, pc in cf.parameters.items():
        d = describe_parameter(pc)
        if pc.apply != "set":
            d += f" ({pc.apply})"
        lines.append(f"| `{key}` | {d} |")
    lines += ["", "## Key metrics over the ok runs", "", "| metric | runs with a value | median | 5 % | 95 % |",
              "|---|---|---|---|---|"]
    oks = [r for r in records if r["row"]["status"] == "ok"]
    for m in HIST_METRICS:
        s = _stats([_num((r["row"].get("metrics") or {}).get(m)) for r in oks])
        if s:
            lines.append(f"| {m} | {s[0]} | {s[1]:.4g} | {s[2]:.4g} | {s[3]:.4g} |")
        else:
            lines.append(f"| {m} | 0 | — | — | — |")
    lines += _tracking_table(camp, records)
    if failed:
        lines += ["", "## Failed runs", "", "| run | error |", "|---|---|"]
        for r in failed[:50]:
            lines.append(f"| {r['run']} | {str(r.get('error')).splitlines()[0][:200]} |")
        if len(failed) > 50:
            lines.append(f"| … | {len(failed) - 50} more in results.csv |")
    if plots:
        lines += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots]
    lines.append("")
    text = "\n".join(lines)
    from ground.campaign.store import atomic_write_text
    atomic_write_text(out / "summary.md", text)
    return text


def _tracking_runs(records) -> list[dict]:
    """The ok runs whose degraded health changed over time (a decay rate > 0)."""
    out = []
    for r in records:
        m = r["row"].get("metrics") or {}
        rate = _num(m.get("degraded_decay_rate_max_per_s"))
        if r["row"]["status"] == "ok" and rate is not None and rate > 0:
            out.append(r)
    return out


def _discrete_parameters(camp, records) -> list[str]:
    """Varied choice/grid parameters, fewest distinct values first (the plot's colours, markers)."""
    keys = [k for k, pc in camp.file.parameters.items() if pc.dist in ("choice", "grid") and len(pc.values) > 1]
    return sorted(keys, key=lambda k: len(camp.file.parameters[k].values))


def _tracking_table(camp, records) -> list[str]:
    """summary.md: the lag after the lambda crossing and the hold attitude error of each run whose
    health changed over time, by the discrete parameters and the decay rate."""
    runs = _tracking_runs(records)
    if not runs:
        return []
    keys = _discrete_parameters(camp, records)

    def sort_key(r):
        p = r["row"].get("params") or {}
        return tuple(str(p.get(k)) if not isinstance(p.get(k), (int, float)) else p.get(k) for k in keys[:2]) + (
            r["row"]["metrics"]["degraded_decay_rate_max_per_s"],)
    out = ["", "## Tracking a changing health", "",
           "Per run whose degraded health changed over time: its largest decay rate |dφ/dt|, the largest lag "
           "max |θ̂ − φ| of the degraded wheels from the λ crossing to the end, and max |σ_BR| from the λ "
           "crossing on outside the first 300 s after each guidance switch (definitions: `ground/report.py`).", "",
           "| run | " + " | ".join(f"`{k}`" for k in keys) + " | decay rate (1/s) | lag after λ | \\|σ_BR\\| max in holds |",
           "|---|" + "---|" * len(keys) + "---|---|---|"]
    for r in sorted(runs, key=sort_key):
        p = r["row"].get("params") or {}
        m = r["row"]["metrics"]
        lag, att = m.get("degraded_max_error_after_lambda"), m.get("attitude_error_max_in_holds_after_lambda")
        out.append(f"| {r['row']['run']} | " + " | ".join(str(p.get(k)) for k in keys)
                   + f" | {m['degraded_decay_rate_max_per_s']:.3g} | "
                   + ("—" if lag is None else f"{lag:.4f}") + " | " + ("—" if att is None else f"{att:.3g}") + " |")
    return out


def _plot_lag_vs_decay_rate(plt, camp, records, save) -> None:
    """plots/lag_vs_decay_rate.png: lag after lambda and hold attitude error against the decay rate,
    one colour per value of the discrete parameter with the fewest values, one marker per value of
    the next one."""
    runs = [r for r in _tracking_runs(records)
            if _num(r["row"]["metrics"].get("degraded_max_error_after_lambda")) is not None]
    if not runs:
        return
    keys = _discrete_parameters(camp, records)
    ck = keys[0] if keys else None
    mk = keys[1] if len(keys) > 1 else None
    cvals = sorted({(r["row"].get("params") or {}).get(ck) for r in runs}, key=str) if ck else [None]
    mvals = sorted({(r["row"].get("params") or {}).get(mk) for r in runs}, key=str) if mk else [None]
    markers = "osD^v<>"
    fig, axs = plt.subplots(2, 1, figsize=(7.5, 7), sharex=True)
    for ci, cv in enumerate(cvals):
        for mi, mv in enumerate(mvals):
            sel = [r for r in runs if (ck is None or (r["row"].get("params") or {}).get(ck) == cv)
                   and (mk is None or (r["row"].get("params") or {}).get(mk) == mv)]
            if not sel:
                continue
            sel.sort(key=lambda r: r["row"]["metrics"]["degraded_decay_rate_max_per_s"])
            x = [r["row"]["metrics"]["degraded_decay_rate_max_per_s"] for r in sel]
            lab = ", ".join(f"{k.split('.')[-1]} {v}" for k, v in ((ck, cv), (mk, mv)) if k is not None)
            for ax, key in zip(axs, ("degraded_max_error_after_lambda", "attitude_error_max_in_holds_after_lambda")):
                y = [_num(r["row"]["metrics"].get(key)) for r in sel]
                y = [np.nan if v is None else max(v, 1e-12) for v in y]
                ax.plot(x, y, marker=markers[mi % len(markers)], color=f"C{ci}", ls="-" if mi == 0 else "--",
                        label=lab or None)
    axs[0].axhline(0.05, color="k", ls=":", lw=1, label="0.05")
    axs[0].set_ylabel("max |θ̂ − φ| after λ crossed")
    axs[1].set_ylabel("max |σ_BR| in holds after λ")
    axs[1].set_xlabel("decay rate |dφ/dt| (1/s)")
    from matplotlib.ticker import FuncFormatter

    def minor(x, _pos):                 # label 2 and 5 x 10^k between the decades, nothing else
        mant = x / 10.0 ** math.floor(math.log10(x)) if x > 0 else 0.0
        return f"{x:.0e}" if round(mant) in (2, 5) and abs(mant - round(mant)) < 1e-6 else ""
    for ax in axs:
        ax.set_xscale("log"); ax.set_yscale("log"); ax.grid(alpha=.3, which="both")
        ax.xaxis.set_minor_formatter(FuncFormatter(minor))
        ax.tick_params(axis="x", which="minor", labelsize=7)
    axs[0].legend(fontsize=7, ncol=2)
    axs[0].set_title(f"{camp.file.name}: tracking lag against the decay rate ({len(runs)} runs)", fontsize=10)
    save(fig, "lag_vs_decay_rate.png")


def make_plots(out: Path, camp, records) -> list[str]:
    from ground import plotting as gp
    plt = gp.pyplot()

    pdir = out / "plots"
    pdir.mkdir(exist_ok=True)
    files = []
    oks = [r for r in records if r["row"]["status"] == "ok"]

    def save(fig, name):
        files.append(f"plots/{gp.save(fig, pdir / name)}")

    # histograms
    ms = [m for m in HIST_METRICS if any(_num((r["row"].get("metrics") or {}).get(m)) is not None for r in oks)]
    if ms:
        cols = 3
        rows = int(math.ceil(len(ms) / cols))
        fig, axs = plt.subplots(rows, cols, figsize=(11, 3 * rows), squeeze=False)
        for ax, m in zip(axs.flat, ms):
            v = [x for x in (_num((r["row"].get("metrics") or {}).get(m)) for r in oks) if x is not None]
            ax.hist(v, bins=min(30, max(5, len(v) // 5)))
            none = len(oks) - len(v)
            ax.set_title(m + (f" ({none} null)" if none else ""), fontsize=9)
            ax.set_ylabel("runs"); ax.grid(alpha=.3)
        for ax in list(axs.flat)[len(ms):]:
            ax.axis("off")
        save(fig, "histograms.png")
    # success rate vs each varied parameter column
    pcols = []
    for r in records:
        for k in (r["row"].get("params") or {}):
            if k not in pcols and any(k == v or k.startswith(v + "[") or k.startswith(v + ":") for v in camp.varied):
                pcols.append(k)
    if pcols and camp.criteria and records:
        fig, axs = plt.subplots(len(pcols), 1, figsize=(7, 2.6 * len(pcols)), squeeze=False)
        for ax, pk in zip(axs[:, 0], pcols):
            xs = [(r["row"].get("params") or {}).get(pk) for r in records]
            numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs if x is not None)
            distinct = sorted(set(x for x in xs if x is not None), key=lambda v: (str(type(v)), v))
            if numeric and len(distinct) > 8:
                a = np.array([np.nan if x is None else x for x in xs], dtype=float)
                edges = np.unique(np.nanpercentile(a, np.linspace(0, 100, 9)))
                idx = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, len(edges) - 2)
                centers = 0.5 * (edges[:-1] + edges[1:])
                groups = [[i for i in range(len(xs)) if xs[i] is not None and idx[i] == b] for b in range(len(centers))]
                xlab = centers
            else:
                groups = [[i for i in range(len(xs)) if xs[i] == v] for v in distinct]
                xlab = list(range(len(distinct)))
                ax.set_xticks(xlab)
                ax.set_xticklabels([str(v) for v in distinct])
            for c in camp.criteria:
                rate, lo, hi = [], [], []
                for g in groups:
                    met = sum(1 for i in g if records[i]["row"].get("criteria", {}).get(c.name))
                    rate.append(met / len(g) if g else np.nan)
                    w = wilson(met, len(g))
                    lo.append(w[0]); hi.append(w[1])
                rate = np.array(rate)
                yerr = np.nan_to_num(np.clip([100 * (rate - np.array(lo)), 100 * (np.array(hi) - rate)], 0, None))
                ax.errorbar(xlab, 100 * rate, yerr=yerr,
                            marker="o", capsize=3, label=c.name)
            ax.set_xlabel(pk, fontsize=9); ax.set_ylabel("success (%)"); ax.set_ylim(-5, 105); ax.grid(alpha=.3)
            ax.legend(fontsize=8)
        save(fig, "success_vs_parameters.png")
    _plot_lag_vs_decay_rate(plt, camp, records, save)
    # envelopes
    tr = [r for r in oks if r.get("trace")]
    if tr:
        n_w = len(tr[0]["trace"]["theta_hat"])
        t = np.array(tr[0]["trace"]["time_s"])
        same = [r for r in tr if len(r["trace"]["time_s"]) == t.size]
        th = np.array([r["trace"]["theta_hat"] for r in same])          # runs x wheels x time
        phi = np.array([r["trace"]["phi"] for r in same])
        att = np.array([r["trace"]["attitude_error"] for r in same])
        deg = phi[:, :, -1] < 1.0 - 1e-9                                # runs x wheels
        err_deg = np.where(deg[:, :, None], np.abs(th - phi), np.nan)
        err_deg = np.nanmax(err_deg, axis=1) if deg.any() else None     # worst degraded wheel per run

        def band(ax, y, label, color=None):
            med = np.nanmedian(y, axis=0); lo = np.nanpercentile(y, 5, axis=0); hi = np.nanpercentile(y, 95, axis=0)
            l, = ax.plot(t, med, label=f"{label} median", color=color)
            ax.fill_between(t, lo, hi, alpha=0.25, color=l.get_color(), label=f"{label} 5–95 %")
        fig, axs = plt.subplots(n_w, 1, figsize=(8, 1.9 * n_w + 0.6), sharex=True, squeeze=False)
        for i in range(n_w):
            # theta_hat_i against its truth: the band over runs where wheel i is degraded and
            # over runs where it is healthy (the raw theta_hat band mixes the drawn healths)
            d_i = deg[:, i]
            if (~d_i).any():
                band(axs[i, 0], th[~d_i, i, :] - phi[~d_i, i, :], f"healthy ({int((~d_i).sum())} runs)")
            if d_i.any():
                band(axs[i, 0], th[d_i, i, :] - phi[d_i, i, :], f"degraded ({int(d_i.sum())} runs)")
            axs[i, 0].set_ylabel(f"θ̂_{i + 1} − φ_{i + 1}"); axs[i, 0].grid(alpha=.3)
            axs[i, 0].legend(fontsize=7, loc="upper right")
        axs[-1, 0].set_xlabel(gp.T_LABEL)
        fig.suptitle(f"θ̂ − φ envelope (median, 5–95 %) over {len(same)} runs", fontsize=10)
        save(fig, "envelope_theta_hat.png")
        fig, axs = plt.subplots(2 if err_deg is not None else 1, 1, figsize=(8, 6 if err_deg is not None else 3.2),
                                sharex=True, squeeze=False)
        band(axs[0, 0], np.maximum(att, 1e-12), "|σ_BR|")
        axs[0, 0].set_yscale("log"); axs[0, 0].set_ylabel("attitude error |σ_BR|"); axs[0, 0].grid(alpha=.3)
        axs[0, 0].legend(fontsize=8)
        if err_deg is not None:
            band(axs[1, 0], err_deg, "max |θ̂−φ| degraded")
            axs[1, 0].axhline(0.05, color="k", ls="--", lw=1, label="0.05")
            axs[1, 0].set_ylabel("degraded-wheel error"); axs[1, 0].grid(alpha=.3); axs[1, 0].legend(fontsize=8)
        axs[-1, 0].set_xlabel(gp.T_LABEL)
        save(fig, "envelope_attitude_error.png")
    return files
