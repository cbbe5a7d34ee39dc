"""`groundsim bench NAME`: benchmarks of the ground tools (each prints one JSON object).

One line per benchmark in BENCHES (module:function, help); add yours below.
"""
from __future__ import annotations

import sys

from flightsw.cli import dispatch

BENCHES = {
    "identify": ("ground.identify.bench:main",
                 "groundsim identify on a 4000 s 20 Hz 4-wheel wheel log and a 4000 s 10 Hz "
                 "spacecraft log (medians of 3)"),
    "campaign": ("ground.campaign.bench:main", "runs/min with 1 and 2 local workers and a 2-worker Dask cluster"),
    "sil": ("ground.bench_sil:main", "the main job (SIL, paper-hil, 4000 s) x3 beside MIL: real-time ratios"),
    "attitude": ("ground.attitude_cost:main", "the on-board attitude task's cost: flightsw bench cycle with and "
                 "without it, flightsw-profile's table for --estimator mekf and flight beside the seed's table 2"),
}


def main(argv: list[str] | None = None) -> int:
    return dispatch("groundsim bench", BENCHES, argv)


if __name__ == "__main__":
    sys.exit(main())
