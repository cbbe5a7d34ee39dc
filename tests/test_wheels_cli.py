"""flightsw wheels scan|test against the emulator (the rwhil-emulated interface, real files)."""
import json
import uuid

import yaml

from flightsw import wheels_cli
from flightsw.config import load_flight_config


def _cfg(tmp_path, effects=(), preset="ideal"):
    truth = tmp_path / f"truth-{uuid.uuid4().hex[:6]}.yaml"
    truth.write_text(yaml.safe_dump({"preset": preset, "effects": list(effects)}))
    f = tmp_path / f"flightsw-{uuid.uuid4().hex[:6]}.yaml"
    f.write_text(yaml.safe_dump({"can": {"interface": "rwhil-emulated", "channel": "cli-" + uuid.uuid4().hex,
                                         "options": {"truth": str(truth)}},
                                 "logging": {"dir": str(tmp_path)}}))
    return f


def test_scan_default_finds_all_nodes(capsys):
    assert wheels_cli.main(["scan", "--json", "--interface", "rwhil-emulated"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["node"] for r in rows] == [1, 2, 3, 4] and all(r["answers"] for r in rows)
    assert all(r["vendor_id"] == 0xFB for r in rows)           # maxon's CiA vendor id
    assert all(r["state"] == "SWITCH_ON_DISABLED" for r in rows)


def test_scan_silenced_node_reported_missing(tmp_path):
    from flightsw.clock import WallClock
    cfg = load_flight_config(_cfg(tmp_path, preset="ec60_flat"))
    clock = WallClock()
    bus, emu = wheels_cli._open(cfg, clock)
    try:
        emu.set_silent(3)
        drv = wheels_cli._driver(cfg, bus, clock, "velocity", emu.poll, 0.05)
        rows = wheels_cli.scan_nodes(drv, 0.2)
    finally:
        bus.shutdown(); emu.bus.shutdown()
    assert [r["answers"] for r in rows] == [True, True, False, True]
    assert "no boot-up" in rows[2]["error"]


def test_velocity_test_clean_small_error_and_delay_larger(tmp_path):
    out1, out2 = tmp_path / "clean", tmp_path / "delay"
    assert wheels_cli.main(["test", "--config", str(_cfg(tmp_path)), "--profile", "velocity",
                            "--out", str(out1)]) == 0
    clean = json.loads((out1 / "wheels_test.json").read_text())
    assert (out1 / "wheels_test.png").stat().st_size > 1000 and (out1 / "wheels_test.csv").exists()
    assert max(clean["rms_error_rad_s"]) < 0.5      # rpm quantisation of the readout (~0.1 rad/s)
    cfg2 = _cfg(tmp_path, effects=[{"name": "transport_delay", "parameters": {"delay_s": 0.03}}])
    assert wheels_cli.main(["test", "--config", str(cfg2), "--profile", "velocity", "--out", str(out2)]) == 0
    delayed = json.loads((out2 / "wheels_test.json").read_text())
    assert min(delayed["rms_error_rad_s"]) > 3 * max(clean["rms_error_rad_s"])


def test_torque_test_clean_vs_torque_scale(tmp_path):
    s0 = wheels_cli.run_test(load_flight_config(_cfg(tmp_path)), "torque", tmp_path / "t0")
    s1 = wheels_cli.run_test(load_flight_config(_cfg(tmp_path, effects=[
        {"name": "torque_scale", "parameters": {"scale": 0.8}}])), "torque", tmp_path / "t1")
    # independent: a 20 % weaker motor misses 20 % of the 0.02/J*0.5 = 123 rad/s swing
    assert max(s0["rms_error_rad_s"]) < 2.0
    assert min(s1["max_abs_error_rad_s"]) > 0.15 * 0.02 / 8.1e-5 * 0.5
