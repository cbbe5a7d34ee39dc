"""Scorer: `groundsim identify` on the logs other tools made (../shared/data/foreign/).

Each case of the three archives (``wheel``, ``bsk``, ``ood``) is a folder with ``LOG.csv``,
``MODEL.yaml`` (the nominal model) and ``TRUTH.json``. The archives are unpacked into a
temporary folder (never modified), identification runs on every case, and each result is
judged by the rules of the archives' README:

- an effect the truth has that identification has a name for: that name, on the right wheel,
  each parameter within 25 % (vectors: the norm of the difference within 25 % of the truth's
  norm; for a spin axis and an inertia error, of the truth's deviation from the nominal), and
  the held-out error at least halved (errors in units of the noise floor, per wheel or over
  the body axes; halved is judged on the part above the floor, √(e² − 1));
- an effect it has no name for (or cannot name at the log's sample rate): an ``unexplained``
  entry with a non-empty signature, or a discovered effect, on the affected wheel where the
  effect is a wheel's, and no vocabulary effect offered as the whole explanation; where the
  tool models it (a discovered effect), the held-out error after within 1.3 × the floor;
- stricter than the README: a vocabulary effect the truth does not have (an extra one, on any
  wheel) makes the case wrong;
- clean data, and clean wheels: no effect and no ``unexplained`` entry;
- spacecraft level: every health within 0.05 of the truth, or flagged;
- where the truth gives the measurement noise, the floor's noise estimate within 25 % of it
  (wheel level: TRUTH.json's ``noise`` where stated, else the current channel of a
  current-mode log, whose noise follows from the log and the truth's effects:
  :func:`wheel_truth_noise`).

The scorer reads only the identification's output and the truth; identification never sees the
truth. ``python tests/ground/identify/foreign.py [--jobs 2] [CASE ...]`` prints the table.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tarfile
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ARCHIVES = ("wheel", "bsk", "ood")
TOL = 0.25
HEALTH_TOL = 0.05
DISCOVERED_FLOOR_MAX = 1.3


def foreign_dir() -> Path:
    env = os.environ.get("RWHIL_FOREIGN_DIR")
    if env:
        return Path(env)
    # the project's shared data sits beside the worktrees: <root>/shared/data/foreign
    here = Path(__file__).resolve()
    for p in here.parents:
        cand = p / "shared" / "data" / "foreign"
        if cand.is_dir():
            return cand
    return here.parents[3] / "data" / "foreign"


def unpack(dest: Path, src: Path | None = None) -> list[Path]:
    """Unpack the archives into ``dest``; returns the case folders (sorted)."""
    src = src or foreign_dir()
    cases = []
    for a in ARCHIVES:
        arc = src / f"{a}.tar.gz"
        if not arc.exists():
            continue
        with tarfile.open(arc) as tf:
            tf.extractall(dest, filter="data")
        cases += sorted(p.parent for p in (dest / a).glob("*/LOG.csv"))
    return cases


def _vocabulary() -> set[str]:
    from flightsw.effects import EFFECTS
    return {n for n, e in EFFECTS.items()
            if "identify_wheel" in e.layers or "identify_spacecraft" in e.layers}


def truth_effects(truth: dict) -> list[dict]:
    """The truth's effects as [{name, wheel, parameters}] (both TRUTH.json forms)."""
    eff = truth.get("effects", [])
    if isinstance(eff, dict):
        out = []
        for w, d in eff.items():
            for name, pars in d.items():
                out.append({"name": name, "wheel": int(w), "parameters": pars})
        return out
    return [{"name": e["name"], "wheel": e.get("wheel"), "parameters": e.get("parameters", {})}
            for e in eff]


def run_case(case: Path) -> dict:
    """Identification of one case (in-process); the result dict, with the wall time."""
    import time
    from ground.identify.cli import identify
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        r = identify(case / "LOG.csv", case / "MODEL.yaml", out)
    r["_wall_s"] = time.perf_counter() - t0
    return r


def _num_close(found, truth) -> bool:
    return abs(float(found) - float(truth)) <= TOL * abs(float(truth))


def _params_ok(name: str, found: dict, truth: dict, nominal: dict | None) -> tuple[bool, str]:
    fp = found["parameters"]
    if name == "axis_misalignment":
        s_t = np.asarray(truth["spin_axis_true"], float)
        s_t /= np.linalg.norm(s_t)
        s_f = np.asarray(fp["spin_axis_B"], float)
        s_0 = np.asarray(found.get("nominal_spin_axis_B", s_f), float)
        dev = float(np.linalg.norm(s_t - s_0))
        err = float(np.linalg.norm(s_f - s_t))
        return err <= TOL * dev, f"|Δs| {err:.3g} of {dev:.3g}"
    if name == "inertia_error":
        d_t = np.asarray(truth["delta_kg_m2"], float)
        d_f = np.asarray(fp["delta_J_kg_m2"], float)
        err = float(np.linalg.norm(d_f - d_t))
        return err <= TOL * float(np.linalg.norm(d_t)), \
            f"|ΔJ err| {err:.3g} of {np.linalg.norm(d_t):.3g}"
    notes, ok = [], True
    for k, tv in truth.items():
        if k not in fp:
            if name == "gravity_gradient":
                continue
            return False, f"no {k}"
        fv = fp[k]
        if isinstance(tv, list):
            tv, fv = np.asarray(tv, float), np.asarray(fv, float)
            err = float(np.linalg.norm(fv - tv))
            good = err <= TOL * float(np.linalg.norm(tv))
            notes.append(f"{k} |err| {err:.3g}")
        else:
            good = _num_close(fv, tv)
            notes.append(f"{k} {float(fv):.4g} ({float(tv):.4g})")
        ok &= good
    return ok, ", ".join(notes)


def _wheel_error(r: dict, w: int, which: str) -> float:
    """Held-out error of wheel w in floor units (both channels: √Σ (rms / floor)²)."""
    per = r[which]["per_wheel"]
    nz = r["noise"][str(w)]["after"]
    s = 0.0
    for j in nz:
        ch = j["channel"]
        s += (per[ch][w - 1] / j["noise_floor"]) ** 2
    return math.sqrt(s / len(nz))


def _sc_error(r: dict, which: str) -> float:
    """Held-out body-torque error in floor units (RMS over the axes of rms_axis / floor_axis)."""
    per = r[which]["per_axis"]["torque_residual_Nm"]
    fl = [j["noise_floor"] for j in r["noise"]["after"] if j["channel"].startswith("torque_residual_")]
    return math.sqrt(float(np.mean([(a / f) ** 2 for a, f in zip(per, fl)])))


def _excess(e: float) -> float:
    """The part of an error (in floor units) above the noise: √max(e² − 1, 0). "Halved" is
    judged on it (no model predicts the noise, so a raw error near the floor cannot halve)."""
    return math.sqrt(max(e * e - 1.0, 0.0))


NOISE_KEYS = {"velocity_rad_s": ("velocity_noise_rad_s", "speed_noise_rad_s"),
              "current_A": ("current_noise_A",)}


def wheel_truth_noise(case: Path, truth: dict) -> dict:
    """The truth's measurement noise per wheel and channel, {wheel: {channel: σ}}, where it is
    known: stated in TRUTH.json (``noise: {velocity_noise_rad_s, current_noise_A}``, for every
    wheel or per wheel under the wheel's number), else, in current mode, the current's: there
    the drive's current is its command through the truth's deadband plus its current-sensor
    offset (no other effect of TRUTH.json changes it), so the reported current minus that is
    the noise itself (an independent computation from the log and the truth)."""
    out: dict = {}
    stated = truth.get("noise") or {}
    with open(case / "LOG.csv") as f:
        head = f.readline().strip().split(",")
    n_w = sum(1 for h in head if h.endswith("_current_A") and not h.split("_", 1)[1].startswith("cmd"))
    for w in range(1, n_w + 1):
        src = stated.get(str(w), stated) if isinstance(stated, dict) else {}
        for ch, keys in NOISE_KEYS.items():
            for k in keys:
                if isinstance(src.get(k), (int, float)):
                    out.setdefault(w, {})[ch] = float(src[k])
    if truth.get("mode") == "current":
        d = np.genfromtxt(case / "LOG.csv", delimiter=",", names=True)
        eff = truth.get("effects", {})
        for w in range(1, n_w + 1):
            if "current_A" in out.get(w, {}):
                continue
            e = eff.get(str(w), {}) if isinstance(eff, dict) else {}
            width = float(e.get("current_deadband", {}).get("width_A", 0.0))
            off = float(e.get("current_sensor_offset", {}).get("offset_A", 0.0))
            cmd = d[f"rw{w}_cmd_current_A"]
            i_true = np.sign(cmd) * np.maximum(np.abs(cmd) - width, 0.0) + off
            out.setdefault(w, {})["current_A"] = float(np.std(d[f"rw{w}_current_A"] - i_true))
    return out


def judge(case: Path, r: dict) -> dict:
    """Verdict of one case by the README's rules: {ok, reasons, columns for the table}."""
    truth = json.loads((case / "TRUTH.json").read_text())
    vocab = _vocabulary()
    level = r["level"]
    teff = truth_effects(truth)
    found = [e for e in r["effects"] if not e.get("discovered")]
    discovered = [e for e in r["effects"] if e.get("discovered")]
    unexpl = r.get("unexplained", [])
    reasons = []
    unresolved = set()
    for s in r.get("imbalance_sampling", []) or []:
        if not s.get("identifiable", True):
            unresolved.add(s["wheel"])
    matched = set()
    named_truth = []
    unnamed_truth = []
    for te in teff:
        nameable = te["name"] in vocab and not (te["name"] == "wheel_imbalance"
                                                and te["wheel"] in unresolved)
        (named_truth if nameable else unnamed_truth).append(te)
    # named effects
    for te in named_truth:
        cand = [i for i, e in enumerate(found) if e["name"] == te["name"]
                and (te["wheel"] is None or e["wheel"] == te["wheel"]) and i not in matched]
        if not cand:
            reasons.append(f"missing {te['name']}" + (f"[w{te['wheel']}]" if te["wheel"] else ""))
            continue
        i = cand[0]
        matched.add(i)
        ok, note = _params_ok(te["name"], found[i], te["parameters"], None)
        if not ok:
            reasons.append(f"{te['name']} off: {note}")
    # extra vocabulary effects
    for i, e in enumerate(found):
        if i not in matched:
            reasons.append(f"extra {e['name']}" + (f"[w{e['wheel']}]" if e["wheel"] else ""))
    # unnamed effects: a flag (on the wheel where the effect is a wheel's, except where the
    # truth is a rotor-phase effect the log cannot resolve: any flag that says what it follows)
    for te in unnamed_truth:
        imb = te["name"] == "wheel_imbalance"
        hit = [u for u in unexpl if u.get("signature")
               and (imb or te["wheel"] is None or u.get("wheel") == te["wheel"])]
        # or modelled: a discovered effect on that wheel (judged against the floor below)
        hit += [e for e in discovered if te["wheel"] is None or e.get("wheel") == te["wheel"]]
        if not hit:
            reasons.append(f"{te['name']}" + (f"[w{te['wheel']}]" if te["wheel"] else "")
                           + " not flagged")
    if unnamed_truth:
        for e in found:
            if e.get("explains_all"):
                reasons.append(f"{e['name']} offered as the whole explanation")
                break
    # discovered effects must reach the floor
    for e in discovered:
        ratio = e.get("evidence", {}).get("held_out_after_over_floor")
        if ratio is None or ratio > DISCOVERED_FLOOR_MAX:
            reasons.append(f"discovered {e['name']} leaves {ratio if ratio is None else round(ratio, 2)}× floor")
    # clean data / clean wheels
    affected = {te["wheel"] for te in teff}
    if not teff:
        if r["effects"]:
            reasons.append("clean log got effects")
        if unexpl:
            reasons.append(f"clean log got {len(unexpl)} unexplained")
    elif level == "wheel" and None not in affected:
        n_w = len(r["noise"])
        for w in range(1, n_w + 1):
            if w in affected:
                continue
            if any(e.get("wheel") == w for e in r["effects"]):
                reasons.append(f"clean wheel {w} got an effect")
            if any(u.get("wheel") == w for u in unexpl):
                reasons.append(f"clean wheel {w} got unexplained")
    # the noise floor against the truth's noise, where it is known
    noise_checked = []
    if level == "wheel":
        for w, chans in wheel_truth_noise(case, truth).items():
            for j in r["noise"][str(w)]["after"]:
                if j["channel"] in chans:
                    ratio = j["noise_floor"] / chans[j["channel"]]
                    noise_checked.append({"wheel": w, "channel": j["channel"], "ratio": ratio})
                    if abs(ratio - 1.0) > TOL:
                        reasons.append(f"w{w} {j['channel']} floor {j['noise_floor']:.3g} vs "
                                       f"noise {chans[j['channel']]:.3g}")
    # error halved for named effects
    if level == "wheel":
        wheels = sorted({te["wheel"] for te in named_truth})
        eb = {w: _wheel_error(r, w, "error_before") for w in range(1, len(r["noise"]) + 1)}
        ea = {w: _wheel_error(r, w, "error_after") for w in range(1, len(r["noise"]) + 1)}
        for w in wheels:
            if _excess(ea[w]) > 0.5 * _excess(eb[w]):
                reasons.append(f"w{w} error {eb[w]:.3g}->{ea[w]:.3g} not halved")
        touched = sorted(affected) if None not in affected else list(eb)
        err_b = max((eb[w] for w in touched), default=max(eb.values()))
        err_a = max((ea[w] for w in touched), default=max(ea.values()))
    else:
        err_b, err_a = _sc_error(r, "error_before"), _sc_error(r, "error_after")
        if named_truth and _excess(err_a) > 0.5 * _excess(err_b):
            reasons.append(f"error {err_b:.3g}->{err_a:.3g} not halved")
        th = truth.get("health")
        if th is not None:
            h = np.asarray(r["health"], float)
            hu = np.asarray(r["health_uncertainty"], float)
            flagged = not r.get("health_reliable", True)
            for i, (a, b) in enumerate(zip(h, th)):
                if abs(a - b) > HEALTH_TOL and not flagged and abs(a - b) > 3 * hu[i]:
                    reasons.append(f"health {i + 1} {a:.3f} (truth {b})")
        sig = truth.get("gyro_noise_rad_s")
        est = r.get("noise", {}).get("measurement_sigma", {}).get("omega_rad_s")
        if sig is not None:
            if est is None:
                reasons.append("no rate-noise estimate")
            else:
                e = float(np.sqrt(np.mean(np.square(est))))
                if abs(e - sig) > TOL * sig:
                    reasons.append(f"rate noise {e:.3g} vs {sig:.3g}")
    return {"case": case.name, "ok": not reasons, "reasons": reasons,
            "truth": ", ".join(te["name"] + (f"[w{te['wheel']}]" if te["wheel"] else "")
                               for te in teff) or "clean",
            "found": ", ".join(e["name"] + ("*" if e.get("discovered") else "")
                               + (f"[w{e['wheel']}]" if e.get("wheel") else "")
                               for e in r["effects"]) or "-",
            "unexplained": ", ".join(sorted({(f"w{u['wheel']}:" if u.get("wheel") else "")
                                             + u["evidence"].get("signal", "?")
                                             for u in unexpl})) or "-",
            "error_before": err_b, "error_after": err_a, "wall_s": r.get("_wall_s"),
            "noise_checked": noise_checked}


def score(case: Path) -> dict:
    try:
        return judge(case, run_case(case))
    except Exception as e:          # noqa: BLE001 - a crash is a wrong case, reported as such
        return {"case": case.name, "ok": False, "reasons": [f"crashed: {type(e).__name__}: {e}"],
                "truth": "?", "found": "?", "unexplained": "?", "error_before": float("nan"),
                "error_after": float("nan"), "wall_s": None, "noise_checked": []}


def score_all(cases: list[Path], jobs: int = 2) -> list[dict]:
    if jobs <= 1:
        return [score(c) for c in cases]
    with ProcessPoolExecutor(jobs) as ex:
        return list(ex.map(score, cases))


def table(rows: list[dict]) -> str:
    head = ("case", "ok", "truth", "found", "unexplained", "err before->after (×floor)",
            "after/floor", "why wrong")
    lines = []
    for r in rows:
        lines.append((r["case"], "yes" if r["ok"] else "NO", r["truth"], r["found"],
                      r["unexplained"],
                      f"{r['error_before']:.3g} -> {r['error_after']:.3g}",
                      f"{r['error_after']:.3g}", "; ".join(r["reasons"])))
    w = [max(len(str(x[i])) for x in lines + [head]) for i in range(len(head))]
    w = [min(x, 60) for x in w]
    fmt = lambda x: " | ".join(str(v)[: w[i]].ljust(w[i]) for i, v in enumerate(x))  # noqa: E731
    n_ok = sum(r["ok"] for r in rows)
    return "\n".join([fmt(head), "-+-".join("-" * x for x in w)] + [fmt(x) for x in lines]
                     + [f"score: {n_ok}/{len(rows)}"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", help="case names (default: all)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        cases = unpack(Path(d))
        if a.cases:
            cases = [c for c in cases if c.name in a.cases or c.name.split("_")[0] in a.cases]
        rows = score_all(cases, a.jobs)
    print(table(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
    sys.exit(main())
