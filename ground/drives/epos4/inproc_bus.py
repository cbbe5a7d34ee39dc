"""``interface="rwhil_inproc"``: a lean in-process python-can bus for the emulated drives.

The same contract as python-can's ``virtual`` interface (every bus on a channel receives
what the others send, not its own frames; ``recv(timeout)`` blocks up to ``timeout``), a
real :class:`can.BusABC` subclass the driver opens with ``can.Bus(interface="rwhil_inproc",
channel=...)`` (registered as a python-can interface plugin in pyproject.toml). What it does
not do is python-can's virtual bus's ``copy.deepcopy`` of every Message for every receiver
under a ``queue.Queue`` lock: that deepcopy was ~15 % of the SIL flight process (measured in
the SIL speed-up round, CHANGELOG.md). Here each receiver gets a fresh Message filled through its slots (the sender may
reuse and mutate its own Message after ``send``, as the driver does with its RxPDOs) with the
data as immutable ``bytes``, and the receive queue is a ``collections.deque`` (append and
popleft are atomic in CPython); a ``threading.Event`` per bus wakes a receiver blocked in
``recv(timeout > 0)`` (the emulator on its own thread).
"""
from __future__ import annotations

import collections
import threading
import time
from typing import Optional

import can

_CHANNELS: dict[str, list["InProcessBus"]] = {}
_LOCK = threading.Lock()
_new = can.Message.__new__
_Message = can.Message
_monotonic = time.monotonic


class InProcessBus(can.BusABC):
    """Buses of one process sharing ``channel`` (see the module docstring)."""

    def __init__(self, channel: str = "rwhil", receive_own_messages: bool = False,
                 preserve_timestamps: bool = False, **kwargs):
        # bitrate and the like are accepted and ignored (the virtual bus does the same)
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_info = f"rwhil in-process bus, channel {channel!r}"
        self.channel_id = channel
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._queue: collections.deque = collections.deque()
        self._ready = threading.Event()
        self._waiting = False
        self._open = True
        with _LOCK:
            peers = _CHANNELS.setdefault(channel, [])
            peers.append(self)
            self._peers = peers          # the channel's list (shared, updated in place)

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        if not self._open:
            raise can.CanOperationError("bus is shut down")
        self._deliver(msg.timestamp if self.preserve_timestamps else _monotonic(), msg.arbitration_id,
                      msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.dlc,
                      bytes(msg.data), msg.is_fd, msg.bitrate_switch, msg.error_state_indicator)

    def send_frame(self, arbitration_id: int, data: bytes) -> None:
        """``send`` of a standard-ID data frame (not FD, no flags) given by its ID and payload:
        what each receiver gets is the Message ``send`` would make of it, without the sender's
        own Message (the emulated drives send ~8 frames per SYNC this way)."""
        if not self._open:
            raise can.CanOperationError("bus is shut down")
        data = bytes(data)
        self._deliver(0.0 if self.preserve_timestamps else _monotonic(),   # (as send() of a
                      arbitration_id, False, False, False, len(data), data,  # Message stamped 0.0)
                      False, False, False)

    def _deliver(self, ts, aid, ext, rtr, err, dlc, data, fd, brs, esi) -> None:
        """A fresh Message for every other bus of the channel (and this one if it receives its
        own), queued; a receiver blocked in recv(timeout > 0) is woken."""
        for bus in self._peers:
            if bus is self and not self.receive_own_messages:
                continue
            m = _new(_Message)
            m.timestamp = ts
            m.arbitration_id = aid
            m.is_extended_id = ext
            m.is_remote_frame = rtr
            m.is_error_frame = err
            m.channel = bus.channel_id
            m.dlc = dlc
            m.data = data
            m.is_fd = fd
            m.is_rx = bus is not self
            m.bitrate_switch = brs
            m.error_state_indicator = esi
            bus._queue.append(m)
            if bus._waiting:              # a receiver blocked in recv(timeout > 0)
                bus._ready.set()

    def recv(self, timeout: Optional[float] = None) -> Optional[can.Message]:
        """BusABC.recv, with a fast path for a frame already queued on a bus without filters
        (each of the SIL's ~13 frames per SYNC otherwise pays BusABC.recv's timing, filter and
        logging calls; ``Received:`` is then not logged at python-can's level 9)."""
        if self._filters is None:
            try:
                return self._queue.popleft()
            except IndexError:
                if timeout == 0:
                    return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: Optional[float]):
        q = self._queue
        if q:
            return q.popleft(), False
        if timeout == 0:
            return None, False
        deadline = None if timeout is None else _monotonic() + timeout
        self._waiting = True
        try:
            while True:
                self._ready.clear()
                if q:                     # (checked after clear: an append before it is seen here)
                    return q.popleft(), False
                rem = None if deadline is None else deadline - _monotonic()
                if rem is not None and rem <= 0:
                    return None, False
                self._ready.wait(rem)
                if q:
                    return q.popleft(), False
        finally:
            self._waiting = False

    def shutdown(self) -> None:
        if not self._open:
            return
        self._open = False
        with _LOCK:
            peers = _CHANNELS.get(self.channel_id)
            if peers is not None and self in peers:
                peers.remove(self)
                if not peers:
                    del _CHANNELS[self.channel_id]
        super().shutdown()
