"""A SensorFrame's status bits and the rig's states, as plain ints from `firmware_protocol`
(SPEC §3 and §5): named here once so that no module or test spells out 0x1 or 0x2."""

from __future__ import annotations

from firmware_protocol import RigState, SensorStatus

STATUS_ARMED = int(SensorStatus.ARMED)
STATUS_FAULTED = int(SensorStatus.FAULTED)
STATUS_UPPER_VALID = int(SensorStatus.UPPER_VALID)  # the sensor the controllers use (x1_m)
STATUS_LOWER_VALID = int(SensorStatus.LOWER_VALID)

STATE_IDLE = int(RigState.IDLE)
STATE_ARMED = int(RigState.ARMED)
STATE_FAULTED = int(RigState.FAULTED)

_BITS = {RigState.IDLE: 0, RigState.ARMED: STATUS_ARMED, RigState.FAULTED: STATUS_FAULTED}
#: The status bits a rig in each state sets, indexed by the state (a tuple: the rig model
#: reads it every frame; a KeyError here if RigState stops being 0..n-1).
STATE_BITS: tuple[int, ...] = tuple(_BITS[RigState(i)] for i in range(len(RigState)))


def bits_of_state(state: int) -> int:
    """The status bits of a rig state as a reply reports it; 0 for a state the protocol does
    not define (the host then sees neither ARMED nor FAULTED)."""
    return STATE_BITS[state] if 0 <= state < len(STATE_BITS) else 0
