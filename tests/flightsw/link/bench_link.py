"""Link benchmark: `python tests/flightsw/link/bench_link.py [--json]` - time and heap allocations per
packet of the flight's hot paths, and of the stdlib HMAC routes for comparison.

Times are medians / p99 over 20000 calls of each step on this machine (perf_counter, GC off);
allocations come from flightsw.bench.alloc (LD_PRELOAD malloc counter, difference of two run
lengths). Prints one JSON object.
"""
from __future__ import annotations

import gc
import json
import os
import sys
import time

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "..")))

import numpy as np  # noqa: E402

from flightsw.bench.alloc import allocations_per_cycle  # noqa: E402

TARGETS = {
    "decode": "seal + validate one ESTIMATE in place (HMAC both ways, no socket)",
    "poll": "one ESTIMATE sent over loopback and received by FlightEndpoint.poll()",
    "seal": "FlightEndpoint.send_telemetry() (seal + send) and the ground socket drained",
    "tasks": "one ESTIMATE sent + link_in.step + link_out.step (socket both ways)",
    "hashlib_copy": "stdlib: HMAC from precomputed inner/outer sha256 objects (.copy())",
    "hmac_new": "stdlib: hmac.new per packet",
}


def timing(factory, n=20000):
    import importlib
    mod = importlib.import_module("tests.flightsw.link.alloc_targets")
    step = getattr(mod, factory)()
    for _ in range(500):
        step()
    dts = np.empty(n)
    gc.disable()
    pc = time.perf_counter
    for i in range(n):
        t0 = pc()
        step()
        dts[i] = pc() - t0
    gc.enable()
    return float(np.median(dts) * 1e6), float(np.percentile(dts, 99) * 1e6)


def main(argv):
    out = {}
    for name, what in TARGETS.items():
        f = f"{name}_factory"
        med, p99 = timing(f)
        a = allocations_per_cycle(f"tests.flightsw.link.alloc_targets:{f}", n1=1000, n2=3000, warm=200)
        out[name] = {"what": what, "median_us": round(med, 2), "p99_us": round(p99, 2),
                     "allocations_per_cycle": a["allocations_per_cycle"]}
    out["allocations_method"] = a.get("allocations_method")
    print(json.dumps(out, indent=None if "--json" in argv else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
