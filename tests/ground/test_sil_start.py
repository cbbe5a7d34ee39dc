"""The SIL runner's wait for the flight's READY=1 (ground/sil.py): systemd's meaning of
EXTEND_TIMEOUT_USEC, bounded."""
from ground.sil import extended_deadline


def test_extend_timeout_moves_the_deadline_from_now_and_never_past_the_limit():
    assert extended_deadline(120.0, "EXTEND_TIMEOUT_USEC=30000000", 100.0, 1020.0) == 130.0
    assert extended_deadline(120.0, "EXTEND_TIMEOUT_USEC=30000000", 80.0, 1020.0) == 120.0   # not shortened
    assert extended_deadline(120.0, "EXTEND_TIMEOUT_USEC=30000000", 1010.0, 1020.0) == 1020.0
    assert extended_deadline(120.0, "STATUS=x\nEXTEND_TIMEOUT_USEC=5000000", 118.0, 1020.0) == 123.0
    for other in ("STATUS=warming up", "WATCHDOG=1", "EXTEND_TIMEOUT_USEC=soon", "READY=1"):
        assert extended_deadline(120.0, other, 100.0, 1020.0) == 120.0

