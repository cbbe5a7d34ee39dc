"""`groundsim` command line: run | replay | identify | close-loop | report | results | campaign | bench."""
from __future__ import annotations

import sys

from flightsw.cli import dispatch

SUBCOMMANDS = {
    "run": ("ground.run:main", "run a scenario (mil | sil | hil) and write the report folder"),
    "replay": ("ground.replay:main", "open-loop propagation of recorded wheel torques"),
    "identify": ("ground.identify.cli:main", "find the effect the model lacks from a log"),
    "close-loop": ("ground.close_loop:main", "run, identify, add the effect, run again, compare"),
    "report": ("ground.report.papers:main", "both papers side by side: report journal | report seed --out DIR"),
    "results": ("ground.report.results:main", "docs/results.md from the benchmarks' and reports' JSON"),
    "campaign": ("ground.campaign.cli:main", "Monte Carlo campaign of a scenario (local pool or Dask)"),
    "bench": ("ground.bench:main", "benchmarks of the ground tools (JSON): identify, campaign, sil"),
}


def main(argv: list[str] | None = None) -> int:
    return dispatch("groundsim", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
