"""The generic safety state machine: IDLE → ARMING → RUNNING → SAFE / ESTOP, every move with its cause.

It knows no device: each rig's limiter decides what each state puts on the wire (the finger's floor
torque, the elbow's brakes). Causes are kept for the run summary, status and the log.

Once the rig is shut down (IDLE on its safe command until it is disarmed, or an e-stop kept to the
end) nothing latches SAFE any more: a fault then (deadline misses of a loaded machine while the daemon
winds down, a bus lost as the emulator stops) changes nothing on the wire, so it is logged and kept in
`after_shutdown`, and the run's final state and exit code stay those of the run. An e-stop still
latches.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

log = logging.getLogger(__name__)


class SafetyState(IntEnum):
    IDLE = 0
    ARMING = 1
    RUNNING = 2
    SAFE = 3
    ESTOP = 4


@dataclass(frozen=True)
class Transition:
    """One change of safety state and why."""

    tick: int
    t_ns: int
    from_state: SafetyState
    to_state: SafetyState
    cause: str

    def as_dict(self, t0_ns: int = 0) -> dict[str, Any]:
        return {
            "tick": self.tick,
            "t_s": round((self.t_ns - t0_ns) / 1e9, 6),
            "from": self.from_state.name,
            "to": self.to_state.name,
            "cause": self.cause,
        }


@dataclass(frozen=True)
class Unlatched:
    """A fault that came after shutdown: reported, not latched."""

    tick: int
    t_ns: int
    cause: str

    def as_dict(self, t0_ns: int = 0) -> dict[str, Any]:
        return {"tick": self.tick, "t_s": round((self.t_ns - t0_ns) / 1e9, 6), "cause": self.cause}


_ALLOWED: dict[SafetyState, frozenset[SafetyState]] = {
    SafetyState.IDLE: frozenset({SafetyState.ARMING, SafetyState.SAFE, SafetyState.ESTOP}),
    SafetyState.ARMING: frozenset(
        {SafetyState.RUNNING, SafetyState.SAFE, SafetyState.ESTOP, SafetyState.IDLE}
    ),
    SafetyState.RUNNING: frozenset({SafetyState.SAFE, SafetyState.ESTOP, SafetyState.IDLE}),
    SafetyState.SAFE: frozenset({SafetyState.ESTOP, SafetyState.IDLE, SafetyState.ARMING}),
    SafetyState.ESTOP: frozenset({SafetyState.IDLE}),
}

# Plain ints for the loop's per-tick comparisons (IntEnum compares cost ~0.5 µs each).
RUNNING = int(SafetyState.RUNNING)


class Supervisor:
    """One rig's safety state and the history of how it got there."""

    def __init__(self, rig: str = "") -> None:
        self.rig = rig
        self.state = SafetyState.IDLE
        self.state_int = int(SafetyState.IDLE)
        self.transitions: list[Transition] = []
        self.shut_down = False  # set by the sequencer at shutdown: from then on no fault latches
        self.after_shutdown: list[Unlatched] = []

    def transition(self, to: SafetyState, cause: str, tick: int, t_ns: int) -> bool:
        """Move to `to` if the state machine allows it; every move is logged with its cause."""
        if to == self.state or to not in _ALLOWED[self.state]:
            return False
        tr = Transition(tick, t_ns, self.state, to, cause)
        self.transitions.append(tr)
        level = logging.WARNING if to in (SafetyState.SAFE, SafetyState.ESTOP) else logging.INFO
        log.log(
            level,
            "%ssafety %s -> %s at tick %d: %s",
            f"{self.rig}: " if self.rig else "",
            tr.from_state.name,
            to.name,
            tick,
            cause,
        )
        self.state = to
        self.state_int = int(to)
        return True

    def fault(self, cause: str, tick: int, t_ns: int) -> bool:
        """Latch the safe state (an e-stop stays an e-stop); after shutdown, only report the cause."""
        if self.state in (SafetyState.SAFE, SafetyState.ESTOP):
            return False
        if self.shut_down:
            self.after_shutdown.append(Unlatched(tick, t_ns, cause))
            log.warning(
                "%safter shutdown, at tick %d (not latched: already on the safe command): %s",
                f"{self.rig}: " if self.rig else "",
                tick,
                cause,
            )
            return False
        return self.transition(SafetyState.SAFE, cause, tick, t_ns)

    def estop(self, cause: str, tick: int, t_ns: int) -> None:
        self.transition(SafetyState.ESTOP, cause, tick, t_ns)

    @property
    def running(self) -> bool:
        return self.state_int == RUNNING

    def summary(self, t0_ns: int = 0) -> list[dict[str, Any]]:
        """Every transition, with times relative to `t0_ns` (the run's start)."""
        return [t.as_dict(t0_ns) for t in self.transitions]
