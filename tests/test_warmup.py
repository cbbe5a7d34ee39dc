"""The service's JIT warm-up (flightsw/warmup.py): after it, the flight loop compiles nothing.

Checked in a fresh interpreter (nothing compiled or loaded before): warm up for the bench
cycle rig's config (link, controller, fault injection, command conversion, flight log, EPOS4
wheels with the in-process emulator), note every numba dispatcher's signatures, then build that
topology with its real equipment (key file, the rwhil-emulated CAN interface) and run 60 full cycles: no
dispatcher of the flight code may have gained a signature (a new one is a compilation, or a
cache load, inside the loop). And the warm-up itself builds no test equipment: no CAN bus
object, no key file written, no temporary directory.
"""
from __future__ import annotations

import json
import subprocess
import sys

PROBE = r'''
import json, sys, tempfile
from pathlib import Path

made = {"can_bus": 0, "key_file": 0, "tempdir": 0}
import can
_bus_init = can.BusABC.__init__
def _counting_init(self, *a, **k):
    made["can_bus"] += 1
    return _bus_init(self, *a, **k)
can.BusABC.__init__ = _counting_init
import flightsw.link.auth as auth
_wkf = auth.write_key_file
def _counting_wkf(*a, **k):
    made["key_file"] += 1
    return _wkf(*a, **k)
auth.write_key_file = _counting_wkf
_mkdtemp = tempfile.mkdtemp
def _counting_mkdtemp(*a, **k):
    made["tempdir"] += 1
    return _mkdtemp(*a, **k)
tempfile.mkdtemp = _counting_mkdtemp

from numba.core.dispatcher import Dispatcher
from flightsw import warmup
from flightsw.bench import cycle

def signatures():
    out = {}
    for mod in list(sys.modules.values()):
        for obj in list(getattr(mod, "__dict__", {}).values()):
            if isinstance(obj, Dispatcher) and obj.py_func.__module__.startswith(("flightsw.", "ground.drives.")):
                out[f"{obj.py_func.__module__}.{obj.py_func.__qualname__}"] = {str(s) for s in obj.signatures}
    return out

cfg = cycle.rig_config(Path("/nonexistent/link.key"), 1, 2, Path("/nonexistent/logs"))
warmup.warm_up(cfg)
made_by_warm_up = dict(made)
before = signatures()
tempfile.mkdtemp = _mkdtemp
rig = cycle.Rig()
try:
    for _ in range(60):
        rig.send()
        rig.cycle()
    accepted = rig.topo.ctx.link.counters()["accepted"]
finally:
    rig.close()
after = signatures()
new = {k: sorted(v - before.get(k, set())) for k, v in after.items() if v - before.get(k, set())}
print(json.dumps({"new": new, "made": made_by_warm_up, "warmed": sorted(k for k, v in before.items() if v),
                  "accepted": accepted}))
'''


def test_after_warm_up_the_flight_cycle_compiles_nothing():
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["accepted"] >= 50                   # the cycles really ran the link-in path
    for kernel in ("flightsw.drivers.epos4.cyclic._cycle_kernel", "flightsw.link.udp._drain",
                   "flightsw.link.udp._seal_send", "flightsw.tasks.link._fill", "flightsw.tasks.link._publish",
                   "ground.drives.epos4.physics._advance_kernel"):
        assert kernel in res["warmed"], res["warmed"]
    assert res["new"] == {}, res["new"]
    assert res["made"] == {"can_bus": 0, "key_file": 0, "tempdir": 0}, res["made"]
