"""Spacecraft level: discovered terms, effects outside the library found from their residual.

When the residual left by the library's effects has a diagnostic signature
(:mod:`ground.identify.diagnose`, the groups of ``SpacecraftProblem.diagnostic_groups``) that
one of the terms below can parameterise, the term is offered beside the library and the
selection runs again (the library's terms compete with it). A chosen term is reported like
any effect, with ``"discovered": true``, its physical parameters and units, the held-out error
without and with it, and ``held_out_after_over_floor``; above ``FLOOR_MAX`` the residual's entry
stays in ``unexplained`` saying what is left.

Terms (signature key of the diagnostic group -> term):

``inertial_fixed`` -> ``discovered_inertial_torque``
    a torque fixed in the inertial frame N: body torque C_BN(t) τ_N, C_BN from the logged
    attitude (MRP σ_BN); columns the window means of C_BN's three columns (the diagnostic
    group's own signals), parameter ``torque_N_Nm`` [x, y, z] in N·m (frame N of the log's
    attitude). The controller takes it as its ``inertial_torque`` effect
    (:data:`CONTROLLER_PLACE`).

The hook: ``SpacecraftProblem`` has ``discovered_columns`` (name -> columns of the problem)
and ``discovered_terms`` (offered by ``candidates()``); :func:`offer` fills them.

A model file may declare discovered terms under ``discovered:`` (a satellite file's key, the
same form as ``effects:``; DIR/model.yaml of `groundsim identify` carries the ones it found):
:func:`declare` takes their torque out of the problem like a declared effect's, so the
identification of a log made after closing the loop does not find them again.
"""
from __future__ import annotations

import numpy as np

from ground.identify.engine import Term
from ground.identify.spacecraft import mrp_to_dcm

# a discovered term explains its residual when the held-out error after it is within this
# multiple of the floor
FLOOR_MAX = 1.3

INERTIAL_TORQUE = "discovered_inertial_torque"
_INERTIAL_NAMES = ("torque_N_Nm[0]", "torque_N_Nm[1]", "torque_N_Nm[2]")

# where the controller's law takes a discovered term: (controller effect, its parameter key
# per the discovered term's key); a term not listed has no place in the law
CONTROLLER_PLACE = {INERTIAL_TORQUE: ("inertial_torque", {"torque_N_Nm": "torque_N_Nm"})}

DESCRIPTION = {
    INERTIAL_TORQUE: {
        "form": "body torque C_BN(t) · torque_N_Nm (C_BN from the logged attitude)",
        "meaning": "a disturbance torque fixed in the inertial frame (e.g. solar radiation "
                   "pressure over a short arc, a thruster leak in an inertial hold)",
        "units": {"torque_N_Nm": "N·m"},
        "frame": "N (the inertial frame of the logged attitude σ_BN)",
    },
}


# the terms a model file may declare: name -> {parameter key: number of values}
DECLARABLE = {INERTIAL_TORQUE: {"torque_N_Nm": 3}}


def check(name, parameters) -> str | None:
    """None if ``name`` with ``parameters`` is a declarable discovered term, else the problem
    ("key: reason")."""
    if name not in DECLARABLE:
        return (f"name: {name!r} is not a discovered term a model can declare (known: "
                f"{', '.join(DECLARABLE)})")
    want = DECLARABLE[name]
    for k in parameters:
        if k not in want:
            return f"parameters.{k}: unknown parameter for {name} (known: {', '.join(want)})"
    for k, size in want.items():
        v = parameters.get(k)
        if v is None:
            return f"parameters.{k}: missing required key for {name}"
        vals = v if isinstance(v, (list, tuple)) else [v]
        if len(vals) != size or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                        and np.isfinite(x) for x in vals):
            return f"parameters.{k}: must be {size} finite number(s), got {v!r}"
    return None


def declare(prob, specs):
    """Take the declared discovered terms' torque out of ``prob`` (body and wheel rows), as for
    a declared library effect; they are then not offered. Returns ``prob``."""
    for e in specs:
        name, cols, _ = next(v for v in _BY_SIGNAL.values() if v[0] == e.name)
        A3, AW, _ = cols(prob)
        v = np.concatenate([np.atleast_1d(np.asarray(e.parameters[k], float))
                            for k in DECLARABLE[name]])
        prob.b = prob.b - np.einsum("wjk,k->wj", A3, v)
        prob.bw = prob.bw - np.einsum("wjk,k->wj", AW, v)
        prob._declared_keys.add((name, None))
        prob._minfloor = None
    return prob


def model_entries(effects: list[dict]) -> list[dict]:
    """The discovered records a model file can declare, in its ``discovered:`` form."""
    return [{"name": e["name"], "parameters": dict(e["parameters"])} for e in effects
            if e.get("discovered") and e["name"] in DECLARABLE]


def _inertial_columns(prob):
    """(body columns (nw, 3, 3), wheel-row columns (nw, N, 3), names): window means of
    C_BN[:, j], so that the body torque is Σ_j C_BN[:, j] τ_N[j]."""
    if getattr(prob, "_cbn_cols", None) is None:
        C = mrp_to_dcm(prob.log.mrp)
        prob._cbn_cols = np.stack([prob.window_mean(C[:, :, j]) for j in range(3)], axis=2)
    nw = prob.T.shape[0]
    return prob._cbn_cols, np.zeros((nw, prob.N, 3)), _INERTIAL_NAMES


def _inertial_term() -> Term:
    t = Term(INERTIAL_TORQUE, None, _INERTIAL_NAMES, [np.zeros(3)], np.full(3, 1e-5),
             np.full(3, -1.0), np.full(3, 1.0), regressor_name="attitude C_BN")
    t.off = np.zeros(3)
    t.discovered = True
    return t


# signature key of the diagnostic group -> (term name, its columns, the term)
_BY_SIGNAL = {"inertial_fixed": (INERTIAL_TORQUE, _inertial_columns, _inertial_term)}


def offer(prob, unexplained: list[dict]) -> list[str]:
    """Offer the discovered terms the body residual's ``unexplained`` entries ask for (a
    signal listed in ``_BY_SIGNAL``); returns the names offered ([] when none)."""
    offered = []
    for e in unexplained:
        sig = (e.get("evidence") or {}).get("signal")
        if sig not in _BY_SIGNAL or e.get("wheel") is not None:
            continue
        name, cols, make = _BY_SIGNAL[sig]
        if name in prob.discovered_columns or (name, None) in prob._declared_keys:
            continue
        prob.discovered_columns[name] = cols
        t = make()
        # what flagged it: the unexplained entry's signature and share of the structured part
        t.signature = e["signature"]
        t.flagged = {"signal": sig, "fraction_of_structured_part":
                     (e.get("evidence") or {}).get("fraction_of_structured_part"),
                     "rms_Nm": e.get("rms")}
        prob.discovered_terms.append(t)
        offered.append(name)
    return offered


def discover(prob, sel, rows, opts):
    """The selection again with the discovered terms the residual of ``sel`` asks for.

    ``rows``: the windows the diagnostics look at (the fitted ones). Returns (selection,
    the final fit without the discovered terms, the names of the chosen discovered terms);
    the selection unchanged and no names when nothing is asked for or nothing was chosen."""
    from ground.identify import diagnose, engine
    js = prob.judge(sel.final)
    if all(j["consistent_with_noise"] for j in js):
        return sel, sel.final, []
    # the dominant signature (the first entry) of the residual the library's selection
    # leaves, and of the nominal model's (a library term such as a constant torque can take
    # part of an unknown effect and leave a remainder whose signature is another's); a
    # signature that only follows another is not offered (it is a part of that one)
    groups = prob.diagnostic_groups(rows=rows)
    ent = []
    for f in (sel.final, sel.baseline):
        jf = prob.judge(f)
        if all(j["consistent_with_noise"] for j in jf):
            continue
        fl = max(j["noise_floor"] for j in jf)
        ent += diagnose.diagnose("torque_residual_Nm", f.residuals[0], fl, groups, True,
                                 float(np.median(prob.T)), series=3)[:1]
    offered = offer(prob, ent)
    if not offered:
        return sel, sel.final, []
    sel2 = engine.select(prob, **opts)
    chosen = [t.effect for t in sel2.final.terms if t.effect in offered]
    if not chosen:
        sel2 = _judged_on_body_rows(prob, sel, offered, opts)
        chosen = [t.effect for t in sel2.final.terms if t.effect in offered] if sel2 else []
        sel2 = sel2 or sel
    if not chosen:
        for name in offered:            # not taken: the problem as it was
            prob.discovered_columns.pop(name, None)
        prob.discovered_terms[:] = [t for t in prob.discovered_terms if t.effect not in offered]
        return sel, sel.final, []
    library = [t for t in sel2.final.terms if t.effect not in chosen]
    return sel2, engine.fit(prob, library), chosen


def _body_rss(f) -> float:
    return float(f.rss[0])


def _judged_on_body_rows(prob, sel, offered, opts):
    """The offered terms added to the library's selection and judged on the body rows they
    act on, or None.

    The forward selection measures a candidate's gain with the current fit's channel weights.
    On a log without measurement noise (a simulation's own state) the wheel rows' weight is
    that of their numerical floor (~1e-10 N·m), and a term that has no wheel-row columns at
    all, yet lets θ move by 1e-6 to fit the body rows' integration error, counts as a loss
    there. A discovered term is therefore judged where it acts: it is kept when it lowers the
    BIC by more than the threshold, its Wald z exceeds z_min, and it explains more than
    min_gain of the body rows' residual; library terms it makes insignificant (|z| < z_min, a
    constant torque that took part of it) are dropped, weakest first."""
    from ground.identify import engine
    thr, z_min = opts.get("bic_threshold", 10.0), opts.get("z_min", 4.0)
    min_gain = opts.get("min_gain", 0.05)
    new = [t for t in prob.discovered_terms if t.effect in offered]
    library = list(sel.final.terms)
    while True:
        f = engine.fit(prob, library + new)
        zs = [(engine.wald_z(np.asarray(v) - getattr(t, "off", 0.0), c), t)
              for t, v, c in zip(f.terms, f.values, f.cov) if t not in new]
        weak = [(z, t) for z, t in zs if not z > z_min]
        if not weak:
            break
        library.remove(min(weak, key=lambda x: x[0])[1])
    f_lib = engine.fit(prob, library)
    steps = [st for st in sel.steps if st.term in library]
    kept = []
    for t in new:
        j = f.terms.index(t)
        z = engine.wald_z(np.asarray(f.values[j]) - t.off, f.cov[j])
        dbic = f.bic - f_lib.bic
        gain = (_body_rss(f_lib) - _body_rss(f)) / max(_body_rss(f_lib), 1e-300)
        if dbic < -thr and z > z_min and gain > min_gain:
            steps.append(engine.Step(t, f, dbic, z, gain))
            kept.append(t)
    if not kept:
        return None
    if len(kept) < len(new):
        f = engine.fit(prob, library + kept)
    dropped = [t.label for t in sel.final.terms if t not in library]
    reason = (sel.stop_reason + "; discovered " + ", ".join(t.effect for t in kept)
              + " (judged on the body rows it acts on)"
              + (f"; dropped once it was in: {', '.join(dropped)}" if dropped else ""))
    return engine.Selection(sel.baseline, f, steps, sel.white_before,
                            engine.is_white(f.residuals), reason)


def describe(rec: dict, prob, fit_without, fit_with, hold, floors) -> bool:
    """Physical parameters, units and held-out errors of a discovered record (in place).
    ``fit_without`` / ``fit_with``: the final fit without and with the term; ``hold``: the
    held-out windows; ``floors``: the body channels' noise floors (N·m, per axis). Returns
    whether the term explains its residual (held-out after ≤ ``FLOOR_MAX`` × floor)."""
    name = rec["name"]
    rec["discovered"] = True
    rec.update(DESCRIPTION.get(name, {}))
    j = [t.effect for t in fit_with.terms].index(name)
    term = fit_with.terms[j]
    rec["signature"] = getattr(term, "signature", "")
    rec["flagged"] = getattr(term, "flagged", {})
    v, cov = np.asarray(fit_with.values[j], float), np.asarray(fit_with.cov[j], float)
    sd = [float(np.sqrt(c)) if np.isfinite(c) and c >= 0 else None for c in np.diag(cov)]
    if name == INERTIAL_TORQUE:
        rec["parameters"] = {"torque_N_Nm": [float(x) for x in v]}
        rec["uncertainty"] = {"torque_N_Nm": sd}
    rb = prob.residual_all(fit_without.base, fit_without.terms, fit_without.values)[hold]
    ra = prob.residual_all(fit_with.base, fit_with.terms, fit_with.values)[hold]
    fl = float(np.sqrt(np.mean(np.square(floors))))
    before, after = float(np.sqrt(np.mean(rb * rb))), float(np.sqrt(np.mean(ra * ra)))
    ev = rec.setdefault("evidence", {})
    ev["held_out_rms_before"] = {"torque_residual_Nm": before}
    ev["held_out_rms_after"] = {"torque_residual_Nm": after}
    ev["noise_floor_Nm"] = fl
    ev["held_out_before_over_floor"] = before / fl
    ev["held_out_after_over_floor"] = after / fl
    ok = after <= FLOOR_MAX * fl
    rec["explains_all"] = bool(ok)
    return bool(ok)


def remainder_entry(rec: dict) -> dict:
    """The ``unexplained`` entry kept when a discovered term leaves more than ``FLOOR_MAX``
    × its floor."""
    ev = rec["evidence"]
    r = ev["held_out_after_over_floor"]
    return {"signature": f"modelled as {rec['name']} {rec['parameters']}, still {r:.3g}× its "
                         "floor: not all of it", "wheel": None, "channel": "torque_residual_Nm",
            "rms": ev["held_out_rms_after"]["torque_residual_Nm"],
            "evidence": {"signal": "discovered_remainder", "discovered": rec["name"],
                         "rms_over_floor": r, "noise_floor": ev["noise_floor_Nm"]}}


def controller_effect(rec: dict) -> tuple[str, dict] | None:
    """(controller effect name, parameters) for a discovered record the law has a place for,
    else None."""
    place = CONTROLLER_PLACE.get(rec.get("name"))
    if place is None:
        return None
    name, keymap = place
    return name, {ck: rec["parameters"][dk] for dk, ck in keymap.items()}


__all__ = ["CONTROLLER_PLACE", "DECLARABLE", "FLOOR_MAX", "INERTIAL_TORQUE", "check",
           "controller_effect", "declare", "describe", "discover", "model_entries", "offer",
           "remainder_entry"]
