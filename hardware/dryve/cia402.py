"""CiA 402 drive state machine: statusword decoding, controlword commands, bring-up path.

Statusword bits (6041h): 0 ready to switch on, 1 switched on, 2 operation enabled, 3 fault,
4 voltage enabled, 5 quick stop (0 = active), 6 switch on disabled, 7 warning, 9 remote (dryve: the
DI7 enable input; motion only while 1), 10 target reached, 11 internal limit active, 12 set-point
acknowledged (profile position) / homing attained (homing) / target followed (cyclic synchronous),
13 following error (profile position, cyclic synchronous) / homing error (homing).

Controlword (6040h): bits 0-3 and 7 select the command; bit 4 new set-point (profile position, a
rising edge) or homing start (homing); bit 5 change set immediately; bit 6 relative; bit 7 fault
reset (rising edge); bit 8 halt.
"""

from __future__ import annotations

from enum import Enum

# statusword bits
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_SETPOINT_ACK = 1 << 12  # profile position; homing attained in homing mode
SW_HOMING_ATTAINED = 1 << 12
SW_FOLLOWING_ERROR = 1 << 13  # profile position / CSP; homing error in homing mode
SW_HOMING_ERROR = 1 << 13

# controlword bits and commands
CW_SWITCH_ON = 1 << 0
CW_ENABLE_VOLTAGE = 1 << 1
CW_QUICK_STOP = 1 << 2  # 0 = quick stop
CW_ENABLE_OPERATION = 1 << 3
CW_NEW_SETPOINT = 1 << 4  # homing: start homing
CW_CHANGE_IMMEDIATELY = 1 << 5
CW_RELATIVE = 1 << 6
CW_FAULT_RESET = 1 << 7
CW_HALT = 1 << 8

CMD_SHUTDOWN = 0x06
CMD_SWITCH_ON = 0x07
CMD_ENABLE_OPERATION = 0x0F
CMD_DISABLE_VOLTAGE = 0x00
CMD_QUICK_STOP = 0x02
CMD_DISABLE_OPERATION = 0x07
CMD_FAULT_RESET = 0x80


class State(Enum):
    """The CiA 402 power states."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"
    UNKNOWN = "unknown"

    def __str__(self) -> str:
        return self.value


#: (mask, value) of bits 0-3, 5, 6 for each state (CiA 402 table "state coding").
_CODING: list[tuple[int, int, State]] = [
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
]

#: The statusword bits 0-6 the emulator shows in each state.
STATE_BITS: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23,
    State.OPERATION_ENABLED: 0x27,
    State.QUICK_STOP_ACTIVE: 0x07,
    State.FAULT_REACTION_ACTIVE: 0x0F,
    State.FAULT: 0x08,
}


def decode_state(statusword: int) -> State:
    """The CiA 402 state a statusword shows."""
    for mask, value, state in _CODING:
        if statusword & mask == value:
            return state
    return State.UNKNOWN


def next_command(state: State) -> int | None:
    """The controlword command that moves ``state`` one step towards *operation enabled*.

    ``None`` for *operation enabled* (nothing to do) and for states a command cannot leave
    (fault: needs a fault reset; not ready / fault reaction: transient).
    """
    return {
        State.SWITCH_ON_DISABLED: CMD_SHUTDOWN,
        State.READY_TO_SWITCH_ON: CMD_SWITCH_ON,
        State.SWITCHED_ON: CMD_ENABLE_OPERATION,
        State.QUICK_STOP_ACTIVE: CMD_ENABLE_OPERATION,
    }.get(state)


def describe_statusword(sw: int) -> str:
    """A short human-readable summary, e.g. ``operation enabled, remote, target reached``."""
    parts = [str(decode_state(sw))]
    for bit, name in (
        (SW_REMOTE, "remote"),
        (SW_TARGET_REACHED, "target reached"),
        (SW_INTERNAL_LIMIT, "internal limit"),
        (1 << 12, "bit12"),
        (1 << 13, "bit13"),
        (SW_WARNING, "warning"),
    ):
        if sw & bit:
            parts.append(name)
    return ", ".join(parts)


def fault_reason(statusword: int) -> str | None:
    """Why a drive showing ``statusword`` cannot follow set-points now, or ``None`` when it can: a fault (bit 3),
    the DI7 enable input off (bit 9, dryve "remote"), or a power state other than *operation enabled*."""
    if statusword & SW_FAULT:
        return f"drive fault (statusword {statusword:#06x})"
    if not statusword & SW_REMOTE:
        return f"enable input DI7 off (statusword {statusword:#06x})"
    state = decode_state(statusword)
    if state is not State.OPERATION_ENABLED:
        return f"drive left operation enabled ({state})"
    return None
