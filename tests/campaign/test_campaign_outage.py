"""A SIL campaign run with a wheel outage is recorded as ``degraded`` and meets no criterion.

The outage is real: the emulated drives' truth schedules node 2 silent from 5 s to 8 s
(``events``: silent, then recover), so the flight's master loses its heartbeat and the telemetry says so;
the run otherwise completes. A criterion the run's numbers would meet (``attitude_error_final
< 1``) is still not met.
"""
from __future__ import annotations

import pytest
import yaml

from tests.campaign.test_campaign import campaign, records, write_spec


@pytest.mark.slow
def test_sil_run_with_an_outage_is_degraded_and_fails_every_criterion(tmp_path):
    emu = tmp_path / "emu.yaml"
    emu.write_text(yaml.safe_dump({"preset": "ec60_flat", "events": [
        {"at_s": 5.0, "node_id": 2, "kind": "silent"}, {"at_s": 8.0, "node_id": 2, "kind": "recover"}]}))
    spec = write_spec(tmp_path, name="outage", runs=1, duration_s=20, mode="sil", time_limit_s=240,
                      emulator=str(emu), criteria={"always_met": "attitude_error_final < 1"})
    out = tmp_path / "out"
    r = campaign(spec, "--out", out, "--workers", "1", timeout=400)
    row = records(out)[0]["row"]
    assert row["status"] == "degraded", (row["status"], row["error"], r.stderr[-2000:])
    assert "wheel 2 from" in row["error"]
    outs = row["metrics"]["wheel_outages"]
    assert [o["wheel"] for o in outs] == [2] and outs[0]["cause"] == "heartbeat" and outs[0]["recovered"]
    assert 5.0 < outs[0]["from_s"] < outs[0]["to_s"] < 20.0
    assert row["metrics"]["attitude_error_final"] < 1           # the numbers alone would pass
    assert row["criteria"] == {"always_met": False}
