"""SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104) as numba kernels, allocation-free: every
buffer is passed in, so the flight's link tags and checks packets without a heap allocation.

The key's inner and outer pad blocks are compressed once at key load (:func:`key_midstates`,
the "midstates"), so each tag costs ceil((len+9)/64) + 1 compressions and nothing else.
:class:`MacScratch` is one endpoint's work memory (state, schedule, pad block, digests, round
constants), handed to kernels by address through :func:`mac_views`. The wire format that
carries the tags is :mod:`flightsw.link.wire`; tests check these against :mod:`hmac`.
"""
from __future__ import annotations

import numpy as np

from flightsw.kernels import kernel
from flightsw.nbptr import carray, p_i64, p_u8

# ----------------------------------------------------------------------------------------
# SHA-256 / HMAC-SHA256 (numba, allocation-free: every buffer is passed in)
# ----------------------------------------------------------------------------------------
_K = np.array([
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2],
    dtype=np.int64)
_H0 = np.array([0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19], dtype=np.int64)
_M32 = 0xFFFFFFFF


@kernel(inline="always")
def _rotr(x, n):
    return ((x >> n) | (x << (32 - n))) & 0xFFFFFFFF


@kernel
def _compress(st, data, off, w, k):
    """One SHA-256 block: st (int64[8], words < 2^32) updated from data[off:off+64]."""
    for i in range(16):
        j = off + 4 * i
        w[i] = (np.int64(data[j]) << 24) | (np.int64(data[j + 1]) << 16) | \
               (np.int64(data[j + 2]) << 8) | np.int64(data[j + 3])
    for i in range(16, 64):
        x = w[i - 15]
        y = w[i - 2]
        s0 = _rotr(x, 7) ^ _rotr(x, 18) ^ (x >> 3)
        s1 = _rotr(y, 17) ^ _rotr(y, 19) ^ (y >> 10)
        w[i] = (w[i - 16] + s0 + w[i - 7] + s1) & 0xFFFFFFFF
    a = st[0]; b = st[1]; c = st[2]; d = st[3]
    e = st[4]; f = st[5]; g = st[6]; h = st[7]
    for i in range(64):
        S1 = _rotr(e, 6) ^ _rotr(e, 11) ^ _rotr(e, 25)
        ch = (e & f) ^ ((~e) & g & 0xFFFFFFFF)
        t1 = (h + S1 + ch + k[i] + w[i]) & 0xFFFFFFFF
        S0 = _rotr(a, 2) ^ _rotr(a, 13) ^ _rotr(a, 22)
        mj = (a & b) ^ (a & c) ^ (b & c)
        t2 = (S0 + mj) & 0xFFFFFFFF
        h = g; g = f; f = e
        e = (d + t1) & 0xFFFFFFFF
        d = c; c = b; b = a
        a = (t1 + t2) & 0xFFFFFFFF
    st[0] = (st[0] + a) & 0xFFFFFFFF
    st[1] = (st[1] + b) & 0xFFFFFFFF
    st[2] = (st[2] + c) & 0xFFFFFFFF
    st[3] = (st[3] + d) & 0xFFFFFFFF
    st[4] = (st[4] + e) & 0xFFFFFFFF
    st[5] = (st[5] + f) & 0xFFFFFFFF
    st[6] = (st[6] + g) & 0xFFFFFFFF
    st[7] = (st[7] + h) & 0xFFFFFFFF


@kernel
def _sha256_tail(st, data, off, n, prefix_len, out, out_off, w, blk, k):
    """Continue a SHA-256 whose state st already absorbed prefix_len bytes (multiple of 64)
    over data[off:off+n]; write the 32-byte digest to out[out_off:]."""
    p = 0
    while n - p >= 64:
        _compress(st, data, off + p, w, k)
        p += 64
    r = n - p
    for i in range(r):
        blk[i] = data[off + p + i]
    blk[r] = 0x80
    end = 64 if r < 56 else 128
    for i in range(r + 1, end):
        blk[i] = 0
    bits = (prefix_len + n) * 8
    for i in range(8):
        blk[end - 1 - i] = (bits >> (8 * i)) & 0xFF
    _compress(st, blk, 0, w, k)
    if end == 128:
        _compress(st, blk, 64, w, k)
    for i in range(8):
        v = st[i]
        out[out_off + 4 * i] = (v >> 24) & 0xFF
        out[out_off + 4 * i + 1] = (v >> 16) & 0xFF
        out[out_off + 4 * i + 2] = (v >> 8) & 0xFF
        out[out_off + 4 * i + 3] = v & 0xFF


@kernel
def hmac_into(mid, slot, data, n, out, out_off, scratch_st, w, blk, dig, k):
    """HMAC-SHA256 of data[0:n] with the key midstates mid[slot] (int64[16]: inner 8, outer 8)."""
    for i in range(8):
        scratch_st[i] = mid[slot, i]
    _sha256_tail(scratch_st, data, 0, n, 64, dig, 0, w, blk, k)
    for i in range(8):
        scratch_st[i] = mid[slot, 8 + i]
    _sha256_tail(scratch_st, dig, 0, 32, 64, out, out_off, w, blk, k)


@kernel
def sha256_midstate(block64, out8, w, k, h0):
    """State after compressing one 64-byte block from the initial hash value."""
    for i in range(8):
        out8[i] = h0[i]
    _compress(out8, block64, 0, w, k)


@kernel
def sha256_into(data, n, out, st, w, blk, k, h0):
    for i in range(8):
        st[i] = h0[i]
    _sha256_tail(st, data, 0, n, 0, out, 0, w, blk, k)


# ----------------------------------------------------------------------------------------
# the MAC scratch by raw address (flightsw/nbptr.py says when addresses are used), viewed
# with nbptr.carray. The caller keeps the memory alive (and never rebinds it).
# ----------------------------------------------------------------------------------------

# MAC scratch layout (bytes): state int64[8], schedule int64[64], pad block u8[128],
# inner digest u8[32], tag u8[32], round constants int64[64]
MAC_ST = 0
MAC_W = 64
MAC_BLK = 576
MAC_DIG = 704
MAC_TAG = 736
MAC_K = 768
MAC_SIZE = 1280


class MacScratch:
    """Preallocated work memory for the numba HMAC (one per endpoint; not thread-safe)."""
    __slots__ = ("mem", "addr", "st", "w", "blk", "dig", "tag", "k", "h0")

    def __init__(self, mem: np.ndarray | None = None):
        self.mem = np.zeros(MAC_SIZE, np.uint8) if mem is None else mem
        assert self.mem.size >= MAC_SIZE and self.mem.ctypes.data % 8 == 0
        m = self.mem
        self.addr = m.ctypes.data
        self.st = m[MAC_ST:MAC_W].view(np.int64)
        self.w = m[MAC_W:MAC_BLK].view(np.int64)
        self.blk = m[MAC_BLK:MAC_DIG]
        self.dig = m[MAC_DIG:MAC_TAG]
        self.tag = m[MAC_TAG:MAC_K]
        self.k = m[MAC_K:MAC_SIZE].view(np.int64)
        self.k[:] = _K
        self.h0 = _H0.copy()


@kernel(inline="always")
def mac_views(pmac):
    st = carray(p_i64(pmac + MAC_ST), 8)
    w = carray(p_i64(pmac + MAC_W), 64)
    blk = carray(p_u8(pmac + MAC_BLK), 128)
    dig = carray(p_u8(pmac + MAC_DIG), 32)
    tag = carray(p_u8(pmac + MAC_TAG), 32)
    k = carray(p_i64(pmac + MAC_K), 64)
    return st, w, blk, dig, tag, k


def key_midstates(key: bytes) -> np.ndarray:
    """int64[16]: SHA-256 states after the (key ^ ipad) and (key ^ opad) blocks (RFC 2104)."""
    s = MacScratch()
    if len(key) > 64:
        d = np.zeros(32, np.uint8)
        kb = np.frombuffer(key, np.uint8).copy()
        sha256_into(kb, len(key), d, s.st, s.w, s.blk, s.k, s.h0)
        key = bytes(d)
    kp = key.ljust(64, b"\0")
    ipad = np.frombuffer(bytes(b ^ 0x36 for b in kp), np.uint8).copy()
    opad = np.frombuffer(bytes(b ^ 0x5C for b in kp), np.uint8).copy()
    out = np.zeros(16, np.int64)
    sha256_midstate(ipad, out[:8], s.w, s.k, s.h0)
    sha256_midstate(opad, out[8:], s.w, s.k, s.h0)
    return out


def hmac_sha256_numba(key: bytes, data: bytes) -> bytes:
    """Convenience (allocating) wrapper of the numba HMAC, for tests."""
    mid = key_midstates(key).reshape(1, 16)
    s = MacScratch()
    buf = np.frombuffer(bytes(data) + b"\0", np.uint8).copy()
    out = np.zeros(32, np.uint8)
    hmac_into(mid, 0, buf, len(data), out, 0, s.st, s.w, s.blk, s.dig, s.k)
    return bytes(out)
