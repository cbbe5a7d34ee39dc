"""``groundsim replay`` (ground/replay.py) against its docstring.

Promises checked, each against a computation of the test's own:
- OUT.csv has, at each input time, ``time_s,wx..wz,mrp1..3,Omega1..N``; row 0 is the satellite
  file's initial state at the first input time (whatever that time is);
- u is the torque of each wheel on the body, held from its row's time until the next row's
  (the last row's torques act on nothing; a row changes only the states after it);
- "exact": every interval is integrated on its own in equal sub-steps <= ``--max-step``, so
  the result agrees with scipy's DOP853 restarted at every row to 1e-10, the wheel speeds with
  the closed form Omega(t_k) = Omega(0) - sum u dt / J_RW, and the inertial momentum (no
  external torque) is conserved;
- bad input of every kind the docstring lists is exit 2 with the file, the line and the
  reason, before anything is written: no output file, and an existing OUT.csv is left as it was.

(The replay tests that tests/ground/test_models.py held, a looser DOP853 comparison and four
of the bad-input cases below, were folded in here; tests/e2e/test_careless_input.py keeps the
careless-input cases through the console script.)
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ground import replay as rp
from ground.satellite import load_satellite

ROOT = Path(__file__).resolve().parents[2]
SAT = ROOT / "ground" / "scenarios" / "satellite-journal.yaml"
N = 4
HEADER = "time_s,u1_Nm,u2_Nm,u3_Nm,u4_Nm\n"


def write_torques(path: Path, t, u) -> Path:
    with open(path, "w") as fh:
        fh.write(HEADER)
        for k in range(len(t)):
            fh.write(",".join(repr(float(v)) for v in [t[k], *u[k]]) + "\n")
    return path


def read_out(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def run_main(tmp_path, torques: Path, *extra, out: Path | None = None):
    out = out or tmp_path / "out.csv"
    rc = rp.main(["--satellite", str(SAT), "--torques", str(torques), "--out", str(out), *extra])
    return rc, out


def _rhs(t, x, u, J, G, jrw):
    """The docstring's equations of motion (ground/dynamics.py), no effects."""
    w, s, Om = x[0:3], x[3:6], x[6:]
    S = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    H = J @ w + jrw * G @ Om
    B = (1 - s @ s) * np.eye(3) + 2 * S + 2 * np.outer(s, s)
    return np.concatenate([np.linalg.solve(J, -np.cross(w, H) + G @ u), 0.25 * B @ w, -u / jrw])


def momentum_N(x, J, G, jrw):
    s = x[3:6]
    ss = s @ s
    S = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    C = np.eye(3) + (8 * S @ S - 4 * (1 - ss) * S) / (1 + ss) ** 2        # [BN]
    return C.T @ (J @ x[0:3] + jrw * G @ x[6:])


@pytest.fixture(scope="module")
def profile():
    """Irregular row times (intervals not multiples of the 0.01 s sub-step, some shorter than
    it), a start time that is not 0, and torques that change sign between rows."""
    rng = np.random.default_rng(7)
    dt = np.r_[rng.uniform(0.003, 0.4, 60), 0.0137, 0.0071, 1.23456]
    t = 100.0 + np.cumsum(np.r_[0.0, dt])
    u = 2e-3 * np.sign(rng.normal(size=(t.size, N))) * rng.uniform(0.2, 1.0, size=(t.size, N))
    return t, u


@pytest.fixture(scope="module")
def replayed(tmp_path_factory, profile):
    """(header, table) of OUT.csv for the profile, through main() as the console script runs it."""
    tmp = tmp_path_factory.mktemp("replay")
    t, u = profile
    rc, out = run_main(tmp, write_torques(tmp / "in.csv", t, u))
    assert rc == 0
    return read_out(out)


def satellite():
    sat = load_satellite(SAT)
    return sat, sat.J(), sat.G(), sat.wheels.inertia_kg_m2


def test_output_layout_and_first_row_is_the_initial_state(profile, replayed):
    t, u = profile
    header, got = replayed
    assert header == ["time_s", "wx_rad_s", "wy_rad_s", "wz_rad_s", "mrp1", "mrp2", "mrp3"] + [
        f"Omega{i + 1}_rad_s" for i in range(N)]
    assert got.shape == (t.size, 7 + N)
    np.testing.assert_array_equal(got[:, 0], t)                 # at each input time, exactly
    np.testing.assert_array_equal(got[0, 1:], satellite()[0].initial_state())


def test_agrees_with_dop853_restarted_at_every_row(profile, replayed):
    from scipy.integrate import solve_ivp
    t, u = profile
    got = replayed[1][:, 1:]
    sat, J, G, jrw = satellite()
    x = sat.initial_state()
    ref = [x.copy()]
    for k in range(1, t.size):
        sol = solve_ivp(_rhs, (t[k - 1], t[k]), x, args=(u[k - 1], J, G, jrw), method="DOP853",
                        rtol=1e-13, atol=1e-16)
        x = sol.y[:, -1]
        ref.append(x.copy())
    ref = np.array(ref)
    assert np.abs(ref[:, 3:6]).max() < 1.0          # no MRP shadow switch to compare through
    scale = np.abs(ref).max(axis=0)                  # per state component
    # (a torque held across a row boundary for one 0.01 s sub-step would put omega off by
    # ~0.01 s * 2e-3 N m / 0.43 kg m^2 = 5e-5 rad/s, some 1e-3 of its scale: far above this)
    assert np.max(np.abs(got - ref) / scale) < 1e-10


def test_wheel_speeds_follow_the_held_torques_exactly_and_momentum_is_conserved(profile, replayed):
    t, u = profile
    got = replayed[1][:, 1:]
    sat, J, G, jrw = satellite()
    Om0 = sat.initial_state()[6:]
    closed = Om0 - np.vstack([np.zeros(N), np.cumsum(u[:-1] * np.diff(t)[:, None], axis=0)]) / jrw
    assert np.abs(closed).max() > 10.0              # the wheels did move
    np.testing.assert_allclose(got[:, 6:], closed, rtol=0, atol=1e-9 * np.abs(closed).max())
    H0 = momentum_N(got[0], J, G, jrw)
    for row in got:
        assert np.linalg.norm(momentum_N(row, J, G, jrw) - H0) < 1e-10 * np.linalg.norm(H0)


def test_a_rows_torques_act_only_until_the_next_row(tmp_path, profile, replayed):
    t, u = profile
    a = replayed[1]
    u2 = u.copy()
    u2[-1] = -5e-3                                   # the last row's torques: nothing after them
    _, out_b = run_main(tmp_path, write_torques(tmp_path / "b.csv", t, u2), out=tmp_path / "b-out.csv")
    np.testing.assert_array_equal(read_out(out_b)[1], a)
    k = 30
    u3 = u.copy()
    u3[k] += 1e-3                                    # row k: the states from t[k + 1] on
    _, out_c = run_main(tmp_path, write_torques(tmp_path / "c.csv", t, u3), out=tmp_path / "c-out.csv")
    c = read_out(out_c)[1]
    np.testing.assert_array_equal(c[:k + 1], a[:k + 1])
    assert np.all(c[k + 1:, 7:] != a[k + 1:, 7:])


def test_sub_steps_are_equal_and_no_longer_than_max_step(profile):
    """replay() against a plain RK4 written here with ceil(dt / h) equal sub-steps per row."""
    t, u = profile
    sat, J, G, jrw = satellite()
    for h in (0.01, 0.05):
        got = rp.replay(sat, t, u, max_step_s=h)
        x = sat.initial_state()
        ref = [x.copy()]
        for k in range(1, t.size):
            dt = t[k] - t[k - 1]
            nsub = max(1, int(np.ceil(dt / h - 1e-9)))
            hs = dt / nsub
            assert hs <= h * (1 + 1e-12)
            for _ in range(nsub):
                f = lambda y: _rhs(0.0, y, u[k - 1], J, G, jrw)   # noqa: E731
                k1 = f(x); k2 = f(x + hs / 2 * k1); k3 = f(x + hs / 2 * k2); k4 = f(x + hs * k3)
                x = x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            ref.append(x.copy())
        ref = np.array(ref)
        scale = np.abs(ref).max(axis=0)
        assert np.max(np.abs(got - ref) / scale) < 1e-12, h


# --------------------------------------------------------------------------------------------
# bad input: exit 2, file:line: reason, nothing written
# --------------------------------------------------------------------------------------------

GOOD = HEADER + "0,0,0,0,0\n0.1,1e-3,0,0,0\n"


@pytest.mark.parametrize("body, line, words", [
    (b"", 1, "empty file"),
    (HEADER.encode(), 2, "no data rows"),
    (b"time_s,u1_Nm,u2_Nm,u3_Nm\n0,0,0,0\n", 1, "missing column(s) u4_Nm"),
    (b"time_s,u1_Nm,u2_Nm,u3_Nm,u4_Nm,u5_Nm\n0,0,0,0,0,0\n", 1, "unexpected column(s) u5_Nm"),
    ((HEADER + "0,0,0,0,0\n0.1,0,0,0\n").encode(), 3, "4 fields, header has 5"),
    ((HEADER + "0,0,0,0,0\n0.1,0,abc,0,0\n").encode(), 3, "u2_Nm: not a number: 'abc'"),
    ((HEADER + "0,0,0,0,0\n0.1,0,0,nan,0\n").encode(), 3, "u3_Nm: must be finite, got nan"),
    ((HEADER + "0,0,0,0,0\n0.1,0,0,0,-inf\n").encode(), 3, "u4_Nm: must be finite, got -inf"),
    ((HEADER + "inf,0,0,0,0\n").encode(), 2, "time_s: must be finite"),
    ((HEADER + "0,0,0,0,0\n0.1,0,0,0,0\n0.1,0,0,0,0\n").encode(), 4, "time_s must increase strictly"),
    ((HEADER + "0,0,0,0,0\n0.2,0,0,0,0\n0.1,0,0,0,0\n").encode(), 4, "time_s must increase strictly"),
    (HEADER.encode() + b"0,0,0,0,0\n0.1,\xff,0,0,0\n", 3, "not UTF-8 text (byte 0xff"),
    ((HEADER + "0,0,0,0,0\n0.1,1e300,0,0,0\n0.2,0,0,0,0\n").encode(), 3, "floating-point range"),
])
def test_bad_torques_exit_2_naming_file_and_line_and_write_nothing(tmp_path, capsys, body, line, words):
    src = tmp_path / "in.csv"
    src.write_bytes(body)
    out = tmp_path / "out.csv"
    rc, _ = run_main(tmp_path, src, out=out)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"error: {src}:{line}: " in err and words in err, err
    assert not out.exists() and sorted(tmp_path.iterdir()) == [src]     # not even a temporary file
    # an existing OUT.csv is not touched by a failed run
    out.write_text("previous result\n")
    rc, _ = run_main(tmp_path, src, out=out)
    assert rc == 2 and out.read_text() == "previous result\n"


def test_bad_arguments_and_files_exit_2(tmp_path, capsys):
    src = tmp_path / "in.csv"
    src.write_text(GOOD)
    for bad in ("0", "-0.01", "nan"):
        rc, out = run_main(tmp_path, src, "--max-step", bad)
        assert rc == 2 and "--max-step must be > 0" in capsys.readouterr().err and not out.exists()
    rc, out = run_main(tmp_path, tmp_path / "missing.csv")
    err = capsys.readouterr().err
    assert rc == 2 and f"{tmp_path / 'missing.csv'}: cannot read" in err and not out.exists()
    rc, out = run_main(tmp_path, src, out=tmp_path / "no-such-dir" / "out.csv")
    err = capsys.readouterr().err
    assert rc == 2 and "does not exist" in err and not (tmp_path / "no-such-dir").exists()
    rc = rp.main(["--satellite", str(tmp_path / "nosat.yaml"), "--torques", str(src),
                  "--out", str(tmp_path / "out.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "nosat.yaml" in err and not (tmp_path / "out.csv").exists()
    # a satellite with other wheels than the file's columns: the columns it expects are named
    sat6 = ROOT / "ground" / "scenarios" / "satellite-journal-6rw.yaml"
    rc = rp.main(["--satellite", str(sat6), "--torques", str(src), "--out", str(tmp_path / "out.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "missing column(s) u5_Nm, u6_Nm" in err and "6 wheels" in err


def test_console_script_exit_codes_and_summary_line(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text(GOOD)
    out = tmp_path / "out.csv"
    cmd = [sys.executable, "-m", "ground.cli", "replay", "--satellite", str(SAT), "--torques", str(src)]
    r = subprocess.run(cmd + ["--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"{out}: 2 rows, 4 wheels, t = 0 .. 0.1 s"
    src.write_text(HEADER + "0,0,0,0,0\n0.1,0,x,0,0\n")
    r = subprocess.run(cmd + ["--out", str(tmp_path / "out2.csv")], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr and f"{src}:3: u2_Nm: not a number" in r.stderr


def test_a_mil_runs_torques_replay_to_its_attitude_in_the_scenarios_world(tmp_path):
    """``--scenario``: the torques a MIL run delivered (its u_body, row k + 1 = the period from
    t_k) replayed in the scenario's world give back the run's attitude and wheel speeds; the
    satellite alone (no gravity gradient) does not."""
    import dataclasses
    from ground.mil import run_mil
    from ground.scenario import load_scenario
    from ground.timeseries import columns
    sc = load_scenario("journal-case1-gravity-gradient")
    sc = dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=300.0))
    res = run_mil(sc, quiet=True)
    cols = columns(N)
    d = res.ts.data[:res.ts.rows]
    t = d[:, cols.index("time_s")]
    u_body = d[:, [cols.index(f"u_body{i + 1}_Nm") for i in range(N)]]
    u = np.vstack([u_body[1:], np.zeros((1, N))])      # held over [t_k, t_k+1): row k + 1's
    torques = write_torques(tmp_path / "in.csv", t, u)
    sigma = d[:, [cols.index(f"sigma_BN{j}") for j in (1, 2, 3)]]
    Omega = d[:, [cols.index(f"Omega{i + 1}_rad_s") for i in range(N)]]
    errs = {}
    for how in (["--scenario", "journal-case1-gravity-gradient"], ["--satellite", str(SAT)]):
        out = tmp_path / f"out{len(errs)}.csv"
        assert rp.main([*how, "--torques", str(torques), "--out", str(out)]) == 0
        _, x = read_out(out)
        errs[how[0]] = (np.max(np.abs(x[:, 4:7] - sigma)), np.max(np.abs(x[:, 7:] - Omega)))
    s_err, w_err = errs["--scenario"]
    assert s_err < 1e-9 and w_err < 1e-6, errs
    # the gravity-gradient torque over 300 s moves the attitude well beyond that
    assert errs["--satellite"][0] > 1e3 * max(s_err, 1e-12), errs
