"""The one plotting module of the ground's reports: figure creation (Agg backend, files only),
one label style (``quantity [unit]``, e.g. ``t [s]``), the run's events marked on every time
plot, and saving.

Event marks (:func:`mark_events`), each artist tagged with a ``gid`` so a test (or a user
with the figure) can find it:

============== ================================================ ==================
gid            what                                             artist
============== ================================================ ==================
``switch``     guidance switch (the mode switched to, on top)   vertical line
``lambda``     λ_min(S_YY) reaches λ̄ (the ICL term switches on) vertical line
``fault_start`` / ``fault_end``  truth health φ_i leaves / returns to 1   vertical line
``safe_mode``  the flight in safe mode                          shaded span
``wheel_outage`` a wheel unavailable                            hatched span
``eclipse``    the orbit in the Earth's shadow (no sun sensor)  grey span
============== ================================================ ==================
"""
from __future__ import annotations

from pathlib import Path

from ground.run_events import RunEvents

T_LABEL = "t [s]"
DPI = 110

# colours of the event marks (the data lines keep matplotlib's cycle)
_STYLE = {
    "switch": dict(color="0.35", ls=":", lw=1.0),
    "lambda": dict(color="tab:purple", ls="-.", lw=1.1),
    "fault_start": dict(color="tab:red", ls="--", lw=1.1),
    "fault_end": dict(color="tab:green", ls="--", lw=1.1),
    "safe_mode": dict(color="tab:orange", alpha=0.25, lw=0),
    "wheel_outage": dict(facecolor="none", edgecolor="tab:red", hatch="//", alpha=0.5, lw=0),
    "eclipse": dict(color="0.5", alpha=0.15, lw=0),
}


def pyplot():
    """matplotlib.pyplot on the Agg backend (reports write files; no display needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def label(quantity: str, unit: str | None = None) -> str:
    """The one axis-label style: ``quantity [unit]`` (no unit: the quantity alone)."""
    return f"{quantity} [{unit}]" if unit else quantity


def time_axis(ax, bottom: bool = True) -> None:
    if bottom:
        ax.set_xlabel(T_LABEL)
    ax.grid(alpha=0.3, which="both")


def mark_events(ax, ev: RunEvents | None, legend: bool = True, text: bool = True) -> list:
    """Draw the run's events on a time axis (see the module docstring); returns the artists.
    With ``legend`` each kind of mark gets one legend entry (added to the axis's legend by
    :func:`legend`)."""
    if ev is None:
        return []
    arts = []
    seen = set()

    def lab(kind, text_):
        if not legend or kind in seen:
            return "_nolegend_"
        seen.add(kind)
        return text_

    for iv in ev.eclipse:
        a = ax.axvspan(iv.start_s, iv.end_s, zorder=0, label=lab("eclipse", "eclipse"), **_STYLE["eclipse"])
        a.set_gid("eclipse")
        arts.append(a)
    for iv in ev.safe_mode:
        a = ax.axvspan(iv.start_s, iv.end_s, zorder=0, label=lab("safe_mode", "safe mode"), **_STYLE["safe_mode"])
        a.set_gid("safe_mode")
        arts.append(a)
    for iv in ev.wheel_outages:
        a = ax.axvspan(iv.start_s, iv.end_s, zorder=0, label=lab("wheel_outage", "wheel outage"),
                       **_STYLE["wheel_outage"])
        a.set_gid("wheel_outage")
        arts.append(a)
    for t_s, mode in ev.switches:
        a = ax.axvline(t_s, label=lab("switch", "guidance switch"), **_STYLE["switch"])
        a.set_gid("switch")
        arts.append(a)
        if text and mode:
            tx = ax.text(t_s, 1.0, f" {mode}", transform=ax.get_xaxis_transform(), fontsize=6, va="top",
                         ha="left", color="0.35", clip_on=True)
            tx.set_gid("switch_text")
    if ev.lambda_cross_s is not None:
        a = ax.axvline(ev.lambda_cross_s, label=lab("lambda", f"λ ≥ λ̄ ({ev.lambda_cross_s:.0f} s)"),
                       **_STYLE["lambda"])
        a.set_gid("lambda")
        arts.append(a)
    for iv in ev.faults:
        a = ax.axvline(iv.start_s, label=lab("fault_start", "fault start (truth φ < 1)"), **_STYLE["fault_start"])
        a.set_gid("fault_start")
        arts.append(a)
        if not iv.open_end:
            a = ax.axvline(iv.end_s, label=lab("fault_end", "fault end"), **_STYLE["fault_end"])
            a.set_gid("fault_end")
            arts.append(a)
    return arts


def legend(ax, **kw) -> None:
    kw.setdefault("fontsize", 7)
    kw.setdefault("loc", "best")
    ax.legend(**kw)


def save(fig, path: Path) -> str:
    """tight_layout, write the PNG, close the figure; returns the file name."""
    plt = pyplot()
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return Path(path).name


def save_all(figures: dict, out_dir: Path) -> list[str]:
    """Save every figure of ``{file name: Figure}`` into ``out_dir``; returns the names."""
    return [save(fig, Path(out_dir) / name) for name, fig in figures.items()]
