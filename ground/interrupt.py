"""SIGINT / SIGTERM for the ground's commands: stop in order, keep what was computed.

``with handling():`` installs handlers for both signals (and restores the previous ones at
the end). Outside a :func:`soft` block a signal raises :class:`Interrupted` where the main
thread is (start-up, report writing: nothing to keep yet, or nothing to lose). Inside one (a
run's periods) the first signal only records itself: the loop reads :func:`requested` once per
period, stops at the period boundary and the command writes the report of the periods run,
``status: interrupted``; a second signal raises at once (the user insists).

The command then exits ``128 + signal`` (130 for SIGINT, 143 for SIGTERM) with one line on
stderr, no traceback (:func:`exit_line`).
"""
from __future__ import annotations

import signal
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(Exception):
    """A SIGINT / SIGTERM the command is to stop for."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal_name(signum))

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _State:
    signum: int | None = None        # the first signal received (None: none)
    soft = 0                         # depth of soft() blocks


_state = _State()


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


def requested() -> int | None:
    """The signal received so far (None: none); the loops' once-per-period check."""
    return _state.signum


def _handler(signum, frame) -> None:
    first = _state.signum is None
    if first:
        _state.signum = signum
    if _state.soft and first:
        return                       # the loop stops at its next period boundary
    raise Interrupted(signum)


@contextmanager
def handling():
    """Install the handlers (main thread only); restore the previous ones on the way out."""
    _state.signum = None
    _state.soft = 0
    old = {s: signal.signal(s, _handler) for s in SIGNALS}
    try:
        yield _state
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def soft():
    """Inside: a first signal is recorded (:func:`requested`), not raised. A signal recorded
    before the block is raised at its start (it came while nothing could keep it)."""
    if _state.signum is not None:
        raise Interrupted(_state.signum)
    _state.soft += 1
    try:
        yield
    finally:
        _state.soft -= 1


def exit_line(prog: str, signum: int, what: str) -> str:
    return f"{prog}: interrupted by {signal_name(signum)}; {what}"
