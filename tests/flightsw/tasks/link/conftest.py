"""Fixtures of the link tasks' tests: the link test kit of tests/flightsw/link (linkkit.py: the packet
forger, the ``keyring`` and ``pair`` fixtures) is shared with the tests of flightsw/link."""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "link"))    # tests/flightsw/link: linkkit

from linkkit import keyring, pair  # noqa: E402,F401 (fixtures)
