"""`groundsim identify LOG.csv --model MODEL.yaml --out DIR`.

Reads the model (wheel- or spacecraft-level, see :mod:`ground.identify.model`) and the log,
predicts the log with the model, runs the selection engine (:mod:`ground.identify.engine`)
and writes DIR/identification.json, DIR/model.yaml (the input model with the found effects
added), plots and DIR/report.md. Bad input: a message naming the file, line or key on
stderr, exit 2, nothing written. Nothing missing: exit 0 with an empty effects list.

Before the selection, the log's conventions are fitted (:mod:`ground.identify.conventions`:
wheel level, when in a period each measured column is taken and whether it is a sample or a
period mean; spacecraft level, whether the wheel speed is relative to the body; the alignment
of the command against the body rates) and reported under ``conventions`` and ``alignment``.
A wheel whose residual stays structured may get a *discovered* term (``"discovered": true``)
when its ``unexplained`` signature asks for one the wheel model can take.

Honest before/after: the fit and the selection use only part of the log; ``error_before`` /
``error_after`` are measured on the rest (``held_out`` says which part). Wheel level: the last
quarter of the log is held out (the model is simulated from the start through it); the
selection runs on the first ``--screen-samples`` samples of each wheel (default 8000, 400 s at
20 Hz: plenty for the BIC decisions and far cheaper, since every candidate is a full
output-error simulation) and the chosen effects are refitted on the first three quarters. A
log whose first three quarters exceed ``LONG_LOG_FIT_ROWS`` rows is refitted on its first
``LONG_LOG_FIT_ROWS`` rows and judged on the third as many after them (``held_out`` says so).
Spacecraft level: every fourth block of 50 windows is held out.

Also in identification.json: ``noise`` (per channel: RMS, noise floor, RMS over floor,
whiteness statistic with its null, consistent_with_noise, before and after), ``unexplained``
(what a structured residual follows when no effect of the library explains it; empty when the
residual is consistent with noise), each effect's ``explains_all``; spacecraft level:
``health``, ``health_uncertainty`` (1σ, scaled by the residual's RMS over its floor when above
one), ``health_reliable`` (false while a structured residual remains), ``imbalance_sampling`` (per
wheel: the largest rotor phase step |Ω|·dt of the log, the share of intervals below π, and
whether a wheel imbalance is identifiable at this sample rate).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from flightsw.configschema import ConfigError
from ground.identify import conventions, engine, report
from ground.identify.logs import LogError, read_spacecraft_log, read_wheel_log
from ground.identify.model import check_wheel_numbers, dump_yaml, load_model, model_with_effects


HOLDOUT_FRACTION = 0.25
# a wheel log whose fit part would be longer than this many rows (2.8 h at 20 Hz) is fitted on
# its first LONG_LOG_FIT_ROWS rows and judged on the third as many after them: the models'
# memory and the fits' time stay those of a log of that length (docs/guide/identification.md)
LONG_LOG_FIT_ROWS = 200_000
# an alignment is a convention of the whole log: its evidence is overwhelming when it is real
# (an objective gain of 10^3..10^4 on our logs); a margin keeps an unmodelled effect from
# being taken for one
ALIGN_MARGIN = 15.0
DIAGNOSE_SAMPLES = 16000
# the conventions are refitted with the effects found at most this many times; a read-out
# that moved by more than this share of a period makes the selection run again
CONVENTION_REFITS = 2
CONVENTION_MOVED = 0.05
# a discovered effect explains its residual when the held-out error after it is within this
# multiple of the floor
DISCOVERED_FLOOR_MAX = 1.3


def _split(n: int) -> int:
    """Number of leading samples the fit and the selection may use (the rest is held out)."""
    n_fit = int(round(n * (1.0 - HOLDOUT_FRACTION)))
    return n_fit if n_fit >= 10 and n - n_fit >= 5 else n


def _held_out(t, n_fit, n_log=None) -> dict:
    """``t``: the times of the rows used (a long log: its first rows, see LONG_LOG_FIT_ROWS);
    ``n_log``: the log's rows."""
    n = t.size
    n_log = n if n_log is None else n_log
    if n_fit >= n:
        return {"from_s": None, "to_s": None, "fraction": 0.0,
                "note": "log too short to hold a part out: errors are on the fitted data"}
    out = {"from_s": float(t[n_fit]), "to_s": float(t[-1]),
           "fraction": float((n - n_fit) / n_log),
           "note": f"error_before / error_after are measured on t >= {float(t[n_fit]):.6g} s, "
                   "which the alignment fit, the selection and the parameter fit did not see"}
    if n < n_log:
        out["note"] = (f"a long log ({n_log} rows): the parameters are fitted on its first "
                       f"{n_fit} rows and error_before / error_after measured on the "
                       f"{n - n_fit} after them ({float(t[n_fit]):.6g} … {float(t[-1]):.6g} s), "
                       "which the alignment fit, the selection and the parameter fit did not see; "
                       "the later rows are read and checked, not fitted")
    return out


HOLDOUT_BLOCK_WINDOWS = 50


def _interleaved_split(nw: int):
    """Spacecraft level: every fourth block of ``HOLDOUT_BLOCK_WINDOWS`` windows is held out
    (interleaved, so that the fit sees every kind of manoeuvre the log has: a wheel that
    reverses only near the end of the log is still seen reversing)."""
    idx = np.arange(nw)
    held = (idx // HOLDOUT_BLOCK_WINDOWS) % 4 == 3
    if held.sum() < 5 or (~held).sum() < 10:
        return idx, np.zeros(0, dtype=int)
    return idx[~held], idx[held]


def _held_out_blocks(t_mid, T, hold) -> dict:
    if isinstance(hold, slice):
        return {"blocks_s": [], "fraction": 0.0,
                "note": "log too short to hold a part out: errors are on the fitted data"}
    blocks, start = [], None
    for k, i in enumerate(hold):
        if start is None:
            start = i
        if k + 1 == hold.size or hold[k + 1] != i + 1:
            blocks.append([float(t_mid[start] - T[start] / 2), float(t_mid[i] + T[i] / 2)])
            start = None
    return {"blocks_s": blocks, "fraction": float(hold.size / t_mid.size),
            "note": "error_before / error_after are measured on these time blocks (every fourth "
                    f"block of {HOLDOUT_BLOCK_WINDOWS} windows), which the alignment fit, the "
                    "selection and the parameter fit did not see"}


def _wheel_level(model, log_path, screen_samples, opts, columns=None):
    from ground.identify import diagnose
    from ground.identify.wheel import WheelProblem
    cfg = model.config
    log = read_wheel_log(log_path, cfg.command_mode, columns)
    check_wheel_numbers(model, log.n_wheels)
    n = log.t_s.size
    n_fit, n_use = _split(n), None
    if n_fit > LONG_LOG_FIT_ROWS:
        # a long log: the fit part is its first LONG_LOG_FIT_ROWS rows and the held-out part
        # the third as many after them (a model of the output-error fit holds up to 25
        # floats a row: on all of a day's log it would hold several times the log)
        n_fit, n_use = LONG_LOG_FIT_ROWS, LONG_LOG_FIT_ROWS + LONG_LOG_FIT_ROWS // 3
    dt = float(np.median(np.diff(log.t_s)))
    n_screen = min(screen_samples, n_fit)
    screens = [WheelProblem(log, w, cfg, list(cfg.effects), n_max=n_screen)
               for w in range(1, log.n_wheels + 1)]
    # the logging conventions first, on the nominal model (an effect a convention explains
    # is not an effect)
    fixed, fixed_by = _stated(model, columns, "wheel")
    conv = _fit_conventions(screens, fixed, fixed_by)
    sels = [_select_wheel(screen, opts, dt) for screen in screens]
    conv = _refit_conventions(screens, sels, conv, fixed, fixed_by, opts, dt)
    readout = screens[0].sim.readout
    alignment = conventions.alignment_record(conv, dt)
    effects, plots, tried, unexplained, noise_out = [], [], {}, [], {}
    before = {"velocity_rad_s": [], "current_A": []}
    after = {"velocity_rad_s": [], "current_A": []}
    stops = []
    hold = slice(n_fit, None) if n_fit < n else slice(None)
    for w in range(1, log.n_wheels + 1):
        screen, sel = screens[w - 1], sels[w - 1]
        lat = screen._lattice()
        # the rows' own samples (the default readout) need no substep trajectories: the
        # models of the whole log keep none (5 floats a row instead of 25)
        keep = not readout.default
        train = WheelProblem(log, w, cfg, list(cfg.effects), n_max=n_fit, lattice=lat,
                             keep_substeps=keep)
        train.sim.readout = readout
        base_fit = engine.fit(train, [])
        final = engine.fit(train, sel.final.terms, sel.final.values, sel.final.base) \
            if sel.final.terms else base_fit
        stops.append(f"wheel {w}: {sel.stop_reason}")
        tried[str(w)] = sel.last_tried
        js = train.judge(final)
        noise_out[str(w)] = {"before": train.judge(base_fit), "after": js}
        # what the residual left on the fitted part follows
        structured = {j["channel"]: not j["consistent_with_noise"] for j in js}
        # (on the first DIAGNOSE_SAMPLES of the fitted part: plenty to name a signature)
        nd = slice(0, min(DIAGNOSE_SAMPLES, n_fit))
        groups = train.diagnostic_groups(nd)
        ent = []
        for ch, r, j in zip(train.channels, final.residuals, js):
            ent += diagnose.diagnose(ch, r[nd], j["noise_floor"], groups, structured[ch], dt)
        rv = final.residuals[0][nd]
        sig_rate = math.sqrt(2.0) * js[0]["noise_floor"] / dt
        rate = np.concatenate([[0.0], np.diff(rv) / np.diff(train.t[nd])])
        ent += diagnose.diagnose("velocity_rate_rad_s2", rate, sig_rate, groups, False, dt)
        for e in ent:
            e["wheel"] = w
        unexplained += ent
        # held-out errors: the log simulated from its start with the train-fitted parameters
        # (the model of the fitted part goes first: a long log's two models are not held at once)
        del train
        full = WheelProblem(log, w, cfg, list(cfg.effects), n_max=n_use, lattice=lat,
                            keep_substeps=keep)
        full.sim.readout = readout
        res_b = [r[hold] for r in full.residuals(base_fit.base, [], [])]
        res_a = [r[hold] for r in full.residuals(final.base, final.terms, final.values)]
        rms_b = [float(np.sqrt(np.mean(r * r))) for r in res_b]
        rms_a = [float(np.sqrt(np.mean(r * r))) for r in res_a]
        for ch, b, a in zip(full.channels, rms_b, rms_a):
            before[ch].append(b)
            after[ch].append(a)
        for step in sel.steps:
            j = final.terms.index(step.term)
            full_step = engine.Step(step.term, final, step.delta_bic, step.z, step.gain)
            full_step.fit = engine.Fit(final.terms[: j + 1], final.base, final.values[: j + 1],
                                       final.base_cov, final.cov[: j + 1], final.residuals,
                                       final.rss, final.n, final.objective, final.k)
            rec = report.effect_record(full_step, full)
            rec["evidence"]["rms_before"] = dict(zip(full.channels, rms_b))
            rec["evidence"]["rms_after"] = dict(zip(full.channels, rms_a))
            rec["evidence"]["rms_after_over_floor"] = {j_["channel"]: j_["rms_over_floor"]
                                                       for j_ in js}
            rec["explains_all"] = not ent
            if ent:
                rec["remainder"] = "a structured residual remains on this wheel: see unexplained"
            floors = {j_["channel"]: j_["noise_floor"] for j_ in js}
            rec["evidence"]["held_out_after_over_floor"] = max(
                a / floors[ch] for ch, a in zip(full.channels, rms_a))
            if getattr(step.term, "discovered", False):
                _describe_discovered(rec, cfg, step.term)
                left = rec["evidence"]["held_out_after_over_floor"]
                if left > DISCOVERED_FLOOR_MAX:
                    # modelled in part: the entry that asked for it stays, saying what is left
                    rec["explains_all"] = False
                    ch_left = full.channels[int(np.argmax(
                        np.array(rms_a) / np.array([floors[c] for c in full.channels])))]
                    unexplained.append({
                        "signature": rec["signature"], "wheel": w, "channel": ch_left,
                        "rms": floors[ch_left] * math.sqrt(max(left * left - 1.0, 0.0)),
                        "evidence": {"signal": "discovered_in_part", "modelled_as": rec["name"],
                                     "held_out_after_over_floor": left,
                                     "note": f"modelled as {rec['name']}, the held-out residual "
                                             f"is still {left:.3g}× its floor "
                                             f"(> {DISCOVERED_FLOOR_MAX}): not all of it"}})
            effects.append(rec)
            plots.append(_wheel_plot(full, step.term, base_fit, final, rms_b, rms_a, w))
        # this wheel's models of the whole log go before the next wheel's are built
        del full, base_fit, final, res_b, res_a, sel

    def overall(d):
        return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in d.items()}
    result = {"level": "wheel", "effects": effects, "unexplained": unexplained,
              "conventions": conv, "conventions_contradicted": _contradicted(conv),
              "alignment": alignment, "held_out": _held_out(log.t_s[:n_use], n_fit, n),
              "noise": noise_out,
              "error_before": {"overall": overall(before), "per_wheel": before},
              "error_after": {"overall": overall(after), "per_wheel": after},
              "stop_reason": "; ".join(stops), "candidates_last_round": tried}
    return result, plots


def _select_wheel(screen, opts, dt):
    """The selection on one wheel's screening problem, with the discovered terms its residual
    asks for offered beside the library (and the selection run again: the library's terms
    compete with them)."""
    screen._cands = None
    sel = engine.select(screen, **opts)
    disc = _discovery_candidates(screen, sel, dt)
    if disc:
        screen._cands = list(screen.candidates()) + disc
        sel = engine.select(screen, **opts)
    return sel


def _same_readout(a, b, period) -> bool:
    tol = CONVENTION_MOVED * period
    return (a.vel_mean == b.vel_mean and a.cur_mean == b.cur_mean
            and abs(a.vel_offset_s - b.vel_offset_s) <= tol
            and abs(a.cur_offset_s - b.cur_offset_s) <= tol)


def _contradicted(conv) -> list[str]:
    """The stated conventions the data disagree with (their fit is worse by more than the
    margin): reported, never silently accepted."""
    return [k for k, v in conv.items() if v["evidence"].get("contradicted_by_data")]


def _stated(model, columns, level):
    """The conventions the model file and the column map state (the map's win where both
    do): ({name: value}, {name: who stated it})."""
    fixed = conventions.stated_conventions(dict(model.config.conventions) or None, level,
                                           model.path, f"{'wheel.' if level == 'wheel' else ''}conventions")
    by = {k: "the model file" for k in fixed}
    if columns is not None and columns.conventions:
        fixed.update(columns.conventions)
        by.update({k: "the columns map" for k in columns.conventions})
    return fixed, by


def _refit_conventions(screens, sels, conv, fixed, fixed_by, opts, dt):
    """The conventions again, on the model with the effects each wheel's selection found (a
    large effect, e.g. a deadband, misleads the scan on the nominal model, and a wrong read-out
    is then fitted as a delay and a filter). Where the read-out moved, every wheel is selected
    again at the new one (in place in ``sels``); at most ``CONVENTION_REFITS`` times."""
    history = []
    if set(conventions.STATED["wheel"]) <= set(fixed):
        return conv                   # every convention stated: nothing to refit
    first = conv
    for _ in range(CONVENTION_REFITS):
        if not any(t.effect not in pr.convention_like for pr, s in zip(screens, sels)
                   for t in s.final.terms):
            break
        old = screens[0].sim.readout
        for pr, s in zip(screens, sels):
            # (not the effects a read-out convention can mimic: a delay, a filter; fitted at a
            # wrong read-out they stand in for it, and would hold it there)
            keep = [i for i, t in enumerate(s.final.terms) if t.effect not in pr.convention_like]
            pr.convention_model = ([s.final.terms[i] for i in keep], [s.final.values[i] for i in keep])
        try:
            new_conv = _fit_conventions(screens, fixed, fixed_by)
        finally:
            for pr in screens:
                pr.convention_model = None
        labels = [t.label for pr, s in zip(screens, sels) for t in s.final.terms
                  if t.effect not in pr.convention_like]
        history.append({"with_effects": labels,
                        "speed_alignment_periods": new_conv["speed_alignment_periods"]["value"],
                        "current_alignment_periods": new_conv["current_alignment_periods"]["value"],
                        "speed_sample": new_conv["speed_sample"]["value"],
                        "current_sample": new_conv["current_sample"]["value"]})
        if _same_readout(old, screens[0].sim.readout, dt):
            for pr in screens:
                pr.sim.readout = old
            break
        conv = new_conv
        sels[:] = [_select_wheel(screen, opts, dt) for screen in screens]
    for name in fixed:
        # (whether the data disagree with a stated convention is judged on the nominal model:
        # effects fitted at a wrong read-out would stand in for it)
        if name in conv:
            conv[name] = first[name]
    for v in conv.values():
        v["evidence"]["refits"] = history
    return conv


def _fit_conventions(screens, fixed, fixed_by):
    """The wheel conventions, scanned on the open-loop model (the selection's fits shoot)."""
    for pr in screens:
        pr.set_shooting(False)
    try:
        return conventions.fit_wheel(screens, fixed, fixed_by)
    finally:
        for pr in screens:
            pr.set_shooting(True)


def _wheel_plot(full, term, base_fit, final, rms_b, rms_a, w):
    """The plot job of one found effect: the residual of the channel it improved most,
    before and after, against time and against its regressor (thinned: report.thinned)."""
    ratio = np.array(rms_a) / np.maximum(np.array(rms_b), 1e-300)
    c = int(np.argmin(ratio))
    xl, x = full.regressor(term, final.base, final.terms, final.values)
    rb_full = full.residuals(base_fit.base, [], [])[c]
    ra_full = full.residuals(final.base, final.terms, final.values)[c]
    return (f"residual_{term.effect}_wheel{w}.png",
            (f"{term.label}: {full.channels[c]} residual", *report.thinned(full.t, rb_full, ra_full),
             xl, *report.thinned(x), full.channels[c]))


def _discovery_candidates(screen, sel, dt) -> list:
    """The discovered terms a wheel's structured residual asks for (its ``unexplained``
    signals on the screening fit), or []."""
    from ground.identify import diagnose
    js = screen.judge(sel.final)
    if all(j["consistent_with_noise"] for j in js):
        return []
    groups = screen.diagnostic_groups()
    signals = {}
    # the residual of the nominal model and of the selection's, each channel, and the speed
    # residual's rate (a torque error shows there as itself, not integrated)
    for f in (sel.baseline, sel.final):
        for ch, r, j in zip(screen.channels, f.residuals, screen.judge(f)):
            if j["consistent_with_noise"]:
                continue
            for e in diagnose.diagnose(ch, r, j["noise_floor"], groups, True, dt):
                signals.setdefault(f"{ch}:{e['evidence']['signal']}", e["signature"])
            if ch == "velocity_rad_s":
                rate = np.concatenate([[0.0], np.diff(r) / np.diff(screen.t)])
                sig = math.sqrt(2.0) * j["noise_floor"] / dt
                for e in diagnose.diagnose("velocity_rate_rad_s2", rate, sig, groups, False, dt):
                    signals.setdefault(f"velocity_rate_rad_s2:{e['evidence']['signal']}",
                                       e["signature"])
    return screen.discovered_candidates(signals)


def _describe_discovered(rec, cfg, step_term) -> None:
    """Physical parameters and units of a discovered wheel term (in place)."""
    rec["discovered"] = True
    p = rec["parameters"]
    rec["signature"] = getattr(step_term, "signature", "")
    if rec["name"] == "discovered_torque_current_speed":
        beta = float(p["coefficient_Nm_per_A_rad_s"])
        kt = float(cfg.torque_constant_Nm_per_A)
        rec["form"] = "motor torque K_t·I + β·I·|Ω| = K_t·I·(1 − |Ω|/speed_rad_s)"
        p["speed_rad_s"] = -kt / beta if beta != 0 else float("inf")
        rec["meaning"] = ("the torque per ampere changes with speed (a back-EMF-like droop when "
                          "speed_rad_s > 0)")
        rec["units"] = {"coefficient_Nm_per_A_rad_s": "N·m/(A·rad/s)", "speed_rad_s": "rad/s"}
    elif rec["name"] == "discovered_current_offset":
        rec["form"] = "reported current = I + offset_A (the drive's torque follows I)"
        rec["meaning"] = "a current-sensor offset"
        rec["units"] = {"offset_A": "A"}
    elif rec["name"] == "discovered_quadratic_drag":
        rec["form"] = "drag torque coefficient·Ω·|Ω|"
        rec["meaning"] = "a drag growing with the square of the speed (aerodynamic-like)"
        rec["units"] = {"coefficient_Nm_s2_per_rad2": "N·m·s²/rad²"}


def _sc_alignment(prob, dt, bic_threshold, terms=(), fixed_periods=None, fixed_by=None) -> dict:
    """Signed sub-period shift of the u columns against ω, scanned over ±1 period and refined
    (golden section); kept only when it lowers the objective by more than the margin.
    ``fixed_periods``: the shift a model file or column map states (``alignment_periods``):
    used as it is, the scan only saying whether the data disagree."""
    terms = list(terms)

    def L_of(x):
        prob.set_alignment(x)
        return engine.fit(prob, terms).objective
    grid = np.linspace(-1.0, 1.0, 9) * dt
    Ls = np.array([L_of(x) for x in grid])
    j = int(np.argmin(Ls))
    s_best = conventions.golden_section(L_of, float(grid[max(j - 1, 0)]), float(grid[min(j + 1, grid.size - 1)]),
                                        iters=14)
    L_best = L_of(s_best)
    if L_best > Ls[j]:
        s_best, L_best = float(grid[j]), float(Ls[j])
    gain = L_of(0.0) - L_best
    margin = ALIGN_MARGIN + bic_threshold + math.log(prob.b.size)
    used = gain > margin
    shift = s_best if used else 0.0
    rec = {}
    if fixed_periods is not None:
        shift, used = float(fixed_periods) * dt, True
        worse = L_of(shift) - L_best
        rec = {"fixed_by": fixed_by or "the model file", "fitted_shift_s": float(s_best),
               "objective_gain_if_fitted": float(worse), "contradicted_by_data": bool(worse > margin),
               "note": f"fixed by {fixed_by or 'the model file'}: not fitted"
                       + (f"; the data disagree: fitted, the objective would be lower by {worse:.4g}"
                          if worse > margin else "")}
    prob.set_alignment(shift)
    return {"shift_s": float(shift), "shift_periods": float(shift / dt), "best_s": float(s_best),
            "objective_gain": float(gain), "used": bool(used), **rec,
            "meaning": "the u of row k acts over [t_k + shift_s, t_{k+1} + shift_s) (0: from its "
                       "row on; -1 period: the row's state already reflects it)"}


def _group_records(step, prob, z_min) -> list[dict]:
    """A group term (one friction kind in every wheel) as one record per wheel whose value is
    significant (|z| > z_min) and physical (> 0)."""
    t = step.term
    v, cov = step.fit.values[-1], step.fit.cov[-1]
    key = "torque_Nm" if t.effect == "coulomb_friction" else "coefficient_Nm_s_per_rad"
    out = []
    for i in range(t.k):
        sd = float(np.sqrt(max(cov[i, i], 0.0))) if np.isfinite(cov[i, i]) else float("nan")
        z = abs(float(v[i])) / sd if sd > 0 else 0.0
        if v[i] > 0 and z > z_min:
            out.append({"name": t.effect, "wheel": i + 1, "parameters": {key: float(v[i])},
                        "uncertainty": {key: sd},
                        "evidence": {"delta_bic": float(step.delta_bic), "wald_z": z,
                                     "weighted_residual_explained": float(step.gain),
                                     "note": f"found as {t.effect} in every wheel (a group "
                                             "hypothesis); this wheel's value is significant"}})
    return out


def _held_out_over_floor(prob, f, hold, js, wheels=()) -> tuple[float, dict]:
    """Held-out error of fit f in units of the floor: the RMS over the body axes of
    (RMS / floor), and for each of ``wheels`` its own rows' RMS / floor; the largest."""
    rb = prob.residual_all(f.base, f.terms, f.values)[hold]
    fb = [j["noise_floor"] for j in js if j["channel"].startswith("torque_residual_")]
    body = float(np.sqrt(np.mean([(float(np.sqrt(np.mean(rb[:, a] ** 2))) / fb[a]) ** 2
                                  for a in range(3)])))
    out = {"body": body}
    if wheels:
        rw = prob.wheel_residual_all(f.base, f.terms, f.values)[hold]
        for w in wheels:
            fw = next(j["noise_floor"] for j in js if j["channel"] == f"wheel{w}_torque_residual_Nm")
            out[f"wheel{w}"] = float(np.sqrt(np.mean(rw[:, w - 1] ** 2))) / fw
    return max(out.values()), out


def _sc_discovery(prob, sel, opts, hold, train) -> dict | None:
    """The generic library (:mod:`ground.identify.discovery`) screened on the vocabulary's
    residual and added to its model; None when no discovered term qualifies. ``adopted``: the held-out
    error after is within ``discovery.FLOOR_MAX`` of the floor (else the terms are not added
    and the unexplained entries say what they left)."""
    from ground.identify import discovery
    # screened on the vocabulary's residual, then added to its model one by one (the
    # engine's rules) and the vocabulary's terms they make redundant dropped
    extras = discovery.screen(prob, discovery.candidates(prob), sel.final, prob.judge(sel.final),
                              train, opts.get("bic_threshold", 10.0))
    if not extras:
        return None
    sel_d = discovery.extend(prob, sel, extras, opts.get("bic_threshold", 10.0),
                             opts.get("z_min", 4.0), opts.get("min_gain", 0.05))
    if sel_d is None:
        return None
    sel_d.last_tried = sel.last_tried
    chosen = [t for t in sel_d.final.terms if getattr(t, "discovered", False)]
    if any(t.effect == "axis_misalignment" for t in sel_d.final.terms):
        f = sel_d.final
        for _ in range(3):
            prob.theta_ref = np.array(f.base)
            f = engine.fit(prob, f.terms)
        sel_d.final = f
    wheels = sorted({t.wheel for t in chosen if t.wheel is not None})
    js_d = prob.judge(sel_d.final)
    after, after_parts = _held_out_over_floor(prob, sel_d.final, hold, js_d, wheels)
    before, before_parts = _held_out_over_floor(prob, sel.final, hold, js_d, wheels)
    # added when it brings the held-out residual down, to within the line
    adopted = after <= discovery.FLOOR_MAX and after < before
    if not adopted:
        # not added: the vocabulary's fit stands (θ_ref of its misalignment columns too)
        if any(t.effect == "axis_misalignment" for t in sel.final.terms):
            prob.theta_ref = np.array(sel.final.base)
    recs = []
    for t in chosen:
        j = sel_d.final.terms.index(t)
        recs.append(discovery.record({}, t, sel_d.final.values[j], sel_d.final.cov[j],
                                     sel_d.final.base))
    return {"selection": sel_d, "chosen": chosen, "adopted": adopted, "records": recs,
            "before_over_floor": before, "after_over_floor": after,
            "before": before_parts, "after": after_parts}


def _discovered_in_part_entry(found) -> dict:
    names = ", ".join(r["name"] + (f"[wheel {r['wheel']}]" if r["wheel"] else "")
                      for r in found["records"])
    w = {r["wheel"] for r in found["records"]}
    return {"signature": f"modelled in part as {names}: the held-out residual would still be "
                         f"{found['after_over_floor']:.3g}× its floor (from "
                         f"{found['before_over_floor']:.3g}×), so not added",
            "wheel": w.pop() if len(w) == 1 else None, "channel": "torque_residual_Nm",
            "rms": None,
            "evidence": {"signal": "discovered_in_part", "modelled_as": found["records"],
                         "held_out_before_over_floor": found["before_over_floor"],
                         "held_out_after_over_floor": found["after_over_floor"],
                         "note": f"a discovered term is added when the held-out residual after "
                                 f"it is within {DISCOVERED_FLOOR_MAX}× its floor"}}


def _wheel_row_entries(prob, final, js, rows) -> list[dict]:
    """The diagnostic library on each wheel's own rows whose residual is structured; every
    entry carries that wheel (a wheel-local effect is put on its wheel)."""
    from ground.identify import diagnose
    if len(final.residuals) < 2:
        return []
    from ground.identify import noise
    rw = final.residuals[1].reshape(-1, prob.N)
    T = float(np.median(prob.T))
    out = []
    for i in range(prob.N):
        ch = f"wheel{i + 1}_torque_residual_Nm"
        j = next((x for x in js if x["channel"] == ch), None)
        if j is None or j["consistent_with_noise"]:
            continue
        # the wheel's own equation alone: its health refitted on its own rows (a structured
        # body residual pulls the jointly fitted θ_i, which a clean wheel's rows then show)
        x = prob.Uw[rows, i]
        r = rw[:, i] - x * (float(x @ rw[:, i]) / max(float(x @ x), 1e-300))
        if noise.judge(ch, r, j["noise_floor"], differenced=True)["consistent_with_noise"]:
            continue
        groups = prob.wheel_diagnostic_groups(i, rows)
        for e in diagnose.diagnose(ch, r, j["noise_floor"], groups, True, T):
            e["wheel"] = i + 1
            out.append(e)
    return out


def _rotor_line_entries(prob) -> list[dict]:
    """`unexplained` entries for the wheels whose spin line stands out in the logged rates."""
    out = []
    for ln in prob.aliased_rotor_lines():
        k = ln["wheel"]
        ratio = max(x for x in ln["line_power_over_floor"] if x is not None)
        out.append({"signature": f"a torque turning with wheel {k}'s rotor: its spin line "
                                 f"(|Ω_{k}|/2π, folded into the log's band) stands "
                                 f"{ratio:.3g}× above the rate noise (an imbalance or another "
                                 "rotor-synchronous torque"
                                 + (")" if ln["coherent"] else
                                    ", faster than the log follows: its phase is not resolved)"),
                    "wheel": k, "channel": "omega_rad_s",
                    "rms": None,
                    "evidence": {"signal": f"rotor_line{k}",
                                 "line_power_over_floor": ln["line_power_over_floor"],
                                 "meaning": "mean periodogram power of Δ³ω in the bins of this "
                                            "wheel's spin line (and no other's), over the white "
                                            "floor of the other bins (1 for noise)"}})
    return out


def _spacecraft_level(model, log_path, window_s, opts, columns=None):
    from ground.identify import diagnose
    from ground.identify.spacecraft import SpacecraftProblem
    cfg = model.config
    log = read_spacecraft_log(log_path, cfg.n_wheels, columns)
    from ground.identify import discovered_spacecraft
    fixed, fixed_by = _stated(model, columns, "spacecraft")
    def make_problem(ws):
        return discovered_spacecraft.declare(
            SpacecraftProblem(log, cfg, list(cfg.effects), window_s=window_s, wheel_speed=ws),
            cfg.discovered)
    prob, conv = conventions.fit_spacecraft(make_problem, _interleaved_split, fixed, fixed_by)
    nw = prob.T.shape[0]
    train, hold = _interleaved_split(nw)
    dt = float(np.median(np.diff(log.t_s)))
    alignment = _sc_alignment(prob, dt, opts.get("bic_threshold", 10.0),
                              fixed_periods=fixed.get("alignment_periods"),
                              fixed_by=fixed_by.get("alignment_periods"))
    if alignment["shift_s"] != 0.0:
        # the wheel-speed reading decided again at the log's alignment (at 0, a log whose rows
        # reflect their own command is misaligned by far more than the reading changes), and
        # the alignment again if the reading changed
        prob2, conv = conventions.fit_spacecraft(make_problem, _interleaved_split, fixed,
                                                 fixed_by, shift_s=alignment["shift_s"])
        if prob2.wheel_speed != prob.wheel_speed:
            prob = prob2
            alignment = _sc_alignment(prob, dt, opts.get("bic_threshold", 10.0),
                                      fixed_periods=fixed.get("alignment_periods"),
                                      fixed_by=fixed_by.get("alignment_periods"))
    prob.theta_ref = np.array(engine.fit(prob, []).base)    # for the misalignment columns
    below = prob.absorb_unresolved_inertia(opts.get("bic_threshold", 10.0))
    if below is not None:
        prob.theta_ref = np.array(engine.fit(prob, []).base)
    sel = engine.select(prob, **opts)
    if sel.final.terms:
        # the alignment again, with the chosen effects in the model (an unmodelled effect can
        # pull the first scan); the selection is repeated if it moved
        before_shift = alignment["shift_s"]
        alignment = _sc_alignment(prob, dt, opts.get("bic_threshold", 10.0), sel.final.terms,
                                  fixed_periods=fixed.get("alignment_periods"),
                                  fixed_by=fixed_by.get("alignment_periods"))
        if abs(alignment["shift_s"] - before_shift) > 0.05 * dt:
            sel = engine.select(prob, **opts)
    if sel.final.terms and "wheel_speed" not in fixed:
        # the wheel-speed reading again with the chosen effects in the model; where it changes,
        # the alignment and the selection again on the other reading
        prob, conv, changed = conventions.wheel_speed_with_effects(
            make_problem, _interleaved_split, prob, conv, sel.final.terms, alignment["shift_s"],
            opts.get("bic_threshold", 10.0), absorbed=below is not None)
        if changed:
            below = prob.below_resolution
            alignment = _sc_alignment(prob, dt, opts.get("bic_threshold", 10.0), sel.final.terms,
                                      fixed_periods=fixed.get("alignment_periods"),
                                      fixed_by=fixed_by.get("alignment_periods"))
            prob.theta_ref = np.array(engine.fit(prob, []).base)
            sel = engine.select(prob, **opts)
    base_fit, final = sel.baseline, sel.final
    if alignment["used"]:
        base_fit = engine.fit(prob, [])       # the baseline at the fitted alignment
    if any(t.effect == "axis_misalignment" for t in final.terms):
        # the misalignment columns carry θ: iterate θ_ref to the fitted health
        for _ in range(3):
            prob.theta_ref = np.array(final.base)
            final = engine.fit(prob, final.terms)
        sel.final = final
    # a residual whose signature a discovered term takes (ground/identify/discovered_spacecraft.py)
    sel, fit_library, discovered = discovered_spacecraft.discover(
        prob, sel, train if hold.size else slice(None), opts)
    final = sel.final if discovered else final
    effects, plots = [], []
    js = prob.judge(final)
    structured = any(not j["consistent_with_noise"] for j in js)
    found = None
    if structured:
        # the generic library (ground/identify/discovery.py): screened on what is left, added
        found = _sc_discovery(prob, sel, opts, hold if hold.size else slice(None),
                              train if hold.size else slice(None))
        if found is not None and found["adopted"]:
            sel, final = found["selection"], found["selection"].final
            js = prob.judge(final)
            structured = any(not j["consistent_with_noise"] for j in js)
    groups = prob.diagnostic_groups(rows=train if hold.size else slice(None))
    fl = max(j["noise_floor"] for j in js)
    ent = diagnose.diagnose("torque_residual_Nm", final.residuals[0], fl, groups, structured,
                            float(np.median(prob.T)), series=3)
    if structured:
        # a wheel whose aliased spin line stands out in the rates: what the residual follows,
        # said first (the window-level groups then fit parts of an aliased torque)
        ent = _rotor_line_entries(prob) + ent
    ent += _wheel_row_entries(prob, final, js, train if hold.size else slice(None))
    if found is not None and not found["adopted"] and ent:
        ent.append(_discovered_in_part_entry(found))
    for step in sel.steps:
        j = final.terms.index(step.term)
        st = engine.Step(step.term, engine.Fit(final.terms[: j + 1], final.base,
                                               final.values[: j + 1], final.base_cov,
                                               final.cov[: j + 1], final.residuals, final.rss,
                                               final.n, final.objective, final.k),
                         step.delta_bic, step.z, step.gain)
        recs = _group_records(st, prob, opts.get("z_min", 4.0)) \
            if getattr(step.term, "group", False) else [report.effect_record(st, prob)]
        if getattr(step.term, "candidate", None) is not None:
            # a term of the generic library (ground/identify/discovery.py)
            from ground.identify import discovery
            discovery.record(recs[0], step.term, final.values[j], final.cov[j], final.base)
            recs[0]["evidence"].update({
                "held_out_before_over_floor": found["before_over_floor"],
                "held_out_after_over_floor": found["after_over_floor"],
                "held_out_before": found["before"], "held_out_after": found["after"],
                "note": "held-out error of the model without the discovered terms (the "
                        "vocabulary's best) and with them, in units of the noise floor (RMS "
                        "over the body axes, and the wheel's own rows for a wheel's term)"})
        for rec in recs:
            rec["explains_all"] = not ent
            if ent:
                rec["remainder"] = "a structured residual remains: see unexplained"
            effects.append(rec)
        rb, ra = prob.residual_all(base_fit.base, [], []), \
            prob.residual_all(final.base, final.terms, final.values)
        if step.term.wheel is not None:
            sv = prob.G[:, step.term.wheel - 1]
            yb, ya, yl = rb @ sv, ra @ sv, f"residual along s_{step.term.wheel} (N·m)"
        else:
            yb, ya, yl = np.linalg.norm(rb, axis=1), np.linalg.norm(ra, axis=1), "|residual| (N·m)"
        xl, x = prob.regressor(step.term, final.base, final.terms, final.values)
        plots.append((f"residual_{step.term.effect}" +
                      (f"_wheel{step.term.wheel}" if step.term.wheel else "") + ".png",
                      (f"{step.term.label}: torque residual", prob.t_mid, yb, ya, xl, x, yl)))
    if not hold.size:
        hold = slice(None)
    for rec in effects:
        if rec["name"] in discovered:
            body = [j["noise_floor"] for j in js if j.get("fit_channel") == 0]
            if not discovered_spacecraft.describe(rec, prob, fit_library, final, hold, body):
                ent.append(discovered_spacecraft.remainder_entry(rec))
                rec["remainder"] = "a structured residual remains: see unexplained"
    if any(rec["name"] in discovered for rec in effects):
        for rec in effects:
            rec["explains_all"] = rec["explains_all"] and not ent

    def errs(f):
        r = prob.residual_all(f.base, f.terms, f.values)[hold]
        we = prob.omega_error(r, hold)
        return {"overall": {"torque_residual_Nm": float(np.sqrt(np.mean(r * r))),
                            "omega_rad_s": float(np.sqrt(np.mean(we * we)))},
                "per_axis": {"torque_residual_Nm": [float(x) for x in np.sqrt(np.mean(r * r, 0))],
                             "omega_rad_s": [float(x) for x in np.sqrt(np.mean(we * we, 0))]}}
    ratio = max(j["rms_over_floor"] for j in js)
    hsd = np.sqrt(np.maximum(np.diag(final.base_cov), 0)) * max(1.0, ratio)
    result = {"level": "spacecraft", "effects": effects, "unexplained": ent,
              "health": [float(x) for x in final.base],
              "health_uncertainty": [float(x) for x in hsd],
              "health_reliable": not ent,
              "health_note": ("a structured residual remains that could bias the health: see "
                              "unexplained" if ent else
                              "residual consistent with noise; uncertainty is the 1σ of the fit "
                              "(scaled by the residual's RMS over its floor when above 1)"),
              "health_before": [float(x) for x in base_fit.base],
              "conventions": conv,
              "conventions_contradicted": _contradicted(conv) + (
                  ["alignment_periods"] if alignment.get("contradicted_by_data") else []),
              "alignment": alignment,
              "below_resolution": [below] if below is not None else [],
              "noise": {"before": prob.judge(base_fit), "after": js,
                        "measurement_sigma": {"omega_rad_s": [float(x) for x in prob._sigma_omega],
                                              "method": prob._sigma_method,
                                              "note": "white rate noise of the logged ω, from "
                                                      "what no model of the log predicts: the "
                                                      "high band of the raw samples' spectrum "
                                                      "with every rotor's line left out"}},
              "held_out": _held_out_blocks(prob.t_mid, prob.T[:, 0], hold),
              "error_before": errs(base_fit), "error_after": errs(final),
              "stop_reason": sel.stop_reason, "window_s": window_s,
              "imbalance_sampling": prob.imbalance_sampling,
              "candidates_last_round": sel.last_tried}
    return result, plots


def identify(log_path, model_path, out=None, screen_samples=8000, window_s=1.0, columns=None, **opts):
    """Run the identification; returns the result dict. Writes DIR only if ``out`` is given
    and everything succeeded. ``columns``: the path of a column map for a log in another
    tool's convention (:mod:`ground.identify.columns`). Raises ConfigError / LogError on bad
    input."""
    model = load_model(model_path)
    cmap = None
    if columns is not None:
        from ground.identify.columns import load_column_map
        cmap = load_column_map(columns)
    if model.level == "wheel":
        result, plots = _wheel_level(model, log_path, screen_samples, opts, cmap)
    else:
        result, plots = _spacecraft_level(model, log_path, window_s, opts, cmap)
    result["log"], result["model"] = str(log_path), str(model_path)
    if columns is not None:
        result["columns"] = str(columns)
    # (a discovered term has no name in the effect table: it is not written back as an effect;
    # a spacecraft-level one goes under the model's ``discovered``)
    from ground.identify.discovered_spacecraft import model_entries
    text = dump_yaml(model_with_effects(model, [e for e in result["effects"]
                                                if not e.get("discovered")],
                                        model_entries(result["effects"])
                                        if model.level == "spacecraft" else ()))
    if out is not None:
        report.write_outputs(Path(out), result, text, plots)
    return result


def main(argv: list[str]) -> int:
    from flightsw.cli import HelpFormatter
    ap = argparse.ArgumentParser(prog="groundsim identify", description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("log", help="wheel or spacecraft log (CSV)")
    ap.add_argument("--model", required=True, help="model YAML (wheel: ... or a satellite file)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--screen-samples", type=int, default=8000,
                    help="wheel level: samples per wheel the effect selection runs on")
    ap.add_argument("--window-s", type=float, default=1.0, help="spacecraft level: window length")
    ap.add_argument("--bic-threshold", type=float, default=10.0,
                    help="an effect is kept when it lowers the BIC by more than this")
    ap.add_argument("--columns", metavar="MAP.yaml", default=None,
                    help="a log in another tool's convention: which of its columns hold what, in "
                         "which units and forms (see ground/identify/columns.py)")
    a = ap.parse_args(argv)
    from ground.cli_checks import identify_args
    if (problem := identify_args(a)) is not None:
        print(f"groundsim identify: error: {problem}", file=sys.stderr)
        return 2
    from ground import interrupt
    try:
        with interrupt.handling():        # SIGINT / SIGTERM: one line, exit 130 / 143
            r = identify(a.log, a.model, a.out, a.screen_samples, a.window_s, columns=a.columns,
                         bic_threshold=a.bic_threshold)
    except interrupt.Interrupted as e:
        print(interrupt.exit_line("groundsim identify", e.signum, "the identification did not finish"),
              file=sys.stderr)
        return e.exit_code
    except (ConfigError, LogError) as e:
        print(f"groundsim identify: {e}", file=sys.stderr)
        return 2
    if not r["effects"]:
        print("nothing significant missing (no effect added)")
    for e in r["effects"]:
        w = f" wheel {e['wheel']}" if e["wheel"] is not None else ""
        print(f"found {e['name']}{w}: {e['parameters']} ± {e['uncertainty']}")
    for k, v in r["error_before"]["overall"].items():
        print(f"RMS {k}: {v:.4g} -> {r['error_after']['overall'][k]:.4g}")
    print(f"wrote {a.out}/identification.json, model.yaml, report.md")
    return 0
