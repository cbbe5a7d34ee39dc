"""CiA 301 SDO server of one emulated EPOS4 node: expedited and segmented transfers, both ways.

The protocol (command specifiers, toggle bit, sizes) lives here; what an object holds and
which values it takes is the node's business (:class:`emulator._Node`), reached through:

- ``node.sdo_lookup(index, sub)`` -> (``objects.Obj`` or None, abort code if None);
- ``node.sdo_read(o)`` -> the value to upload (the node refreshes its readouts first);
- ``node.sdo_write(o, value)`` -> 0 or an abort code (value checks, then the write's effects).

Aborts (CiA 301 table 22): unknown command specifier 0x05040001 (also the answer to block
upload / block download, which the emulated drive does not offer), toggle bit not alternated
0x05030000, segment without an initiate 0x05040001, write-only 0x06010001, read-only
0x06010002, length too high 0x06070012 / too low 0x06070013 / different from the indicated
size 0x06070010. A new initiate replaces a transfer in progress; an abort from the client
ends it without a reply. The server keeps one transfer at a time (one SDO channel).
"""
from __future__ import annotations

import struct
from typing import Optional

from flightsw.drivers.epos4 import objects as od, sdo

ABORT_COMMAND = 0x05040001
ABORT_TOGGLE = 0x05030000
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_LENGTH = 0x06070010
ABORT_LENGTH_HIGH = 0x06070012
ABORT_LENGTH_LOW = 0x06070013

# client command specifiers (byte 0 >> 5)
CCS_DOWNLOAD_SEGMENT = 0
CCS_INITIATE_DOWNLOAD = 1
CCS_INITIATE_UPLOAD = 2
CCS_UPLOAD_SEGMENT = 3
CCS_ABORT = 4
CCS_BLOCK_UPLOAD = 5
CCS_BLOCK_DOWNLOAD = 6


class SdoServer:
    """One node's SDO server. ``request(frame)`` -> the reply frame (None: no reply)."""

    def __init__(self, node):
        self.node = node
        self._upload: Optional[list] = None      # [index, sub, data, offset, toggle]
        self._download: Optional[list] = None    # [index, sub, obj, size or None, buffer, toggle]

    def reset(self) -> None:
        self._upload = None
        self._download = None

    def request(self, data: bytes) -> Optional[bytes]:
        cs = data[0]
        ccs = cs >> 5
        if ccs == CCS_UPLOAD_SEGMENT:
            return self._upload_segment(cs)
        if ccs == CCS_DOWNLOAD_SEGMENT:
            return self._download_segment(cs, data)
        if ccs == CCS_ABORT:
            self.reset()
            return None
        index, sub = struct.unpack_from("<HB", data, 1)
        self.reset()                              # an initiate ends any transfer in progress
        if ccs not in (CCS_INITIATE_UPLOAD, CCS_INITIATE_DOWNLOAD):
            return sdo.abort(index, sub, ABORT_COMMAND)      # block transfers, ccs 7
        o, code = self.node.sdo_lookup(index, sub)
        if o is None:
            return sdo.abort(index, sub, code)
        if ccs == CCS_INITIATE_UPLOAD:
            return self._initiate_upload(o)
        return self._initiate_download(o, cs, data)

    # -- upload (read)
    def _initiate_upload(self, o: od.Obj) -> bytes:
        if o.access == "wo":
            return sdo.abort(o.index, o.sub, ABORT_WRITE_ONLY)
        payload = o.encode(self.node.sdo_read(o))
        if 1 <= len(payload) <= 4:
            return sdo.upload_response(o.index, o.sub, payload)
        self._upload = [o.index, o.sub, payload, 0, 0]
        return struct.pack("<BHBI", sdo.INITIATE_UPLOAD_SEGMENTED, o.index, o.sub, len(payload))

    def _upload_segment(self, cs: int) -> bytes:
        t = self._upload
        if t is None:
            return sdo.abort(0, 0, ABORT_COMMAND)
        index, sub, payload, offset, toggle = t
        if (cs >> 4) & 1 != toggle:
            self.reset()
            return sdo.abort(index, sub, ABORT_TOGGLE)
        chunk = payload[offset:offset + 7]
        last = offset + 7 >= len(payload)
        if last:
            self._upload = None
        else:
            t[3] = offset + 7
            t[4] = toggle ^ 1
        return sdo.segment(toggle, chunk, last)

    # -- download (write)
    def _initiate_download(self, o: od.Obj, cs: int, data: bytes) -> bytes:
        if o.access in ("ro", "const"):
            return sdo.abort(o.index, o.sub, ABORT_READ_ONLY)
        expedited = bool(cs & 0x02)
        size_indicated = bool(cs & 0x01)
        if expedited:
            if size_indicated:
                n = 4 - ((cs >> 2) & 0x03)
            else:                                 # unspecified length: the object's own
                n = o.size if not o.is_string and o.size <= 4 else 4
            return self._finish_download(o, bytes(data[4:4 + n]))
        size = struct.unpack_from("<I", data, 4)[0] if size_indicated else None
        if size is not None:
            code = self._length_code(o, size)
            if code:
                return sdo.abort(o.index, o.sub, code)
        self._download = [o.index, o.sub, o, size, bytearray(), 0]
        return sdo.download_response(o.index, o.sub)

    def _download_segment(self, cs: int, data: bytes) -> bytes:
        t = self._download
        if t is None:
            return sdo.abort(0, 0, ABORT_COMMAND)
        index, sub, o, size, buf, toggle = t
        seg_toggle, chunk, last = sdo.segment_payload(data)
        if seg_toggle != toggle:
            self.reset()
            return sdo.abort(index, sub, ABORT_TOGGLE)
        buf += chunk
        if not last:
            t[5] = toggle ^ 1
            return bytes((0x20 | (sdo.SEGMENT_TOGGLE if toggle else 0),)) + b"\x00" * 7
        self._download = None
        if size is not None and len(buf) != size:
            return sdo.abort(index, sub, ABORT_LENGTH)
        reply = self._finish_download(o, bytes(buf))
        if reply[0] == sdo.CS_ABORT:
            return reply
        return bytes((0x20 | (sdo.SEGMENT_TOGGLE if toggle else 0),)) + b"\x00" * 7

    @staticmethod
    def _length_code(o: od.Obj, n: int) -> int:
        if o.is_string:
            return 0
        if n > o.size:
            return ABORT_LENGTH_HIGH
        if n < o.size:
            return ABORT_LENGTH_LOW
        return 0

    def _finish_download(self, o: od.Obj, payload: bytes) -> bytes:
        code = self._length_code(o, len(payload))
        if not code:
            code = self.node.sdo_write(o, o.decode(payload))
        if code:
            return sdo.abort(o.index, o.sub, code)
        return sdo.download_response(o.index, o.sub)
