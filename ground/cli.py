"""`groundsim` command line: run | replay | identify | close-loop | bench NAME."""
from __future__ import annotations

import sys

from flightsw.cli import dispatch

SUBCOMMANDS = {
    "run": ("ground.run:main", "run a scenario (mil | sil | hil) and write the report folder"),
    "replay": ("ground.replay:main", "open-loop propagation of recorded wheel torques"),
    "identify": ("ground.identify.cli:main", "find the effect the model lacks from a log"),
    "close-loop": ("ground.close_loop:main", "run, identify, add the effect, run again, compare"),
    "bench": ("ground.cli:bench", "benchmarks: groundsim bench NAME (JSON with --json)"),
}

# groundsim bench NAME: one module per benchmark
BENCHMARKS = {
    "sil": ("ground.bench_sil:main", "the main job (SIL) x3 beside MIL: real-time ratios"),
}


def bench(argv: list[str]) -> int:
    return dispatch("groundsim bench", BENCHMARKS, argv)


def main(argv: list[str] | None = None) -> int:
    return dispatch("groundsim", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
