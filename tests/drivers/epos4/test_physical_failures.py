"""Physically induced wheel failures against the running emulator.

Real python-can virtual bus, our EPOS4 driver in current mode (CST), the emulator built from a
real truth file with scheduled events, its truth log read back from disk. Each kind's delivered
torque is checked against the law written out here from the truth parameters (not from the
emulator's code), and what the driver reports against what an EPOS4 shows.
"""
import uuid

import can
import numpy as np
import yaml

from flightsw.clock import LockstepClock
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.driver import Epos4Driver
from ground.drives.epos4.emulator import Epos4Emulator
from ground.drives.epos4.truth import read_truth_log

IDS = [1, 2, 3, 4]
KT = 0.0525            # EC 60 flat nominal torque constant (N m/A)
DEADBAND_A = 0.3       # ec60_flat preset
COULOMB_NM = 2e-4
VISCOUS = 1e-7
RATED_NM = 0.1         # the driver's default rated torque (0x6076): the CST command unit
T_EVENT = 1.0
I_CMD = np.array([1.0, 1.0, 1.0, 1.0])


def _run(tmp_path, events, i_cmd=I_CMD, duration_s=3.0, sdo_writes=()):
    """``sdo_writes``: (t_s, node id, index, sub, value) the master writes by SDO mid-run."""
    log = tmp_path / "truth.csv"
    truth = {"preset": "ec60_flat", "truth_log": str(log), "seed": 3,
             "nodes": [{"node_id": n, "initial_speed_rad_s": 50.0} for n in IDS],
             "events": events}
    path = tmp_path / "truth.yaml"
    path.write_text(yaml.safe_dump(truth))
    clk = LockstepClock.manual(0.0)
    ch = "pf-" + uuid.uuid4().hex
    eb, mb = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    emu = Epos4Emulator.from_file(eb, IDS, clk, path)
    drv = Epos4Driver(mb, IDS, clk, mode="current", torque_constant_Nm_per_A=KT, pump=emu.poll)
    seen = []
    try:
        drv.bring_up()
        drv.cmd[:] = i_cmd
        emcy0 = drv.emcy_count.copy()
        k = 0
        while k * 0.05 < duration_s:
            k += 1
            t = k * 0.05
            clk.advance_to(t); clk.wait_until(t)
            for (tw, nid, index, sub, value) in sdo_writes:
                if t - 0.05 < tw <= t:
                    drv.sdo_write(IDS.index(nid), index, sub, value)
            drv.cycle(clk.now()); emu.step(clk.now())
            seen.append((t, drv.statusword.copy(), drv.state.copy(), drv.available.copy()))
        emcy = drv.emcy_count - emcy0
    finally:
        emu.close()
        mb.shutdown()
    return read_truth_log(log), seen, emcy


def _i_applied(i_cmd):
    """The current the drive applies: the CST per-mille command (our unit), back to amperes."""
    pm = np.round(np.asarray(i_cmd) * KT / RATED_NM * 1000.0)
    return pm * RATED_NM / 1000.0 / KT


def _law(i_A, omega, scale=1.0, limit_A=5.0, drag_Nm=0.0, drag_b=0.0, power=True):
    """Torque the wheel puts on the body, u = -J Omega_dot = -(motor - friction)."""
    i = np.clip(i_A, -limit_A, limit_A)
    i = np.sign(i) * np.maximum(np.abs(i) - DEADBAND_A, 0.0)
    motor = scale * KT * i if power else 0.0 * i
    friction = (COULOMB_NM + drag_Nm) * np.sign(omega) + (VISCOUS + drag_b) * omega
    return -(motor - friction)


def _mid(log, n):
    """Rotor speed in the middle of each SYNC period (the log holds it at the period's end)."""
    om = log[f"omega_{n}"]
    return np.concatenate([[om[0]], 0.5 * (om[1:] + om[:-1])])


def _after(log, t0=T_EVENT + 0.1):
    return log["t_s"] > t0


def test_torque_constant_loss(tmp_path):
    log, seen, emcy = _run(tmp_path, [{"at_s": T_EVENT, "node_id": 3, "kind": "torque_constant_loss",
                                       "fraction": 0.5}])
    m = _after(log)
    b = (log["t_s"] > 0.3) & (log["t_s"] < T_EVENT - 0.05)
    ia = _i_applied(I_CMD)
    for n in IDS:
        tau = log[f"tau_body_{n}"]
        om = _mid(log, n)
        before = _law(ia[n - 1], om[b])
        np.testing.assert_allclose(tau[b], before, atol=2e-5)
        after = _law(ia[n - 1], om[m], scale=0.5 if n == 3 else 1.0)
        np.testing.assert_allclose(tau[m], after, atol=2e-5)
    # the wheel delivers about half of its healthy torque (the deadband and friction aside)
    r = np.mean(log["tau_body_3"][m]) / np.mean(log["tau_body_1"][m])
    assert 0.45 < r < 0.52
    assert (emcy == 0).all()                 # a weak magnet raises no error on a drive
    assert seen[-1][3].all()                 # ... and the wheel stays available


def test_current_limit_lowered(tmp_path):
    log, seen, emcy = _run(tmp_path, [{"at_s": T_EVENT, "node_id": 2, "kind": "current_limit",
                                       "limit_A": 0.6}])
    m = _after(log)
    ia = _i_applied(I_CMD)
    tau = log["tau_body_2"][m]
    np.testing.assert_allclose(tau, _law(ia[1], _mid(log, 2)[m], limit_A=0.6), atol=2e-5)
    np.testing.assert_allclose(log["ilim_2"][m], 0.6)
    # statusword bit 11 "internal limit active" on node 2 only, after the event
    sw2_before = [int(s[1]) for t, s, _, _ in seen if 0.3 < t < T_EVENT]
    sw2_after = [int(s[1]) for t, s, _, _ in seen if t > T_EVENT + 0.1]
    assert not any(v & 0x0800 for v in sw2_before)
    assert all(v & 0x0800 for v in sw2_after)
    assert not any(int(s[0]) & 0x0800 for t, s, _, _ in seen)
    assert (emcy == 0).all()
    assert seen[-1][3].all()


def test_current_limit_written_by_sdo_acts_like_the_event(tmp_path):
    """A master's SDO write of 0x3001:02 (what the event stands for) caps the delivered torque too."""
    log, seen, emcy = _run(tmp_path, [], sdo_writes=[(T_EVENT, 2, 0x3001, 2, 600)])
    m = _after(log)
    ia = _i_applied(I_CMD)
    np.testing.assert_allclose(log["tau_body_2"][m], _law(ia[1], _mid(log, 2)[m], limit_A=0.6), atol=2e-5)
    b = (log["t_s"] > 0.3) & (log["t_s"] < T_EVENT - 0.05)
    np.testing.assert_allclose(log["tau_body_2"][b], _law(ia[1], _mid(log, 2)[b]), atol=2e-5)
    assert all(int(s[1]) & 0x0800 for t, s, _, _ in seen if t > T_EVENT + 0.1)
    assert (emcy == 0).all()


def test_drag_no_emcy(tmp_path):
    log, seen, emcy = _run(tmp_path, [{"at_s": T_EVENT, "node_id": 4, "kind": "drag",
                                       "torque_Nm": 5e-3, "coefficient_Nm_s_per_rad": 2e-6}])
    m = _after(log)
    ia = _i_applied(I_CMD)
    tau = log["tau_body_4"][m]
    np.testing.assert_allclose(tau, _law(ia[3], _mid(log, 4)[m], drag_Nm=5e-3, drag_b=2e-6), atol=2e-5)
    assert (emcy == 0).all()                 # a brake is not a drive error: no EMCY
    assert seen[-1][3].all()
    assert all(int(st[3]) == int(State.OPERATION_ENABLED) for t, _, st, _ in seen if t > T_EVENT)


def test_power_stage_off(tmp_path):
    log, seen, emcy = _run(tmp_path, [{"at_s": T_EVENT, "node_id": 1, "kind": "power_stage_off"}])
    m = _after(log)
    tau = log["tau_body_1"][m]
    np.testing.assert_allclose(tau, _law(0.0, _mid(log, 1)[m], power=False), atol=2e-5)
    assert np.all(tau > 0)                   # only friction: the coasting wheel (Ω > 0) decelerates
    last_t, sw, st, av = seen[-1]
    assert int(st[0]) == int(State.SWITCH_ON_DISABLED)      # the state change the driver reports
    assert not int(sw[0]) & 0x0010                           # voltage enabled bit cleared
    assert not av[0] and av[1:].all()
    assert (emcy == 0).all()
    assert np.all(log["state_1"][m] == int(State.SWITCH_ON_DISABLED))
