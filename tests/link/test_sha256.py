"""flightsw/link/sha256.py against hashlib and hmac: every message length around the block
and padding boundaries, keys shorter than, equal to and longer than a block."""
import hashlib
import hmac

import numpy as np
import pytest

from flightsw.link import sha256


def _digest(data: bytes) -> bytes:
    s = sha256.MacScratch()
    buf = np.frombuffer(data + b"\0", np.uint8).copy()
    out = np.zeros(32, np.uint8)
    sha256.sha256_into(buf, len(data), out, s.st, s.w, s.blk, s.k, s.h0)
    return bytes(out)


@pytest.mark.parametrize("n", [0, 1, 55, 56, 57, 63, 64, 65, 119, 120, 127, 128, 129, 232, 528])
def test_sha256_is_fips_180_4(n):
    data = bytes((7 * i + 3) & 0xFF for i in range(n))
    assert _digest(data) == hashlib.sha256(data).digest()


@pytest.mark.parametrize("key_len", [1, 32, 64, 65, 100])
def test_hmac_is_rfc_2104(key_len):
    key = bytes(range(key_len))
    for n in (0, 31, 200, 496):
        data = bytes((11 * i) & 0xFF for i in range(n))
        assert sha256.hmac_sha256_numba(key, data) == hmac.new(key, data, hashlib.sha256).digest()


def test_the_wire_takes_its_mac_from_here():
    from flightsw.link import wire
    assert wire.MacScratch is sha256.MacScratch and wire.key_midstates is sha256.key_midstates
