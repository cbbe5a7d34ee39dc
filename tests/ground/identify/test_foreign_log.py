"""`groundsim identify --columns MAP.yaml`: logs in another tool's convention.

A log of an independent truth model (truth_models.py) is rewritten here as another tool would
have written it: its own column names and order, extra columns, milliseconds, degrees per
second, rpm, mN·m with the other sign, kilometres, a scalar-last quaternion of the inverse
rotation (from the MRP by the textbook formula, not by the tool's conversion), semicolons or
spaces, comment lines. Identified through a column map, it must give what the log in
identify's own format gives; a map that does not fit the log must say where.
"""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import truth_models as tm  # noqa: E402

from ground.identify.cli import identify, main  # noqa: E402
from ground.identify.columns import load_column_map  # noqa: E402
from ground.identify.logs import LogError, read_spacecraft_log  # noqa: E402

RPM = 60.0 / (2.0 * math.pi)
DEG = 180.0 / math.pi


def _table(path):
    with open(path) as f:
        names = f.readline().strip().split(",")
    return names, np.loadtxt(path, delimiter=",", skiprows=1)


def _mrp_to_quaternion(s):
    """Euler parameters (β0, β1..3) of an MRP: β0 = (1 − σ²)/(1 + σ²), β_i = 2σ_i/(1 + σ²)."""
    ss = (s * s).sum(axis=1, keepdims=True)
    return np.hstack([(1 - ss) / (1 + ss), 2 * s / (1 + ss)])


def _spacecraft_foreign(native, foreign):
    names, d = _table(native)
    c = {n: d[:, i] for i, n in enumerate(names)}
    q = _mrp_to_quaternion(np.column_stack([c["mrp1"], c["mrp2"], c["mrp3"]]))
    q[:, 1:] *= -1.0                                    # the inverse rotation: [NB]
    q *= np.where(np.arange(len(q))[:, None] % 2 == 0, 1.0, -1.0)   # ±q: the same rotation
    cols = {"sample": np.arange(len(d)), "t_ms": c["time_s"] * 1e3}
    for i in range(4, 0, -1):                          # wheels in reverse order, torque sign flipped
        cols[f"rw{i}_rpm"] = c[f"Omega{i}_rad_s"] * RPM
        cols[f"Tmot{i}_mNm"] = -c[f"u{i}_Nm"] * 1e3
    cols.update({"p_dps": c["wx_rad_s"] * DEG, "q_dps": c["wy_rad_s"] * DEG, "r_dps": c["wz_rad_s"] * DEG,
                 "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3], "qw": q[:, 0],
                 "X_km": c["r_x_m"] / 1e3, "Y_km": c["r_y_m"] / 1e3, "Z_km": c["r_z_m"] / 1e3,
                 "mode": np.ones(len(d))})
    with open(foreign, "w") as f:
        f.write("# exported by another simulator\n# units: see the column names\n")
        f.write(";".join(cols) + "\n")
        for k in range(len(d)):
            if k == 100:
                f.write("# a note in the middle of the data\n")
            f.write(";".join(f"{cols[n][k]:.15g}" for n in cols) + "\n")


SC_MAP = """columns:
  delimiter: ";"
  comment: "#"
  time: {column: t_ms, unit: ms}
  body_rate: {columns: [p_dps, q_dps, r_dps], unit: deg/s}
  attitude: {columns: [qx, qy, qz, qw], form: quaternion_scalar_last, rotation: NB}
  wheel_speed: {columns: [rw1_rpm, rw2_rpm, rw3_rpm, rw4_rpm], unit: rpm}
  wheel_torque: {columns: [Tmot1_mNm, Tmot2_mNm, Tmot3_mNm, Tmot4_mNm], unit: mN*m, scale: -1}
  position: {columns: [X_km, Y_km, Z_km], unit: km}
"""


@pytest.mark.slow
def test_spacecraft_log_of_another_tool_gives_the_same_identification(tmp_path):
    native, foreign, model, cmap = (tmp_path / "native.csv", tmp_path / "foreign.txt",
                                    tmp_path / "model.yaml", tmp_path / "map.yaml")
    tm.spacecraft_log(native, duration_s=600.0, seed=4, coulomb=[0.0, 3e-4, 0.0, 0.0])
    tm.spacecraft_model(model)
    _spacecraft_foreign(native, foreign)
    cmap.write_text(SC_MAP)
    # read: the same quantities in identify's form (the attitude through the quaternion)
    la = read_spacecraft_log(native, 4)
    lb = read_spacecraft_log(foreign, 4, load_column_map(cmap))
    for x, y, tol in ((la.t_s, lb.t_s, 1e-9), (la.omega_rad_s, lb.omega_rad_s, 1e-15),
                      (la.mrp, lb.mrp, 1e-12), (la.Omega_rad_s, lb.Omega_rad_s, 1e-11),
                      (la.u_Nm, lb.u_Nm, 1e-16), (la.r_m, lb.r_m, 1e-6)):
        np.testing.assert_allclose(y, x, rtol=0, atol=tol)
    assert np.abs(la.mrp).max() > 0.1                  # the attitude moved: the check means something
    a = identify(native, model)
    b = identify(foreign, model, tmp_path / "out", columns=cmap)
    assert [(e["name"], e["wheel"]) for e in a["effects"]] == [("coulomb_friction", 2)]
    assert [(e["name"], e["wheel"]) for e in b["effects"]] == [("coulomb_friction", 2)]
    pa, pb = a["effects"][0]["parameters"]["torque_Nm"], b["effects"][0]["parameters"]["torque_Nm"]
    assert abs(pa - 3e-4) < 0.02 * 3e-4
    assert abs(pb - pa) < 1e-6 * pa
    np.testing.assert_allclose(b["health"], a["health"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(a["health"], [1.0, 1.0, 0.5, 1.0], atol=0.01)
    assert b["columns"] == str(cmap) and (tmp_path / "out" / "identification.json").exists()


def test_wheel_log_of_another_tool_gives_the_same_identification(tmp_path):
    native, foreign, model, cmap = (tmp_path / "native.csv", tmp_path / "foreign.dat",
                                    tmp_path / "model.yaml", tmp_path / "map.yaml")
    tm.wheel_log(native, "velocity", {2: {"coulomb": 1e-3}}, n_wheels=2, duration_s=200.0, seed=3)
    tm.wheel_model(model, "velocity")
    names, d = _table(native)
    c = {n: d[:, i] for i, n in enumerate(names)}
    with open(foreign, "w") as f:              # whitespace-separated, rpm and mA, its own names
        f.write("time   i2_mA   w2_rpm   ref2_rpm   i1_mA   w1_rpm   ref1_rpm\n")
        for k in range(len(d)):
            f.write("  ".join(f"{x:.15g}" for x in (
                c["time_s"][k], c["rw2_current_A"][k] * 1e3, c["rw2_velocity_rad_s"][k] * RPM,
                c["rw2_cmd_velocity_rad_s"][k] * RPM, c["rw1_current_A"][k] * 1e3,
                c["rw1_velocity_rad_s"][k] * RPM, c["rw1_cmd_velocity_rad_s"][k] * RPM)) + "\n")
    cmap.write_text("""columns:
  delimiter: whitespace
  time: {column: time, unit: s}
  wheels:
    - {command: ref1_rpm, velocity: w1_rpm, current: i1_mA}
    - {command: ref2_rpm, velocity: w2_rpm, current: i2_mA}
  command: {unit: rpm}
  velocity: {unit: rpm}
  current: {unit: mA}
""")
    a = identify(native, model)
    b = identify(foreign, model, columns=cmap)
    assert [(e["name"], e["wheel"]) for e in a["effects"]] == [("coulomb_friction", 2)]
    assert [(e["name"], e["wheel"]) for e in b["effects"]] == [("coulomb_friction", 2)]
    pa, pb = a["effects"][0]["parameters"]["torque_Nm"], b["effects"][0]["parameters"]["torque_Nm"]
    assert abs(pa - 1e-3) < 0.05 * 1e-3 and abs(pb - pa) < 1e-6 * pa
    # the map's command unit against the model's command mode
    tm.wheel_model(model, "current")
    with pytest.raises(LogError, match="unit of angular rate .velocity mode., the model's command_mode is 'current'"):
        identify(foreign, model, columns=cmap)


def _exit(argv, capsys):
    rc = main(argv)
    return rc, capsys.readouterr().err


def test_a_map_that_does_not_fit_the_log_says_where(tmp_path, capsys):
    native, model, cmap = tmp_path / "native.csv", tmp_path / "model.yaml", tmp_path / "map.yaml"
    tm.spacecraft_log(native, duration_s=30.0, seed=1)
    tm.spacecraft_model(model)
    out = tmp_path / "out"
    # identify's own format read as if it were another tool's, with a column it lacks
    cmap.write_text(SC_MAP.replace('delimiter: ";"', 'delimiter: ","'))
    rc, err = _exit([str(native), "--model", str(model), "--out", str(out), "--columns", str(cmap)], capsys)
    assert rc == 2 and "missing column 't_ms' named by the column map" in err and f"{native}:1" in err
    cmap.write_text(SC_MAP.replace("unit: deg/s", "unit: degrees"))
    rc, err = _exit([str(native), "--model", str(model), "--out", str(out), "--columns", str(cmap)], capsys)
    assert rc == 2 and "columns.body_rate.unit" in err and "'degrees' is not a unit of rate" in err
    assert "deg/s" in err
    cmap.write_text(SC_MAP.replace("form: quaternion_scalar_last", "form: euler_321"))
    rc, err = _exit([str(native), "--model", str(model), "--out", str(out), "--columns", str(cmap)], capsys)
    assert rc == 2 and "columns.attitude.form" in err and "quaternion_scalar_first" in err
    cmap.write_text(SC_MAP.replace("unit: km}", "unit: km, scael: 2}"))
    rc, err = _exit([str(native), "--model", str(model), "--out", str(out), "--columns", str(cmap)], capsys)
    assert rc == 2 and "columns.position.scael" in err and "unknown key" in err
    cmap.write_text("columns:\n  time: {column: time_s}\n  wheels:\n"
                    "    - {command: a, velocity: b, current: c}\n")
    rc, err = _exit([str(native), "--model", str(model), "--out", str(out), "--columns", str(cmap)], capsys)
    assert rc == 2 and "describes a wheel log, the model is spacecraft-level" in err
    cmap.write_text(SC_MAP.replace(", rw4_rpm]", "]").replace(", Tmot4_mNm]", "]"))
    rc, err = _exit([str(native), "--model", str(model), "--out", str(out), "--columns", str(cmap)], capsys)
    assert rc == 2 and "names 3 wheel speeds and torques, the model has 4 wheels" in err
    cmap.write_text(SC_MAP.replace("rw3_rpm, rw4_rpm]", "rw3_rpm, rw3_rpm]"))
    rc, err = _exit([str(native), "--model", str(model), "--out", str(out), "--columns", str(cmap)], capsys)
    assert rc == 2 and "column 'rw3_rpm' is already named for wheel_speed" in err
    # a foreign log: a spreadsheet's BOM and CRLF are read; a quaternion that is not one is refused
    fdir = tmp_path / "f"
    fdir.mkdir()
    _spacecraft_foreign(native, fdir / "good.txt")
    text = (fdir / "good.txt").read_text()
    (fdir / "bom.txt").write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
    cmap.write_text(SC_MAP)
    la = read_spacecraft_log(fdir / "good.txt", 4, load_column_map(cmap))
    lb = read_spacecraft_log(fdir / "bom.txt", 4, load_column_map(cmap))
    np.testing.assert_array_equal(la.mrp, lb.mrp)
    lines = text.split("\n")
    f = lines[5].split(";")
    hdr = lines[2].split(";")
    f[hdr.index("qw")] = "0"                        # line 6 of the file: |q| no longer 1
    lines[5] = ";".join(f)
    (fdir / "badq.txt").write_text("\n".join(lines))
    rc, err = _exit([str(fdir / "badq.txt"), "--model", str(model), "--out", str(out), "--columns", str(cmap)],
                    capsys)
    assert rc == 2 and "badq.txt:6" in err and "norm" in err and "(column qx)" in err
    # the header commented out: the first line left is data, and the message says so
    (fdir / "nohdr.txt").write_text("# " + text.split("\n", 3)[3])
    rc, err = _exit([str(fdir / "nohdr.txt"), "--model", str(model), "--out", str(out), "--columns", str(cmap)],
                    capsys)
    assert rc == 2 and "is the header commented out?" in err, err
    # a log in another convention without a map: the message points at --columns
    foreign = tmp_path / "f.csv"
    foreign.write_text("t,p,q,r\n0,0,0,0\n")
    rc, err = _exit([str(foreign), "--model", str(model), "--out", str(out)], capsys)
    assert rc == 2 and "--columns MAP.yaml" in err
    assert not out.exists()                          # nothing written on bad input
