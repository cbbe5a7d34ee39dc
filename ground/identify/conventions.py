"""Logging conventions, fitted before any effect (docs/design.md §7).

A log made by another tool has its own conventions: when in a sample period a measurement is
taken, whether a speed is a sample or a mean over the period, how a row's command relates to
that row's measurement. They are not effects: a clean log is clean whatever its conventions.
So they are fitted first, on the nominal model, and reported in identification.json under
``conventions: {name: {value, evidence}}``; the model file (``conventions:``) may fix any of
them, and then it is not fitted.

Wheel level (:func:`fit_wheel`): per measured column, the read-out offset (the speed of row k
is the model's at t_k + offset; an offset of one period is a row that holds the measurement
taken a period later, i.e. a measurement that already reflects its own row's command) and
sample or period mean. The search is global, over a grid of offsets (speed: −2.5 … +1.5
periods, i.e. command shifts from −1.5 periods up to a delay of 2.5; current: relative to the
speed, −1.5 … +1.5), for both read-out kinds, each wheel on its own. The nominal model's
trajectory is computed twice (at the fitted initial speed and one rad/s above: the model is
linear in it but for the friction sign), so every read-out costs an interpolation, not a
simulation. The log's convention is the median of the wheels' (a wheel's own delay is not the
log's), and it is taken only when it lowers the summed objective by more than
``MARGIN`` + ln N. A speed offset outside −0.5 … +1.5 periods is not a convention (a command
can at most apply from its own row's time, or one period earlier, or half a period later):
such a lag is an effect (a transport delay) and is left to the selection.
"""
from __future__ import annotations

import math

import numpy as np

from ground.identify import engine
from ground.identify.wheel import Readout

MARGIN = 25.0
SCAN_ROWS = 4000            # rows the scans look at (200 s at 20 Hz: the evidence is overwhelming)
VEL_GRID = np.arange(-2.5, 1.5001, 0.1)         # periods
# periods, on the command's time axis (a lag the speed shows too is added at the scan); with
# points just after each row (a current that already reflects its own row's command is the
# current just after the command)
CUR_GRID = np.unique(np.round(np.concatenate([np.arange(-2.5, 2.0001, 0.1),
                                              np.arange(-2, 3) + 0.005]), 6))
VEL_CONVENTION_RANGE = (-0.5, 1.5)              # periods: what a convention may be


def _objective(r):
    n = r.size
    return n * math.log(max(float(r @ r) / n, 1e-300))


class _WithEffects:
    """A wheel problem with effects held at given values: only the base (the initial speed) is
    fitted (the conventions are scanned on the model as it stands)."""
    linear = False
    n_base = 1

    def __init__(self, pr, terms, values):
        self.pr, self.terms, self.values = pr, list(terms), list(values)
        self.channels, self.base_init, self.base_scale = pr.channels, pr.base_init, pr.base_scale

    def residuals(self, base, terms, values):
        return self.pr.residuals(base, self.terms + list(terms), self.values + list(values))


def _model_of(pr):
    """(terms, values) the scans use for this problem: its ``convention_model`` if set (the
    effects found so far), else the nominal model."""
    return getattr(pr, "convention_model", None) or ([], [])


def _base_fit(pr):
    terms, values = _model_of(pr)
    return engine.fit(_WithEffects(pr, terms, values) if terms else pr, [], max_iter=6)


def _trajectories(pr, base):
    """Substep trajectories of the model (nominal, or with the effects found so far) at the
    fitted initial speed and 1 rad/s above."""
    sim = pr.sim
    p = pr.params(*_model_of(pr))
    sim.run(p, base)
    v0, c0, a0 = sim.vel_sub.copy(), sim.cur_sub.copy(), sim.cur_start.copy()
    sim.run(p, base + 1.0)
    return (v0, c0, a0), (sim.vel_sub - v0, sim.cur_sub - c0, sim.cur_start - a0)


def _vel_objective(pr, X0, dX, ro):
    """Speed channel's objective at readout ``ro`` (initial speed refitted linearly), on the
    first ``SCAN_ROWS`` rows."""
    V0, _ = pr.sim.read(X0[0], X0[1], ro, X0[2], rows=SCAN_ROWS, need=(True, False))
    S, _ = pr.sim.read(dX[0], dX[1], ro, dX[2], rows=SCAN_ROWS, need=(True, False))
    r0 = pr.y_vel[: V0.size] - V0
    ss = float(S @ S)
    a = float(S @ r0) / ss if ss > 0 else 0.0
    return _objective(r0 - a * S), a


def _memo(pr, key, make):
    """A scan of ``pr`` on the nominal model, computed once per problem (a refit of the
    conventions with effects in some wheels' models scans the others again otherwise)."""
    if _model_of(pr)[0]:
        return make()
    cache = pr.__dict__.setdefault("_convention_scans", {})
    if key not in cache:
        cache[key] = make()
    return cache[key]


def _scan_wheel(pr):
    return _memo(pr, ("speed",), lambda: _scan_wheel_now(pr))


def _scan_wheel_now(pr):
    """Per wheel: the speed channel's objective for each (offset, period mean?), and a
    function of the offset for the refinement."""
    saved = pr.sim.readout
    pr.sim.readout = Readout()
    f0 = _base_fit(pr)
    X0, dX = _trajectories(pr, float(f0.base[0]))
    pr.sim.readout = saved
    T = pr.sim.period
    vel_tab = {m: np.array([_vel_objective(pr, X0, dX, Readout(g * T, m))[0] for g in VEL_GRID])
               for m in (False, True)}

    def L_of(mean, g):
        return _vel_objective(pr, X0, dX, Readout(g * T, mean))[0]
    return {"vel": vel_tab, "n": min(pr.y_vel.size, SCAN_ROWS), "L": L_of}


def golden_section(f, a, b, iters=16):
    """Minimum of a unimodal f on [a, b] (golden-section search); the one home of it in identify."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return 0.5 * (a + b)


def _refine_min(grid, L, f):
    """The minimum of f near the grid's best point (golden section over its two neighbours)."""
    j = int(np.argmin(L))
    a, b = float(grid[max(j - 1, 0)]), float(grid[min(j + 1, grid.size - 1)])
    x = golden_section(f, a, b)
    return x if f(x) <= L[j] else float(grid[j])


# the conventions a model file or a column map may state (``conventions:``), per level: the
# name identify reports -> its values (None: a number of periods); and the short names
# accepted for them (a name -> (the reported names it sets, {stated value: reported value}))
STATED = {
    "wheel": {"speed_alignment_periods": None, "current_alignment_periods": None,
              "speed_sample": ("sample", "period_mean"),
              "current_sample": ("sample", "period_mean")},
    "spacecraft": {"wheel_speed": ("inertial", "relative"), "alignment_periods": None},
}
ALIASES = {
    "wheel": {
        "alignment_periods": (("speed_alignment_periods", "current_alignment_periods"), None),
        "speed": (("speed_sample",), {"sample": "sample", "interval_mean": "period_mean",
                                      "period_mean": "period_mean"}),
        "current": (("current_sample",), {"sampled": "sample", "sample": "sample",
                                          "averaged": "period_mean", "period_mean": "period_mean"}),
    },
    "spacecraft": {},
}


def stated_conventions(doc, level: str, file, key: str) -> dict:
    """The conventions a file states (``conventions:`` under ``key``), checked and in the names
    identify reports; ConfigError naming the file and key on an unknown name or value."""
    from flightsw.configschema import ConfigError
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ConfigError(file, key, "must be a mapping of convention names to values")
    names, aliases = STATED[level], ALIASES[level]
    out = {}
    for name, value in doc.items():
        if name in aliases:
            targets, values = aliases[name]
        elif name in names:
            targets, values = (name,), None
        else:
            raise ConfigError(file, f"{key}.{name}", f"unknown convention for a {level} log; "
                              "known: " + ", ".join(sorted(set(names) | set(aliases))))
        for target in targets:
            allowed = names[target]
            if allowed is None:
                if isinstance(value, bool) or not isinstance(value, (int, float)) \
                        or not math.isfinite(value):
                    raise ConfigError(file, f"{key}.{name}",
                                      f"must be a number of periods, not {value!r}")
                out[target] = float(value)
            else:
                v = values.get(value) if values is not None else (value if value in allowed else None)
                if v is None:
                    ok = sorted(values) if values is not None else list(allowed)
                    raise ConfigError(file, f"{key}.{name}", f"{value!r}: one of " + ", ".join(ok))
                out[target] = v
    return out


def _log_objective(problems) -> float:
    """The summed objective of every wheel's model (nominal, or with the effects found) at the
    problems' current read-outs."""
    return float(sum(_base_fit(pr).objective for pr in problems))


def mark_fixed(conv: dict, fixed_by: dict, data: dict | None = None) -> None:
    """Say, in place, which conventions were stated and by what (``fixed_by``: name -> "the
    model file" / "the columns map"), and where the data contradict them (``data``: the
    objective gain the fitted conventions would have over the stated ones, and their values)."""
    for name, by in fixed_by.items():
        if name not in conv:
            continue
        ev = conv[name]["evidence"]
        ev["fixed_by"] = by
        ev["note"] = f"fixed by {by}: not fitted"
        if data is not None:
            ev["fitted_value"] = data["values"].get(name)
            ev["objective_gain_if_fitted"] = data["gain"]
            ev["contradicted_by_data"] = bool(data["contradicted"])
            if data["contradicted"]:
                ev["note"] += (f"; the data disagree: fitted, the conventions would lower the "
                               f"objective by {data['gain']:.4g} (> {data['penalty']:.4g})")


def fit_wheel(problems, fixed: dict | None = None, fixed_by: dict | None = None) -> dict:
    """Fit the read-out conventions of a wheel log (:func:`_fit_wheel`); with conventions
    stated (``fixed``), they are also fitted freely, to report (``contradicted_by_data``) a
    stated convention the data disagree with: its fit is worse by more than the margin.
    ``fixed_by``: name -> who stated it (for the evidence)."""
    fixed = dict(fixed or {})
    data = None
    if fixed:
        free = _fit_wheel(problems, {})
        L_free = _log_objective(problems)
        out = _fit_wheel(problems, fixed)
        L_fixed = _log_objective(problems)
        n_tot = sum(min(pr.y_vel.size, SCAN_ROWS) for pr in problems)
        pen = MARGIN + math.log(max(n_tot, 2))
        gain = L_fixed - L_free
        data = {"values": {k: v["value"] for k, v in free.items()}, "gain": float(gain),
                "penalty": float(pen), "contradicted": gain > pen}
    else:
        out = _fit_wheel(problems, fixed)
    mark_fixed(out, fixed_by or {k: "the model file" for k in fixed}, data)
    return out


def _fit_wheel(problems, fixed: dict | None = None) -> dict:
    """Fit the read-out conventions of a wheel log (see the module docstring); sets each
    problem's readout and returns ``{name: {value, evidence}}``. ``fixed``: conventions the
    model file or the column map states (names as returned), not fitted.

    The log's offset of a column is the minimum of the objective summed over the wheels (each
    wheel's n ln RSS: a wheel the nominal model fits well has a deep, sharp minimum, one with
    a large unmodelled effect a shallow one, so the clean wheels decide)."""
    fixed = dict(fixed or {})
    T = problems[0].sim.period
    scans = [_scan_wheel(pr) for pr in problems]
    n_tot = sum(s["n"] for s in scans)
    pen = MARGIN + math.log(max(n_tot, 2))
    out = {}

    # a wheel whose own best speed offset lies outside what a convention can be carries a lag
    # of its own (a delay, a filter): it does not vote on the log's convention
    lo, hi = VEL_CONVENTION_RANGE
    own = [min((_refine_min(VEL_GRID, s["vel"][m], lambda x, s=s, m=m: s["L"](m, x))
                for m in (False, True)), key=lambda g, s=s: min(s["L"](False, g), s["L"](True, g)))
           for s in scans]
    voters = [s for s, g in zip(scans, own) if lo <= g <= hi] or scans

    def total(mean, g, among=None):
        return sum(s["L"](mean, g) for s in (voters if among is None else among))

    def best(mean):
        curve = sum(s["vel"][mean] for s in voters)
        g = _refine_min(VEL_GRID, curve, lambda x: total(mean, x))
        return g, total(mean, g)
    L_def = total(False, 0.0)
    kinds = [fixed["speed_sample"] == "period_mean"] if "speed_sample" in fixed else [False, True]
    cands = sorted((L, m, g) for m in kinds for g, L in [best(m)])
    L_seen, mean_seen, g_seen = cands[0]
    if "speed_alignment_periods" in fixed:
        g_seen = float(fixed["speed_alignment_periods"])
        L_seen = total(mean_seen, g_seen)
    inside = VEL_CONVENTION_RANGE[0] <= g_seen <= VEL_CONVENTION_RANGE[1]
    gain_v = L_def - L_seen
    stated = "speed_alignment_periods" in fixed or "speed_sample" in fixed
    used_v = stated or (gain_v > pen and inside)
    g_v, mean_v = (g_seen, mean_seen) if used_v else (0.0, False)
    why = ""
    if not inside and "speed_alignment_periods" not in fixed:
        why = (f"; the speed sees the command {g_seen:.3g} periods late, outside what a logging "
               f"convention can be ({VEL_CONVENTION_RANGE[0]} … {VEL_CONVENTION_RANGE[1]}): "
               "a lag that long is left to the effects (a transport delay)")
    out["speed_alignment_periods"] = {
        "value": float(g_v),
        "evidence": {"best_periods": float(g_seen), "objective_gain": float(gain_v),
                     "fixed_by_model": "speed_alignment_periods" in fixed,
                     "meaning": "the speed of row k is the model's at t_k + value·period (1: "
                                "the row holds the measurement taken a period later, which "
                                "already reflects the row's command)" + why}}
    out["speed_sample"] = {
        "value": "period_mean" if mean_v else "sample",
        "evidence": {"objective_sample": float(total(False, g_v)),
                     "objective_period_mean": float(total(True, g_v)),
                     "fixed_by_model": "speed_sample" in fixed}}

    # the current: its own offset on the same time axis (the command's), scanned at the speed
    # readout the log shows; where the speed's lag is left to the effects, the current's
    # convention is its offset from that lag (the effect will move both columns)
    cur_all = [_scan_current(pr, g_seen * T, mean_seen) for pr in problems]
    # (the wheels whose own speed offset is the log's: one with a lag of its own would pull
    # the current's convention to its lag)
    cur = [c for c, g in zip(cur_all, own) if abs(g - g_seen) <= 0.25] or cur_all

    def ctotal(mean, g):
        return sum(f(mean, g) for _, f in cur)

    def cbest(mean):
        curve = sum(tab[mean] for tab, _ in cur)
        g = _refine_min(CUR_GRID, curve, lambda x: ctotal(mean, x))
        return g, ctotal(mean, g)
    lag = 0.0 if used_v else g_seen       # what the effects will carry (if the current shares it)
    ckinds = [fixed["current_sample"] == "period_mean"] if "current_sample" in fixed else [False, True]
    cc = sorted((L, m, g) for m in ckinds for g, L in [cbest(m)])
    Lc, mean_c, g_c = cc[0]
    # a lag the current shows too is a command-side one (a transport delay: both columns move);
    # a current that sits where a convention can be while the speed lags has a speed-side lag
    # (a filter on the speed): then the current's offset is its own
    if VEL_CONVENTION_RANGE[0] <= g_c <= VEL_CONVENTION_RANGE[1]:
        lag = 0.0
    if "current_alignment_periods" in fixed:
        g_c = float(fixed["current_alignment_periods"]) + lag
        Lc = ctotal(mean_c, g_c)
    # the default: the current taken where the speed is taken (both columns in the same row)
    Ld = ctotal(False, g_v)
    gain_c = Ld - Lc
    used_c = ("current_alignment_periods" in fixed or "current_sample" in fixed) or gain_c > pen
    cur_abs = (g_c - lag) if used_c else g_v
    if not used_c:
        mean_c = False
    out["current_alignment_periods"] = {
        "value": float(cur_abs),
        "evidence": {"best_periods": float(g_c), "objective_gain": float(gain_c),
                     "fixed_by_model": "current_alignment_periods" in fixed,
                     "meaning": "the current of row k is the model's at t_k + value·period "
                                "(left-continuous: 0 is the current just before the row's "
                                "command, a small positive value the current just after it)"}}
    out["current_sample"] = {
        "value": "period_mean" if mean_c else "sample",
        "evidence": {"fixed_by_model": "current_sample" in fixed}}
    for pr in problems:
        pr.sim.readout = Readout(g_v * T, mean_v, cur_abs * T, mean_c)
    return out


def _scan_current(pr, vel_off_s, vel_mean):
    return _memo(pr, ("current", float(vel_off_s), bool(vel_mean)),
                 lambda: _scan_current_now(pr, vel_off_s, vel_mean))


def _scan_current_now(pr, vel_off_s, vel_mean):
    """The current channel's objective per (offset in periods, period mean?) at the given speed
    readout (the initial speed fitted on the speed), as a table over ``CUR_GRID`` and a
    function."""
    saved = pr.sim.readout
    pr.sim.readout = Readout(vel_off_s, vel_mean)
    f0 = _base_fit(pr)
    X0, dX = _trajectories(pr, float(f0.base[0]))
    pr.sim.readout = saved
    T = pr.sim.period
    a = _vel_objective(pr, X0, dX, Readout(vel_off_s, vel_mean))[1]

    def L_of(mean, g):
        ro = Readout(vel_off_s, vel_mean, g * T, mean)
        _, C0 = pr.sim.read(X0[0], X0[1], ro, X0[2], rows=SCAN_ROWS, need=(False, True))
        _, Sc = pr.sim.read(dX[0], dX[1], ro, dX[2], rows=SCAN_ROWS, need=(False, True))
        return _objective(pr.y_cur[: C0.size] - (C0 + a * Sc))
    tab = {m: np.array([L_of(m, g) for g in CUR_GRID]) for m in (False, True)}
    return tab, L_of


def alignment_record(conv: dict, period: float) -> dict:
    """The older ``alignment`` record (a command shift common to the log), from the speed's
    read-out offset: a read-out offset of +x periods is a command shift of −x periods."""
    g = conv["speed_alignment_periods"]["value"]
    return {"shift_s": -g * period, "shift_periods": -g, "used": g != 0.0,
            "objective_gain": conv["speed_alignment_periods"]["evidence"]["objective_gain"],
            "meaning": "the command of row k acts from t_k + shift_s as the speed column sees it "
                       "(0: a row's measurement reflects the previous row's command; -1 period: "
                       "it already reflects its own row's command); see conventions"}


def fit_spacecraft(make_problem, split, fixed: dict | None = None, fixed_by: dict | None = None,
                   shift_s: float = 0.0):
    """Spacecraft level: is the logged wheel speed inertial (the paper's Ω) or relative to the
    body (most simulators and tachometers: then the wheel's own equation is
    J_s (ĝᵢᵀω̇ + Ω̇ᵢ) = uᵢ − fᵢ and the body's momentum J ω + Σ J_s ĝᵢ (ĝᵢᵀω + Ωᵢ))? Both
    readings of the log are fitted on the nominal model (the fitting windows only); relative is
    taken when it lowers the objective (with the library's spacecraft-wide terms fitted in
    both) by more than ``MARGIN`` + ln N (left out, ĝᵢᵀω̇ is
    fitted as a friction or an inertia error on clean data). ``make_problem(wheel_speed)``
    builds the problem; returns (problem, conventions). ``shift_s``: the u columns' alignment
    both readings are fitted at (a log whose rows already reflect their own command is
    misaligned at 0 by far more than ĝᵢᵀω̇: the reading is decided again at its alignment)."""
    fixed = dict(fixed or {})
    probs, L = {}, {}
    # (both readings even when one is stated: a stated one the data disagree with is reported)
    kinds = ["inertial", "relative"]
    for ws in kinds:
        pr = make_problem(ws)
        train, hold = split(pr.T.shape[0])
        pr.set_train(train if hold.size else None)
        if shift_s:
            pr.set_alignment(shift_s)
        probs[ws] = pr
        # with the library's spacecraft-wide terms fitted (friction of every wheel, a constant
        # torque, the gravity gradient): a large unmodelled effect must not decide the reading
        others = [t for t in pr.candidates() if t.wheel is None and t.effect != "inertia_error"]
        L[ws] = engine.fit(pr, others).objective
    n = probs["inertial"].b.size + probs["inertial"].bw.size
    gain = L["inertial"] - L["relative"]
    fitted = "relative" if gain > MARGIN + math.log(n) else "inertial"
    choice = fixed.get("wheel_speed", fitted)
    conv = {"wheel_speed": {
        "value": choice,
        "evidence": {"objective_inertial": L.get("inertial"), "objective_relative": L.get("relative"),
                     "objective_gain_relative": float(gain), "fixed_by_model": "wheel_speed" in fixed,
                     "at_alignment_s": float(shift_s),
                     "meaning": "relative: the logged Ωᵢ is the wheel's speed relative to the body "
                                "(its absolute spin is ĝᵢᵀω + Ωᵢ); inertial: Ωᵢ is the absolute spin"}}}
    if "wheel_speed" in fixed:
        worse = L[choice] - L[fitted]
        mark_fixed(conv, {"wheel_speed": (fixed_by or {}).get("wheel_speed", "the model file")},
                   {"values": {"wheel_speed": fitted}, "gain": float(worse),
                    "penalty": float(MARGIN + math.log(n)),
                    "contradicted": worse > MARGIN + math.log(n)})
    return probs[choice], conv


def wheel_speed_with_effects(make_problem, split, prob, conv: dict, terms, shift_s: float,
                             bic_threshold: float, absorbed: bool = False):
    """The wheel-speed reading decided again with the effects the selection chose in the model
    (an unmodelled effect one wheel carries, a viscous friction on wheel 4 of 1e-6 N·m·s/rad,
    fills the residual of both readings and hides the ĝᵢᵀω̇ term: gain 0.7 where it is 220
    with the effect in). Returns (problem, conventions, changed); the other reading's problem
    is returned when it is better by more than ``MARGIN`` + ln N with the same terms, prepared
    as the first was (alignment; a below-resolution inertia absorbed if ``absorbed``, its
    record ``problem.below_resolution``; θ_ref the first's)."""
    other = "inertial" if prob.wheel_speed == "relative" else "relative"
    pr = make_problem(other)
    train, hold = split(pr.T.shape[0])
    pr.set_train(train if hold.size else None)
    pr.set_alignment(shift_s)
    # (a below-resolution inertia absorbed in the other reading only where the first has one)
    pr.below_resolution = pr.absorb_unresolved_inertia(bic_threshold) if absorbed else None
    pr.theta_ref = np.array(prob.theta_ref, dtype=float)
    keys = {t.key for t in terms}
    mine = [t for t in pr.candidates() if t.key in keys]
    if len(mine) != len(keys):
        return prob, conv, False        # a term the other reading does not offer: keep it
    L_here = engine.fit(prob, list(terms)).objective
    L_other = engine.fit(pr, mine).objective
    n = prob.b.size + prob.bw.size
    gain = L_here - L_other
    ev = conv["wheel_speed"]["evidence"]
    ev["with_effects"] = {"terms": sorted(t.label for t in terms),
                          "objective_gain_" + other: float(gain)}
    if gain <= MARGIN + math.log(n):
        return prob, conv, False
    conv["wheel_speed"]["value"] = other
    ev["with_effects"]["changed_from"] = prob.wheel_speed
    return pr, conv, True
