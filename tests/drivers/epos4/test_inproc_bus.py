"""rwhil_inproc (ground/drives/epos4/inproc_bus.py): python-can's virtual-bus contract,
opened through can.Bus(interface=...) as the driver opens it (the registered plugin)."""
from __future__ import annotations

import threading
import time

import can
import pytest


def _bus(channel, **kw):
    return can.Bus(interface="rwhil_inproc", channel=channel, **kw)


def test_frames_reach_the_other_buses_not_the_sender_and_are_copies():
    a, b, c = _bus("t1"), _bus("t1"), _bus("t1")
    other = _bus("t1-other")
    try:
        m = can.Message(arbitration_id=0x201, data=bytearray(b"\x01\x02\x03"), is_extended_id=False)
        a.send(m)
        m.data[0] = 0xFF                      # the sender reuses its frame (the driver does)
        for rx in (b, c):
            r = rx.recv(0)
            assert r is not None and r.arbitration_id == 0x201 and bytes(r.data) == b"\x01\x02\x03"
            assert r.dlc == 3 and not r.is_extended_id and r.is_rx
            assert rx.recv(0) is None
        assert a.recv(0) is None              # not its own frame
        assert other.recv(0) is None          # another channel hears nothing
    finally:
        for x in (a, b, c, other):
            x.shutdown()


def test_blocking_recv_wakes_on_a_frame_from_another_thread_and_times_out():
    a, b = _bus("t2"), _bus("t2")
    try:
        m = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
        threading.Timer(0.05, a.send, args=(m,)).start()
        r = b.recv(2.0)
        assert r is not None and r.arbitration_id == 0x080 and r.dlc == 0
        t0 = time.monotonic()
        assert b.recv(0.05) is None
        assert time.monotonic() - t0 >= 0.045
    finally:
        a.shutdown()
        b.shutdown()


def test_a_shut_down_bus_leaves_the_channel_and_refuses_to_send():
    a, b = _bus("t3"), _bus("t3")
    b.shutdown()
    a.send(can.Message(arbitration_id=1, data=b"x", is_extended_id=False))   # nobody left: no error
    with pytest.raises(can.CanOperationError):
        b.send(can.Message(arbitration_id=1, data=b"x", is_extended_id=False))
    c = _bus("t3")
    a.send(can.Message(arbitration_id=2, data=b"y", is_extended_id=False))
    assert c.recv(0).arbitration_id == 2
    a.shutdown()
    c.shutdown()


SLOTS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
         "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


@pytest.mark.parametrize("payload", [b"", b"\x05", bytes(range(8))])
def test_send_frame_delivers_what_send_of_the_same_frame_delivers(payload):
    """The emulated drives' fast path: by ID and payload, the receivers get the Message that
    send() of a standard data frame gives them (every slot; data as bytes; a fresh object)."""
    a, b, c = _bus("t4"), _bus("t4"), _bus("t4")
    try:
        m = can.Message(arbitration_id=0x1A3, data=bytearray(payload), is_extended_id=False)
        a.send(m)
        via_send = [b.recv(0), c.recv(0)]
        a.send_frame(0x1A3, bytearray(payload))
        via_frame = [b.recv(0), c.recv(0)]
        assert a.recv(0) is None and b.recv(0) is None and c.recv(0) is None
        for x, y in zip(via_send, via_frame):
            assert x is not y and x is not None and y is not None
            assert {k: getattr(x, k) for k in SLOTS} == {k: getattr(y, k) for k in SLOTS}
            assert type(y.data) is bytes and y.data == x.data == payload
            assert abs(y.timestamp - x.timestamp) < 5.0
        a.shutdown()
        with pytest.raises(can.CanOperationError):
            a.send_frame(0x1A3, payload)
    finally:
        for x in (b, c):
            x.shutdown()
