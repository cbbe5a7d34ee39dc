"""CiA 402 drive state machine as data (spec transition numbers in comments).

States are an Enum; ``STATUS_TABLE`` maps each state to (mask, value) of the statusword;
``TRANSITIONS`` maps (from, to) to the controlword that requests it. The emulator and the
driver both use these tables; neither encodes the states anywhere else.
"""
from __future__ import annotations

from enum import IntEnum


class State(IntEnum):
    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7
    UNKNOWN = 8


# statusword: state -> (mask, value)
STATUS_TABLE = {
    State.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    State.SWITCH_ON_DISABLED: (0x4F, 0x40),
    State.READY_TO_SWITCH_ON: (0x6F, 0x21),
    State.SWITCHED_ON: (0x6F, 0x23),
    State.OPERATION_ENABLED: (0x6F, 0x27),
    State.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    State.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    State.FAULT: (0x4F, 0x08),
}

SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020          # 1: quick stop NOT active
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400

# controlword commands
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_OPERATION = 0x0007
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080         # rising edge of bit 7

# (from, to) -> controlword (CiA 402 transition number)
TRANSITIONS = {
    (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON): CW_SHUTDOWN,        # 2
    (State.READY_TO_SWITCH_ON, State.SWITCHED_ON): CW_SWITCH_ON,              # 3
    (State.SWITCHED_ON, State.OPERATION_ENABLED): CW_ENABLE_OPERATION,        # 4
    (State.OPERATION_ENABLED, State.SWITCHED_ON): CW_DISABLE_OPERATION,       # 5
    (State.SWITCHED_ON, State.READY_TO_SWITCH_ON): CW_SHUTDOWN,               # 6
    (State.READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,  # 7
    (State.OPERATION_ENABLED, State.READY_TO_SWITCH_ON): CW_SHUTDOWN,         # 8
    (State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,  # 9
    (State.SWITCHED_ON, State.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,        # 10
    (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE): CW_QUICK_STOP,        # 11
    (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,  # 12
    (State.FAULT, State.SWITCH_ON_DISABLED): CW_FAULT_RESET,                  # 15
    (State.QUICK_STOP_ACTIVE, State.OPERATION_ENABLED): CW_ENABLE_OPERATION,  # 16
}

# the next state on the way to OPERATION_ENABLED (the driver's bring-up path)
PATH_TO_ENABLED = {
    State.SWITCH_ON_DISABLED: State.READY_TO_SWITCH_ON,
    State.READY_TO_SWITCH_ON: State.SWITCHED_ON,
    State.SWITCHED_ON: State.OPERATION_ENABLED,
    State.QUICK_STOP_ACTIVE: State.SWITCH_ON_DISABLED,
    State.FAULT: State.SWITCH_ON_DISABLED,
}

_ORDER = tuple(STATUS_TABLE.items())


def decode(statusword: int) -> State:
    """The state a statusword shows (UNKNOWN for patterns no state has)."""
    for st, (mask, value) in _ORDER:
        if statusword & mask == value:
            return st
    return State.UNKNOWN


def statusword_of(state: State, voltage: bool = True) -> int:
    """The statusword an EPOS4 shows in ``state`` (remote bit set, voltage bit if powered)."""
    sw = STATUS_TABLE[state][1] | SW_REMOTE
    if state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED):
        sw |= SW_QUICK_STOP
    if voltage and state not in (State.NOT_READY_TO_SWITCH_ON,):
        sw |= SW_VOLTAGE_ENABLED
    return sw


# device control commands (CiA 402 table 'device control commands'): with bit 7 (fault reset)
# clear, each controlword is exactly one of these, decided bit by bit in this order
CMD_DISABLE_VOLTAGE, CMD_QUICK_STOP, CMD_SHUTDOWN, CMD_SWITCH_ON, CMD_ENABLE_OPERATION = range(5)


def device_command(cw: int) -> int:
    """The device control command a controlword (bit 7 clear) gives: one of the CMD_* values."""
    if not cw & 0x02:
        return CMD_DISABLE_VOLTAGE          # xxxx xx0x
    if not cw & 0x04:
        return CMD_QUICK_STOP               # xxxx x01x
    if not cw & 0x01:
        return CMD_SHUTDOWN                 # xxxx x110
    if not cw & 0x08:
        return CMD_SWITCH_ON                # xxxx 0111
    return CMD_ENABLE_OPERATION             # xxxx 1111


# device side: (state, command) -> next state (CiA 402 transition number); a pair not listed
# leaves the state as it is
NEXT_STATE = {
    (State.SWITCH_ON_DISABLED, CMD_SHUTDOWN): State.READY_TO_SWITCH_ON,                # 2
    (State.READY_TO_SWITCH_ON, CMD_DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,         # 7
    (State.READY_TO_SWITCH_ON, CMD_QUICK_STOP): State.SWITCH_ON_DISABLED,              # 7
    (State.READY_TO_SWITCH_ON, CMD_SWITCH_ON): State.SWITCHED_ON,                      # 3
    (State.READY_TO_SWITCH_ON, CMD_ENABLE_OPERATION): State.OPERATION_ENABLED,         # 3 + 4
    (State.SWITCHED_ON, CMD_DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,                # 10
    (State.SWITCHED_ON, CMD_QUICK_STOP): State.SWITCH_ON_DISABLED,                     # 10
    (State.SWITCHED_ON, CMD_SHUTDOWN): State.READY_TO_SWITCH_ON,                       # 6
    (State.SWITCHED_ON, CMD_ENABLE_OPERATION): State.OPERATION_ENABLED,                # 4
    (State.OPERATION_ENABLED, CMD_DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,          # 9
    (State.OPERATION_ENABLED, CMD_QUICK_STOP): State.QUICK_STOP_ACTIVE,                # 11
    (State.OPERATION_ENABLED, CMD_SHUTDOWN): State.READY_TO_SWITCH_ON,                 # 8
    (State.OPERATION_ENABLED, CMD_SWITCH_ON): State.SWITCHED_ON,                       # 5
    (State.QUICK_STOP_ACTIVE, CMD_DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,          # 12
    (State.QUICK_STOP_ACTIVE, CMD_ENABLE_OPERATION): State.OPERATION_ENABLED,          # 16
}


def next_state(state: State, cw: int, prev_cw: int) -> State:
    """Device side: the state after controlword ``cw`` (CiA 402 table 'device control commands')."""
    if state == State.FAULT:
        if cw & 0x80 and not prev_cw & 0x80:
            return State.SWITCH_ON_DISABLED                     # 15
        return state
    if cw & 0x80:
        return state                                            # fault reset outside fault: ignored
    return NEXT_STATE.get((state, device_command(cw)), state)


# next_state as a table, for the emulator's per-SYNC controlword (the same function, evaluated
# once per input here): it reads only bits 0-3 and 7 of the controlword and bit 7 of the previous
# one, so (state, cw & 0x8F, prev_cw & 0x80) is its whole input
NEXT_STATE_OF = {(st, cw, pb): next_state(st, cw, pb)
                 for st in State for cw in range(0x90) if cw & 0x70 == 0 for pb in (0, 0x80)}
