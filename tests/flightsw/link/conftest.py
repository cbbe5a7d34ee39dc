"""Fixtures of the link tests (defined in linkkit.py, shared with tests/flightsw/tasks/link)."""
from __future__ import annotations

from linkkit import keyring, pair  # noqa: F401 (fixtures)
