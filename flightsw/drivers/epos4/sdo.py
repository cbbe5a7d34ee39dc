"""CiA 301 SDO frames: expedited transfers, segmented-transfer frames, abort codes.

Request COB-ID 0x600 + node, reply 0x580 + node. Download (write): ccs 0x2F/0x2B/0x27/0x23
for 1/2/3/4 bytes, reply 0x60. Upload (read): request 0x40, reply 0x4F/0x4B/0x47/0x43.
Abort: 0x80, index, sub, u32 code.

Segmented (CiA 301 7.2.4.3), byte 0 = command specifier:
- upload: initiate request 0x40 -> reply 0x41 (size indicated, u32 size in bytes 4..7); then
  segment requests 0x60 | t << 4 -> replies t << 4 | n << 1 | c with 7 - n data bytes in 1..7
  (t: toggle, 0 first, alternating; c: last segment);
- download: initiate 0x21 (size indicated, u32 size) -> 0x60; segments t << 4 | n << 1 | c with
  7 - n data bytes -> replies 0x20 | t << 4.
Block transfer (ccs 5 upload, 6 download) is not offered: a server answers 0x05040001.
The server is :mod:`ground.drives.epos4.sdo_server`; the driver uses expedited transfers
and, outside the cycle, segmented uploads (``Epos4Driver.sdo_read_bytes``).
"""
from __future__ import annotations

import struct

SDO_TX_BASE = 0x580    # server -> client
SDO_RX_BASE = 0x600    # client -> server

ABORT_CODES = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "client/server command specifier not valid or unknown",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "number and length of objects to be mapped exceeds PDO length",
    0x06040043: "general parameter incompatibility",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06070012: "data type does not match, length of service parameter too high",
    0x06070013: "data type does not match, length of service parameter too low",
    0x06090011: "subindex does not exist",
    0x06090030: "invalid value for parameter (download only)",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000022: "data cannot be transferred because of the present device state",
}

_DOWNLOAD_CCS = {1: 0x2F, 2: 0x2B, 3: 0x27, 4: 0x23}
_UPLOAD_SCS = {0x4F: 1, 0x4B: 2, 0x47: 3, 0x43: 4}


def abort_name(code: int) -> str:
    return ABORT_CODES.get(code, f"unknown abort code 0x{code:08X}")


def download_request(index: int, sub: int, payload: bytes) -> bytes:
    n = len(payload)
    if n not in _DOWNLOAD_CCS:
        raise ValueError("expedited download carries 1..4 bytes")
    return struct.pack("<BHB", _DOWNLOAD_CCS[n], index, sub) + payload + b"\x00" * (4 - n)


def download_response(index: int, sub: int) -> bytes:
    return struct.pack("<BHB4x", 0x60, index, sub)


def upload_request(index: int, sub: int) -> bytes:
    return struct.pack("<BHB4x", 0x40, index, sub)


def upload_response(index: int, sub: int, payload: bytes) -> bytes:
    n = len(payload)
    scs = {1: 0x4F, 2: 0x4B, 3: 0x47, 4: 0x43}[n]
    return struct.pack("<BHB", scs, index, sub) + payload + b"\x00" * (4 - n)


def abort(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, sub, code)


# segmented transfer command specifiers (byte 0)
CS_ABORT = 0x80
INITIATE_UPLOAD_SEGMENTED = 0x41          # server reply: size indicated, u32 size in bytes 4..7
INITIATE_DOWNLOAD_SEGMENTED = 0x21        # client request: size indicated
SEGMENT_TOGGLE = 0x10
SEGMENT_LAST = 0x01


def upload_segment_request(toggle: int) -> bytes:
    return bytes((0x60 | (SEGMENT_TOGGLE if toggle else 0),)) + b"\x00" * 7


def segment(toggle: int, chunk: bytes, last: bool) -> bytes:
    """An upload-segment reply / download-segment request carrying 0..7 bytes of ``chunk``."""
    n = 7 - len(chunk)
    return bytes(((SEGMENT_TOGGLE if toggle else 0) | (n << 1) | (SEGMENT_LAST if last else 0),)) \
        + bytes(chunk) + b"\x00" * n


def segment_payload(data: bytes) -> tuple[int, bytes, bool]:
    """(toggle, data bytes, last) of a segment frame."""
    cs = data[0]
    return (cs >> 4) & 1, bytes(data[1:8 - ((cs >> 1) & 7)]), bool(cs & SEGMENT_LAST)


class SdoAbort(Exception):
    def __init__(self, node: int, index: int, sub: int, code: int, what: str = ""):
        self.node, self.index, self.sub, self.code = node, index, sub, code
        super().__init__(f"node {node}: SDO {what} 0x{index:04X}:{sub:02X} aborted: "
                         f"0x{code:08X} {abort_name(code)}")


def parse_reply(data: bytes):
    """Client side: ('download_ok'|'upload'|'abort'|'invalid', index, sub, payload_or_code)."""
    if len(data) != 8:
        return ("invalid", 0, 0, None)
    cs = data[0]
    index, sub = struct.unpack_from("<HB", data, 1)
    if cs == 0x60:
        return ("download_ok", index, sub, None)
    if cs == 0x80:
        return ("abort", index, sub, struct.unpack_from("<I", data, 4)[0])
    if cs in _UPLOAD_SCS:
        return ("upload", index, sub, bytes(data[4:4 + _UPLOAD_SCS[cs]]))
    if cs == 0x42:   # expedited, size not indicated
        return ("upload", index, sub, bytes(data[4:8]))
    return ("invalid", index, sub, None)
