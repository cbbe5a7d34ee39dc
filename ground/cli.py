"""`groundsim` command line: run | replay | identify | close-loop."""
from __future__ import annotations

import sys

from flightsw.cli import dispatch

SUBCOMMANDS = {
    "run": ("ground.run:main", "run a scenario (mil | sil | hil) and write the report folder"),
    "replay": ("ground.replay:main", "open-loop propagation of recorded wheel torques"),
    "identify": ("ground.identify.cli:main", "find the effect the model lacks from a log"),
    "close-loop": ("ground.close_loop:main", "run, identify, add the effect, run again, compare"),
    "report": ("ground.paper_report:main", "both papers side by side: report journal | report seed --out DIR"),
    "campaign": ("ground.campaign.cli:main", "Monte Carlo campaign of a scenario (local pool or Dask)"),
    "bench": ("ground.cli:bench_main", "benchmarks (JSON): campaign"),
}


# `groundsim bench NAME`: NAME -> "module:function" (each takes argv, returns an exit code)
BENCHES = {
    "campaign": ("ground.campaign.bench:main", "runs/min with 1 and 2 local workers and a 2-worker Dask cluster"),
}


def bench_main(argv: list[str]) -> int:
    return dispatch("groundsim bench", BENCHES, argv)


def main(argv: list[str] | None = None) -> int:
    return dispatch("groundsim", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
