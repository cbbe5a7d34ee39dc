"""EPOS4 object dictionary: indices, types, access, defaults (docs/design.md §4).

One table (:data:`OBJECTS`) is the single source for the emulator's dictionary, the driver's
SDO configuration and the tests that build a ``canopen`` ObjectDictionary from it. Types are
CiA 301 basic types; ``fmt`` is the little-endian struct code of the value on the wire;
``vs`` (VISIBLE_STRING) objects hold ``bytes`` and are read with a segmented upload when
longer than 4 bytes.

Every entry names the source of its value and range (``source``): CiA 301 (communication
profile), CiA 402 (drive profile), the EPOS4 Firmware Specification (maxon) as we know it
(not checked against the document itself here; docs/design.md §4 is the project's reference),
the motor data sheet (EC 60 flat, docs/design.md §4), or "emulator" where the value is this
emulator's own choice (a real drive answers its own value there). Defaults marked
``plus_node_id`` are base + node id (CiA 301 pre-defined connection set).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Optional

# CiA 301 data types: name -> (struct format, size in bytes, canopen datatype code)
TYPES = {
    "u8": ("<B", 1, 0x05), "u16": ("<H", 2, 0x06), "u32": ("<I", 4, 0x07),
    "i8": ("<b", 1, 0x02), "i16": ("<h", 2, 0x03), "i32": ("<i", 4, 0x04),
    "vs": ("", 0, 0x09),     # VISIBLE_STRING: any length (ASCII), value held as bytes
}

# sources of values / ranges (Obj.source)
CIA301 = "CiA 301"
CIA402 = "CiA 402"
EPOS4_FW = "EPOS4 Firmware Specification"
MOTOR = "EC 60 flat data sheet (docs/design.md §4)"
EMULATOR = "emulator"

# objects the driver uses
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
ERROR_HISTORY = 0x1003       # :00 number of errors (write 0 clears), :01..:05 newest first
COB_ID_SYNC = 0x1005
DEVICE_NAME = 0x1008
HARDWARE_VERSION = 0x1009
SOFTWARE_VERSION = 0x100A
STORE_PARAMETERS = 0x1010     # :01 write "save" (0x65766173)
RESTORE_DEFAULTS = 0x1011     # :01 write "load" (0x64616F6C)
COB_ID_EMCY = 0x1014
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
IDENTITY = 0x1018
RPDO_COMM = 0x1400          # + n (0..3)
RPDO_MAP = 0x1600
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00
NODE_ID = 0x2000
MOTOR_DATA = 0x3001          # :01 nominal current mA, :02 output current limit mA, :03 pole pairs, :05 torque constant uNm/A
CURRENT_ACTUAL = 0x30D1      # :01 averaged mA, :02 actual mA
VELOCITY_ACTUAL_AVG = 0x30D3  # :01 averaged rpm
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064      # increments: 6 x pole pairs per revolution (Hall sensors only)
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MOTOR_RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
MAX_MOTOR_SPEED = 0x6080
PROFILE_ACCEL = 0x6083        # rpm/s, profile velocity mode ramp up
PROFILE_DECEL = 0x6084        # rpm/s, ramp down (and halt)
QUICK_STOP_DECEL = 0x6085
INTERPOLATION_PERIOD = 0x60C2   # :01 value, :02 exponent
TARGET_VELOCITY = 0x60FF
SUPPORTED_DRIVE_MODES = 0x6502

SIGNATURE_SAVE = 0x65766173   # "save" in ASCII, little endian (CiA 301 0x1010)
SIGNATURE_LOAD = 0x64616F6C   # "load" (CiA 301 0x1011)
DEVICE_NAME_EPOS4 = b"EPOS4"
HALL_INCREMENTS_PER_POLE_PAIR = 6   # 3 Hall sensors: 6 edges per electrical turn (docs/design.md §8)

MODE_PV = 3
MODE_CSV = 9
MODE_CST = 10
VALID_MODES = (-1, 1, 3, 6, 8, 9, 10, 11, 13, 14, 15)   # EPOS4 0x6060 value set (accepts)
SUPPORTED_MODES = (MODE_PV, MODE_CSV, MODE_CST)          # what the emulator runs
# CiA 402 0x6502 bit of each mode of operation (bit 0 pp, 2 pv, 5 hm, 7 csp, 8 csv, 9 cst)
DRIVE_MODE_BITS = {1: 1 << 0, 3: 1 << 2, 6: 1 << 5, 7: 1 << 6, 8: 1 << 7, 9: 1 << 8, 10: 1 << 9}


@dataclass(frozen=True)
class Obj:
    index: int
    sub: int
    name: str
    type: str
    access: str            # "ro" | "rw" | "wo" | "const"
    default: int = 0
    min: Optional[int] = None
    max: Optional[int] = None
    pdo: bool = False      # mappable
    source: str = ""       # where the value / range comes from (CIA301, CIA402, EPOS4_FW, ...)
    plus_node_id: bool = False   # the default is base + node id

    @property
    def fmt(self) -> str:
        return TYPES[self.type][0]

    @property
    def is_string(self) -> bool:
        return self.type == "vs"

    @property
    def size(self) -> int:
        """Bytes on the wire (a string: its default's length)."""
        return len(self.default) if self.is_string else TYPES[self.type][1]

    @property
    def bits(self) -> int:
        return 8 * self.size

    def encode(self, value) -> bytes:
        return bytes(value) if self.is_string else struct.pack(self.fmt, value)

    def decode(self, data: bytes):
        return bytes(data) if self.is_string else struct.unpack(self.fmt, data)[0]


def _pdo_objects() -> list[Obj]:
    out = []
    for n in range(4):
        out += [
            Obj(RPDO_COMM + n, 0, f"RxPDO{n + 1} comm: highest sub", "u8", "const", 2, source=CIA301),
            Obj(RPDO_COMM + n, 1, f"RxPDO{n + 1} COB-ID", "u32", "rw",
                (0x200 + 0x100 * n) | (0 if n == 0 else 0x80000000), source=CIA301, plus_node_id=True),
            Obj(RPDO_COMM + n, 2, f"RxPDO{n + 1} transmission type", "u8", "rw", 255, source=CIA301),
            Obj(TPDO_COMM + n, 0, f"TxPDO{n + 1} comm: highest sub", "u8", "const", 3, source=CIA301),
            Obj(TPDO_COMM + n, 1, f"TxPDO{n + 1} COB-ID", "u32", "rw",
                (0x180 + 0x100 * n) | (0 if n == 0 else 0x80000000), source=CIA301, plus_node_id=True),
            Obj(TPDO_COMM + n, 2, f"TxPDO{n + 1} transmission type", "u8", "rw", 255, source=CIA301),
            # inhibit time, 100 us units: minimum gap between two event-driven (254/255) sends
            Obj(TPDO_COMM + n, 3, f"TxPDO{n + 1} inhibit time (100 us)", "u16", "rw", 0, source=CIA301),
            # 8 entries: a classic CAN frame holds 64 bits (docs/design.md §4 says 12; only 8 subs exist)
            Obj(RPDO_MAP + n, 0, f"RxPDO{n + 1} mapping: count", "u8", "rw", 1 if n == 0 else 0, 0, 8,
                source=CIA301),
            Obj(TPDO_MAP + n, 0, f"TxPDO{n + 1} mapping: count", "u8", "rw", 1 if n == 0 else 0, 0, 8,
                source=CIA301),
        ]
        for k in range(1, 9):
            out.append(Obj(RPDO_MAP + n, k, f"RxPDO{n + 1} mapped object {k}", "u32", "rw",
                           0x60400010 if (n == 0 and k == 1) else 0, source=EPOS4_FW))
            out.append(Obj(TPDO_MAP + n, k, f"TxPDO{n + 1} mapped object {k}", "u32", "rw",
                           0x60410010 if (n == 0 and k == 1) else 0, source=EPOS4_FW))
    return out


OBJECTS: tuple[Obj, ...] = tuple([
    # -- CiA 301 communication area
    Obj(DEVICE_TYPE, 0, "Device type", "u32", "ro", 0x00020192, source=CIA402),   # servo drive, profile 402
    Obj(ERROR_REGISTER, 0, "Error register", "u8", "ro", 0, pdo=True, source=CIA301),
    # number of errors: rises with each EMCY (max 5 = the entries), only 0 may be written (clears)
    Obj(ERROR_HISTORY, 0, "Error history: number of errors", "u8", "rw", 0, source=CIA301),
    *[Obj(ERROR_HISTORY, k, f"Error history {k} (newest first)", "u32", "ro", 0, source=EPOS4_FW)
      for k in range(1, 6)],
    # SYNC consumer only: bit 30 (generate) and bit 29 (29-bit id) are refused
    Obj(COB_ID_SYNC, 0, "COB-ID SYNC", "u32", "rw", 0x00000080, source=CIA301),
    Obj(DEVICE_NAME, 0, "Manufacturer device name", "vs", "const", DEVICE_NAME_EPOS4, source=EPOS4_FW),
    Obj(HARDWARE_VERSION, 0, "Manufacturer hardware version", "vs", "const", b"6552 (emulated)",
        source=EMULATOR),                       # matches 0x1018:02 product code 0x6552....
    Obj(SOFTWARE_VERSION, 0, "Manufacturer software version", "vs", "const", b"0170 (emulated)",
        source=EMULATOR),                       # matches 0x1018:03 revision 0x0170....
    # read 1: the device saves / restores on command; write the signature to do it
    Obj(STORE_PARAMETERS, 0, "Store parameters: highest sub", "u8", "const", 1, source=CIA301),
    Obj(STORE_PARAMETERS, 1, "Save all parameters", "u32", "rw", 1, source=CIA301),
    Obj(RESTORE_DEFAULTS, 0, "Restore default parameters: highest sub", "u8", "const", 1, source=CIA301),
    Obj(RESTORE_DEFAULTS, 1, "Restore all default parameters", "u32", "rw", 1, source=CIA301),
    Obj(COB_ID_EMCY, 0, "COB-ID EMCY", "u32", "rw", 0x80, source=CIA301, plus_node_id=True),
    Obj(CONSUMER_HEARTBEAT, 0, "Consumer heartbeat: highest sub", "u8", "const", 1, source=EPOS4_FW),
    Obj(CONSUMER_HEARTBEAT, 1, "Consumer heartbeat time 1", "u32", "rw", 0, source=CIA301),
    Obj(PRODUCER_HEARTBEAT, 0, "Producer heartbeat time (ms)", "u16", "rw", 0, source=CIA301),
    Obj(IDENTITY, 0, "Identity: highest sub", "u8", "const", 4, source=CIA301),
    Obj(IDENTITY, 1, "Vendor id", "u32", "ro", 0x000000FB, source=EPOS4_FW),   # maxon motor ag
    Obj(IDENTITY, 2, "Product code", "u32", "ro", 0x65520000, source=EMULATOR),
    Obj(IDENTITY, 3, "Revision number", "u32", "ro", 0x01700000, source=EMULATOR),
    Obj(IDENTITY, 4, "Serial number", "u32", "ro", 0, source=EMULATOR),     # 0x1000 + node id
    *_pdo_objects(),
    # -- maxon specific
    # the active node id is the emulator's configuration (the DIP switches of a real drive);
    # a written value is kept (and saved by 0x1010) but changes no COB-ID
    Obj(NODE_ID, 0, "Node-ID", "u8", "rw", 0, 1, 127, source=EPOS4_FW, plus_node_id=True),
    Obj(MOTOR_DATA, 0, "Motor data: highest sub", "u8", "const", 5, source=EPOS4_FW),
    Obj(MOTOR_DATA, 1, "Nominal current (mA)", "u32", "rw", 7250, 1, 30000, source=MOTOR),
    Obj(MOTOR_DATA, 2, "Output current limit (mA)", "u32", "rw", 5000, 1, 30000, source=EPOS4_FW),
    Obj(MOTOR_DATA, 3, "Number of pole pairs", "u8", "rw", 7, 1, 255, source=MOTOR),     # EC 60 flat 100 W (docs/design.md §4), as the physics' Hall model
    Obj(MOTOR_DATA, 4, "Thermal time constant winding (0.1 s)", "u16", "rw", 400, source=MOTOR),
    Obj(MOTOR_DATA, 5, "Torque constant (uNm/A)", "u32", "rw", 52500, 1, 10_000_000, source=MOTOR),
    Obj(CURRENT_ACTUAL, 1, "Current actual averaged (mA)", "i32", "ro", 0, pdo=True, source=EPOS4_FW),
    Obj(CURRENT_ACTUAL, 2, "Current actual (mA)", "i32", "ro", 0, pdo=True, source=EPOS4_FW),
    Obj(VELOCITY_ACTUAL_AVG, 1, "Velocity actual averaged (rpm)", "i32", "ro", 0, pdo=True, source=EPOS4_FW),
    # -- CiA 402 drive profile
    Obj(ERROR_CODE, 0, "Error code", "u16", "ro", 0, pdo=True, source=CIA402),
    Obj(CONTROLWORD, 0, "Controlword", "u16", "rw", 0, pdo=True, source=CIA402),
    Obj(STATUSWORD, 0, "Statusword", "u16", "ro", 0, pdo=True, source=CIA402),
    Obj(QUICK_STOP_OPTION, 0, "Quick stop option code", "i16", "rw", 6, 0, 8, source=EPOS4_FW),
    Obj(MODES_OF_OPERATION, 0, "Modes of operation", "i8", "rw", 0, pdo=True, source=EPOS4_FW),
    Obj(MODES_DISPLAY, 0, "Modes of operation display", "i8", "ro", 0, pdo=True, source=CIA402),
    # position units = Hall increments, 6 x pole pairs (0x3001:03) per revolution; wraps at 2^31
    Obj(POSITION_ACTUAL, 0, "Position actual value (inc)", "i32", "ro", 0, pdo=True, source=EPOS4_FW),
    Obj(VELOCITY_ACTUAL, 0, "Velocity actual value (rpm)", "i32", "ro", 0, pdo=True, source=EPOS4_FW),
    Obj(TARGET_TORQUE, 0, "Target torque (per mille of 0x6076)", "i16", "rw", 0, pdo=True, source=CIA402),
    Obj(MOTOR_RATED_TORQUE, 0, "Motor rated torque (uNm)", "u32", "rw", 380_000, 1, 100_000_000, source=MOTOR),
    Obj(TORQUE_ACTUAL, 0, "Torque actual value (per mille)", "i16", "ro", 0, pdo=True, source=CIA402),
    Obj(MAX_MOTOR_SPEED, 0, "Max motor speed (rpm)", "u32", "rw", 4300, 1, 100_000, source=MOTOR),
    # acceleration units = velocity units (rpm, 0x60A9) per second
    Obj(PROFILE_ACCEL, 0, "Profile acceleration (rpm/s)", "u32", "rw", 10000, 1, 0xFFFFFFFF, pdo=True,
        source=EPOS4_FW),
    Obj(PROFILE_DECEL, 0, "Profile deceleration (rpm/s)", "u32", "rw", 10000, 1, 0xFFFFFFFF, pdo=True,
        source=EPOS4_FW),
    Obj(QUICK_STOP_DECEL, 0, "Quick stop deceleration (rpm/s)", "u32", "rw", 5000, 1, 10_000_000,
        source=EMULATOR),
    Obj(INTERPOLATION_PERIOD, 0, "Interpolation period: highest sub", "u8", "const", 2, source=CIA402),
    Obj(INTERPOLATION_PERIOD, 1, "Interpolation time period value", "u8", "rw", 0, source=CIA402),
    Obj(INTERPOLATION_PERIOD, 2, "Interpolation time index", "i8", "rw", -3, -3, -3, source=EPOS4_FW),
    Obj(TARGET_VELOCITY, 0, "Target velocity (rpm)", "i32", "rw", 0, pdo=True, source=CIA402),
    # the modes this emulator runs (PV, CSV, CST; CiA 402 bits 2, 8, 9). A real EPOS4 also
    # sets the bits of PPM, HMM and CSP (bits 0, 5, 7), which the emulator does not run.
    Obj(SUPPORTED_DRIVE_MODES, 0, "Supported drive modes", "u32", "ro",
        sum(DRIVE_MODE_BITS[m] for m in SUPPORTED_MODES), source=EMULATOR),
])

BY_KEY: dict[tuple[int, int], Obj] = {(o.index, o.sub): o for o in OBJECTS}
INDICES: frozenset[int] = frozenset(o.index for o in OBJECTS)


def lookup(index: int, sub: int) -> Obj:
    return BY_KEY[(index, sub)]


def mapping_entry(index: int, sub: int) -> int:
    """PDO mapping value: index << 16 | sub << 8 | bit length."""
    return (index << 16) | (sub << 8) | lookup(index, sub).bits


def default_for(o: Obj, node_id: int):
    """The value ``o`` has after a reset on node ``node_id``."""
    return o.default + node_id if o.plus_node_id else o.default


def describe(index: int, sub: int) -> str:
    o = BY_KEY.get((index, sub))
    return f"0x{index:04X}:{sub:02X}" + (f" ({o.name})" if o else "")
