"""``wheels.on_wheel_lost`` in a real SIL run: the emulated drives' truth silences node 2 from
5 s to 8 s (``events``: silent, then recover), so the flight's master loses its heartbeat.

- ``continue``: the flight stays nominal; wheel 2's outage is recorded, the others keep
  their availability throughout;
- ``safe_mode``: safe mode (reason ``REASON_WHEEL_LOST``) for the rows of the outage and
  nominal again after it, one safe-mode entry.

Both: one ``wheel_lost`` (heartbeat) and one ``wheel_recovered`` event for wheel 2 in the
flight's log, ``status: degraded``.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from flightsw.ports import SystemStatePayload
from tests.e2e.test_sil import shortened


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["continue", "safe_mode"])
def test_wheel_loss_policy_in_a_sil_run(tmp_path, policy):
    from ground.sil import SilOptions, run_sil
    emu = tmp_path / "emu.yaml"
    emu.write_text(yaml.safe_dump({"preset": "ec60_flat", "events": [
        {"at_s": 5.0, "node_id": 2, "kind": "silent"}, {"at_s": 8.0, "node_id": 2, "kind": "recover"}]}))
    sc = shortened("paper-hil", 20.0)
    sc = dataclasses.replace(sc, flight=dataclasses.replace(
        sc.flight, wheels=dataclasses.replace(sc.flight.wheels, on_wheel_lost=policy)))
    r = run_sil(sc, tmp_path / "run", SilOptions(estimator="truth", quiet=True, emulator=str(emu)))
    assert r.flight_exit_code == 0 and r.status == "degraded"
    assert [(o["wheel"], o["cause"], o["recovered"]) for o in r.wheel_outages] == [(2, "heartbeat", True)]
    o = r.wheel_outages[0]
    assert 5.0 < o["from_s"] < 5.0 + 0.3 + 0.1 + 1e-9 and 8.0 < o["to_s"] < o["from_s"] + 10.0
    ev = [(e["event"], e.get("wheel"), e.get("cause")) for e in r.flight_events
          if e.get("event") in ("wheel_lost", "wheel_recovered")]
    assert ev == [("wheel_lost", 2, "heartbeat"), ("wheel_recovered", 2, None)]
    # the telemetry carries it: per wheel the losses so far and the last one's cause (heartbeat: 1)
    assert r.last_tlm.wheel_loss_count == (0, 1, 0, 0) and r.last_tlm.wheel_loss_cause == (0, 1, 0, 0)
    names = r.extra_names
    t = r.ts.col("time_s")
    safe = r.extra[:, names.index("safe_mode")]
    mask = r.extra[:, names.index("available_mask")].astype(int)
    inside = (t >= o["from_s"] - 1e-9) & (t < o["to_s"] - 1e-9)
    assert np.all(mask[inside] == 0b1101) and np.all(mask[(t > 0.05) & ~inside] == 0b1111)
    if policy == "continue":
        assert not safe.any() and r.last_tlm.safe_entries == 0
    else:
        # held from the period after the loss (the flight's wheel tick that saw it) to the recovery
        assert np.all(safe[inside][1:] == 1.0) and np.all(safe[t >= o["to_s"] + 0.2 - 1e-9] == 0.0)
        assert not safe[t < o["from_s"] - 1e-9].any()
        assert r.last_tlm.safe_entries == 1
        reasons = [e.get("safe_reason") for e in r.flight_events if e.get("event") == "mode_changed"]
        assert reasons[0] == SystemStatePayload.REASON_WHEEL_LOST
