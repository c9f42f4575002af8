"""The daemon's lifecycle (the states its heartbeat carries), its watchdog faults and the
recovery from FAULT.

::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE <--> SAFE_STOP
                                 ^    ^                  |            |
                                 |    +-- deactivate ----+------------+
                                 |
                                 +--reconfigure-- FAULT <--fault-- INACTIVE / ACTIVE / SAFE_STOP
    any --shutdown--> FINALIZED

* ACTIVE: data verified, the controller drives (no goal or goal reached: a
  zero command, still ACTIVE - standing still is not an error);
* SAFE_STOP: a watchdog tripped (LOCISS silent, encoders stale, E2E not
  valid, link down, base fault); zero command, supervising, back to ACTIVE by
  itself when every fault has cleared;
* FAULT: something waiting alone does not fix (the base's wheel count differs
  from the config, a bug in the cycle); zero command.  The faults are latched
  until the daemon leaves FAULT, which it does as ros2_control's hardware
  components do (error -> configure -> activate): once its inputs have been
  valid for ``fault_recovery_cycles`` consecutive cycles (:class:`FaultRecovery`),
  it reconfigures its drivers (INACTIVE) and activates them again; the data
  are then verified anew (SAFE_STOP until they are) before the robot moves.
  ``fault_recovery_cycles = 0`` keeps FAULT until a restart.

The states are :class:`drivers.messages.RuntimeState`, i.e. the DBC's
``HEARTBEAT_RUNTIME.RuntimeState`` values.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from enum import Enum

from drivers.messages import EmcyCode, RuntimeFault, RuntimeState

__all__ = [
    "RuntimeState",
    "Lifecycle",
    "Fault",
    "FAULT_EMCY",
    "FAULT_BIT",
    "fault_mask",
    "TransitionError",
    "FaultRecovery",
]


class TransitionError(RuntimeError):
    """A lifecycle transition that is not allowed from the current state."""


class Fault(str, Enum):  # noqa: UP042 - str(Fault.X) is "Fault.X"; a StrEnum's would be its value
    """Why the daemon does not drive (SAFE_STOP or FAULT reasons)."""

    LOCISS_SILENT = "locis_silent"  # no verified LOCISS window for locis_silent_cycles cycles
    LOCISS_E2E = "locis_e2e"  # LOCISS frames arrive but their E2E stream is not VALID
    ENCODERS_STALE = "encoders_stale"  # no accepted encoder sample for encoder_stale_s
    ENCODERS_E2E = "encoders_e2e"  # encoder frames arrive but their E2E stream is not VALID
    LINK_DOWN = "link_down"  # the bus is disconnected or bus-off
    BASE_FAULT = "base_fault"  # the base reports FAULT or ESTOP
    CONFIG_MISMATCH = "config_mismatch"  # the base drives another number of wheels (FAULT)
    INTERNAL = "internal"  # an exception in the cycle (FAULT)

    @property
    def fatal(self) -> bool:
        """True for the faults that put the daemon in FAULT instead of SAFE_STOP."""
        return self in (Fault.CONFIG_MISMATCH, Fault.INTERNAL)


#: the EMCY error code the daemon sends when a fault appears
FAULT_EMCY: dict[Fault, EmcyCode] = {
    Fault.LOCISS_SILENT: EmcyCode.RPDO_TIMEOUT,
    Fault.LOCISS_E2E: EmcyCode.E2E_ERROR,
    Fault.ENCODERS_STALE: EmcyCode.RPDO_TIMEOUT,
    Fault.ENCODERS_E2E: EmcyCode.E2E_ERROR,
    Fault.LINK_DOWN: EmcyCode.CAN_ERROR_PASSIVE,
    Fault.BASE_FAULT: EmcyCode.HARDWARE,
    Fault.CONFIG_MISMATCH: EmcyCode.CONFIG_MISMATCH,
    Fault.INTERNAL: EmcyCode.SOFTWARE,
}

#: the bit of each fault in STATUS_RUNTIME.Faults (every fault has one: the operator sees them all)
FAULT_BIT: dict[Fault, RuntimeFault] = {
    Fault.LOCISS_SILENT: RuntimeFault.LOCISS_SILENT,
    Fault.LOCISS_E2E: RuntimeFault.LOCISS_E2E,
    Fault.ENCODERS_STALE: RuntimeFault.ENCODERS_STALE,
    Fault.ENCODERS_E2E: RuntimeFault.ENCODERS_E2E,
    Fault.LINK_DOWN: RuntimeFault.LINK_DOWN,
    Fault.BASE_FAULT: RuntimeFault.BASE_FAULT,
    Fault.CONFIG_MISMATCH: RuntimeFault.CONFIG_MISMATCH,
    Fault.INTERNAL: RuntimeFault.INTERNAL,
}


def fault_mask(faults: Iterable[Fault]) -> RuntimeFault:
    """The STATUS_RUNTIME bitmask of a set of faults."""
    mask = RuntimeFault.NONE
    for f in faults:
        mask |= FAULT_BIT[f]
    return mask


_ALLOWED: dict[str, tuple[tuple[RuntimeState, ...], RuntimeState]] = {
    "configure": ((RuntimeState.UNCONFIGURED,), RuntimeState.INACTIVE),
    "activate": ((RuntimeState.INACTIVE,), RuntimeState.ACTIVE),
    "safe_stop": ((RuntimeState.ACTIVE,), RuntimeState.SAFE_STOP),
    "resume": ((RuntimeState.SAFE_STOP,), RuntimeState.ACTIVE),
    "deactivate": ((RuntimeState.ACTIVE, RuntimeState.SAFE_STOP), RuntimeState.INACTIVE),
    "fault": ((RuntimeState.INACTIVE, RuntimeState.ACTIVE, RuntimeState.SAFE_STOP), RuntimeState.FAULT),
    "reconfigure": ((RuntimeState.FAULT,), RuntimeState.INACTIVE),
}


class Lifecycle:
    """The daemon's state with checked transitions; ``on_change(old, new, reason)`` is
    called after every change (logs, heartbeat, telemetry)."""

    def __init__(self, on_change: Callable[[RuntimeState, RuntimeState, str], None] | None = None) -> None:
        self.state = RuntimeState.UNCONFIGURED
        self.on_change = on_change
        self.transitions = 0
        #: how often each state was entered (a SAFE_STOP or a FAULT counts once however long it lasts)
        self.entries: dict[RuntimeState, int] = {}

    @property
    def driving_allowed(self) -> bool:
        """True only while ACTIVE."""
        return self.state is RuntimeState.ACTIVE

    @property
    def supervising(self) -> bool:
        """True while the cycle runs (ACTIVE or SAFE_STOP)."""
        return self.state in (RuntimeState.ACTIVE, RuntimeState.SAFE_STOP)

    def transition(self, name: str, reason: str = "") -> RuntimeState:
        """Apply transition ``name`` (a key of the table above); raises TransitionError."""
        if name == "shutdown":
            return self._set(RuntimeState.FINALIZED, reason)
        allowed, target = _ALLOWED[name]
        if self.state not in allowed:
            raise TransitionError(f"{name} is not allowed in state {self.state.name}")
        return self._set(target, reason)

    def _set(self, new: RuntimeState, reason: str) -> RuntimeState:
        old, self.state = self.state, new
        if old is not new:
            self.transitions += 1
            self.entries[new] = self.entries.get(new, 0) + 1
            if self.on_change is not None:
                self.on_change(old, new, reason)
        return new


class FaultRecovery:
    """When the daemon leaves FAULT: after ``required`` consecutive FAULT cycles with valid
    inputs (0: never).  A cycle with invalid inputs, or one in another state, starts the count
    again, so a fault that recurs needs the full count of valid cycles each time."""

    def __init__(self, required: int) -> None:
        if required < 0:
            raise ValueError(f"required must be >= 0, got {required}")
        self.required = required
        #: consecutive FAULT cycles with valid inputs so far
        self.streak = 0
        #: FAULTs left by reconfiguring and re-activating, and attempts the drivers refused
        self.recoveries = 0
        self.failures = 0

    def due(self, state: RuntimeState, inputs_valid: bool) -> bool:
        """Count one cycle; True when the daemon should reconfigure and re-activate now."""
        if not self.required or state is not RuntimeState.FAULT or not inputs_valid:
            self.streak = 0
            return False
        self.streak += 1
        return self.streak >= self.required

    def recovered(self) -> None:
        self.recoveries += 1
        self.streak = 0

    def failed(self) -> None:
        self.failures += 1
        self.streak = 0

    def counters(self) -> dict[str, int]:
        return {"recoveries": self.recoveries, "recovery_failures": self.failures, "valid_streak": self.streak}
