"""`groundsim replay --satellite SAT.yaml | --scenario NAME --torques IN.csv --out OUT.csv`.

Open-loop propagation of recorded wheel torques through the truth dynamics, on the recorded
rows' time grid. ``--satellite``: the satellite alone (:func:`ground.world.truth`, no truth
effects). ``--scenario``: the scenario's world (:class:`ground.world.World`: its satellite,
and its truth effects along its orbit, stepped to each row's time as MIL and SIL step it each
period; its ``max_step_s`` unless ``--max-step`` is given; its wheel friction left out: a
recorded torque is what the wheel delivered, friction included), so the torques a MIL run
recorded replay to its attitude. IN.csv has the header
``time_s,u1_Nm,...,uN_Nm`` (the paper's u: torque of each wheel on the body, held from its
row's time until the next row's); OUT.csv has, at each input time,
``time_s,wx_rad_s,wy_rad_s,wz_rad_s,mrp1,mrp2,mrp3,Omega1_rad_s,...,OmegaN_rad_s``. The
first row is the satellite file's initial state at the first input time.

"Exact": fixed-step RK4 with every interval cut into equal sub-steps no longer than
``--max-step`` (default 0.01 s), so each held-torque interval is integrated without
crossing a discontinuity. The whole input is validated before anything is written (not
UTF-8 text, missing columns, a non-number or NaN/inf, non-increasing time: an error naming
the file and line), and so is the result: torques finite but so large that the state leaves
the floating-point range (1e300 N m) are an error naming the row that did it, exit 2, and
no output file.
"""
from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from pathlib import Path

import numpy as np

from flightsw.configschema import ConfigError
from ground.satellite import SatelliteConfig, load_satellite
from ground.timeseries import atomic_output
from ground.world import truth


class InputError(ValueError):
    def __init__(self, file, line, reason):
        self.file = str(file); self.line = line; self.reason = reason
        where = f"{file}:{line}" if line is not None else str(file)
        super().__init__(f"{where}: {reason}")


def read_torques(path: str | Path, n_wheels: int, lines_out: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Validate and read IN.csv -> (t (K,), u (K, N)). Raises InputError.

    ``lines_out`` (a list), if given, receives the file line number of each row."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(p, None, f"cannot read: {e.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise InputError(p, line, f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); "
                                  f"expected a CSV with the header time_s,u1_Nm,...") from None
    with io.StringIO(text, newline="") as fh:
        rd = csv.reader(fh)
        try:
            header = next(rd)
        except StopIteration:
            raise InputError(p, 1, "empty file (expected a header time_s,u1_Nm,...)") from None
        header = [h.strip() for h in header]
        want = ["time_s"] + [f"u{i + 1}_Nm" for i in range(n_wheels)]
        missing = [c for c in want if c not in header]
        if missing:
            raise InputError(p, 1, f"missing column(s) {', '.join(missing)} "
                                   f"(the satellite has {n_wheels} wheels; expected {','.join(want)})")
        extra = [c for c in header if c not in want]
        if extra:
            raise InputError(p, 1, f"unexpected column(s) {', '.join(extra)} (expected {','.join(want)})")
        idx = [header.index(c) for c in want]
        rows = []
        prev_t = -math.inf
        for row in rd:
            line = rd.line_num
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise InputError(p, line, f"{len(row)} fields, header has {len(header)}")
            vals = []
            for name, j in zip(want, idx):
                try:
                    v = float(row[j])
                except ValueError:
                    raise InputError(p, line, f"{name}: not a number: {row[j]!r}") from None
                if not math.isfinite(v):
                    raise InputError(p, line, f"{name}: must be finite, got {row[j].strip()}")
                vals.append(v)
            if not vals[0] > prev_t:
                raise InputError(p, line, f"time_s must increase strictly ({vals[0]!r} after {prev_t!r})")
            prev_t = vals[0]
            rows.append(vals)
            if lines_out is not None:
                lines_out.append(line)
    if not rows:
        raise InputError(p, 2, "no data rows")
    a = np.array(rows, dtype=float)
    return a[:, 0].copy(), np.ascontiguousarray(a[:, 1:])


def replay(sat: SatelliteConfig, t: np.ndarray, u: np.ndarray, max_step_s: float = 0.01,
           world=None) -> np.ndarray:
    """States (K, 6 + N) at the input times; row 0 is the initial state; each row's torques
    held over its interval. Without ``world``: the truth of ``sat`` alone
    (:func:`ground.world.truth`, no effects). With a :class:`ground.world.World`: its truth,
    stepped to each row's time first (the orbit and the truth effects there: gravity gradient,
    disturbance torques, friction, imbalance), as MIL and SIL step it each period."""
    if world is None:
        prop, _ = truth(sat, max_step_s)
    else:
        prop = world.prop
    out = np.empty((t.shape[0], 6 + prop.n))
    out[0] = prop.x
    for k in range(1, t.shape[0]):
        if world is not None:
            world.step(t[k - 1])
        prop.m[:] = u[k - 1]
        prop.step(t[k] - t[k - 1])
        out[k] = prop.x
    return out


def output_header(n: int) -> list[str]:
    return (["time_s", "wx_rad_s", "wy_rad_s", "wz_rad_s", "mrp1", "mrp2", "mrp3"]
            + [f"Omega{i + 1}_rad_s" for i in range(n)])


def write_states(path: str | Path, t: np.ndarray, x: np.ndarray) -> None:
    """Write atomically (temp file + rename): a failure leaves nothing behind."""
    n = x.shape[1] - 6
    with atomic_output(path, newline="") as fh:
        fh.write(",".join(output_header(n)) + "\n")
        np.savetxt(fh, np.column_stack([t, x]), delimiter=",", fmt="%.17g")


def main(argv: list[str]) -> int:
    from flightsw.cli import HelpFormatter
    ap = argparse.ArgumentParser(prog="groundsim replay", description=__doc__.split("\n\n")[1],
                                 formatter_class=HelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--satellite", help="the satellite YAML (format: ground/satellite.py): its truth alone")
    src.add_argument("--scenario", help="a shipped scenario's name or a scenario YAML: its world (satellite, "
                                        "truth effects, orbit)")
    ap.add_argument("--torques", required=True, help="recorded wheel torques, CSV (time_s, u1..uN in N·m)")
    ap.add_argument("--out", required=True, help="the propagated states, CSV")
    ap.add_argument("--max-step", type=float, default=None,
                    help="largest RK4 sub-step, s (default 0.01; with --scenario, its max_step_s)")
    args = ap.parse_args(argv)
    if args.max_step is not None and not (math.isfinite(args.max_step) and args.max_step > 0):
        print("error: --max-step must be > 0 and finite", file=sys.stderr)
        return 2
    lines: list[int] = []
    world = None
    try:
        if args.scenario is not None:
            from dataclasses import replace
            from ground.scenario import load_scenario
            from ground.world import World
            sc = load_scenario(args.scenario)
            if args.max_step is not None:
                sc = replace(sc, file=replace(sc.file, max_step_s=args.max_step))
            sat = sc.satellite
            # the recorded torque is what each wheel delivered, its friction included: the
            # truth's wheel friction is not applied a second time
            world = World(sc, sc.file.control_period_s, absorb_wheel_friction=True)
        else:
            sat = load_satellite(args.satellite)
        max_step = args.max_step if args.max_step is not None else 0.01
        t, u = read_torques(args.torques, sat.n_wheels, lines)
    except (ConfigError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out_parent = Path(args.out).resolve().parent
    if not out_parent.is_dir():
        print(f"error: {args.out}: directory {out_parent} does not exist", file=sys.stderr)
        return 2
    x = replay(sat, t, u, max_step, world)
    bad = np.flatnonzero(~np.all(np.isfinite(x), axis=1))
    if bad.size:
        k = int(bad[0])          # the state at row k came from the torques of row k - 1
        print(f"error: {InputError(args.torques, lines[k - 1], f'the torques of this row (held from t = {t[k - 1]:g} to {t[k]:g} s, max |u| = {float(np.max(np.abs(u[k - 1]))):.3g} N m) drive the state out of the floating-point range: not a recorded torque')}",
              file=sys.stderr)
        return 2
    write_states(args.out, t, x)
    print(f"{args.out}: {t.shape[0]} rows, {sat.n_wheels} wheels, t = {t[0]:g} .. {t[-1]:g} s")
    return 0
