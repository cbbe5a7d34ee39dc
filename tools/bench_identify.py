"""Benchmark of `groundsim identify` (wheel and spacecraft logs): see ground/identify/bench.py.
Same as `groundsim bench identify --json`."""
from __future__ import annotations

import sys

from ground.identify.bench import main

if __name__ == "__main__":
    sys.exit(main(["--json"] + sys.argv[1:]))
