"""The generic safety state machine: IDLE → ARMING → RUNNING → SAFE / ESTOP, every move with its cause.

It knows no device: each rig's limiter decides what each state puts on the wire (the finger's floor
torque, the elbow's brakes). Causes are kept for the run summary, status and the log. The moves are
the rows of the lifecycle table (`lifecycle.py`); the supervisor holds the rig's lifecycle state,
moves it by that table and records each move that changes the safety state.

Once the rig is shut down (IDLE on its safe command until it is disarmed, or an e-stop kept to the
end) nothing latches SAFE any more: a fault then (deadline misses of a loaded machine while the daemon
winds down, a bus lost as the emulator stops) changes nothing on the wire, so it is logged and kept in
`after_shutdown`, and the run's final state and exit code stay those of the run. An e-stop still
latches.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from spinal.firmware_host.lifecycle import ALLOWED, AS_STATE, ROWS, Do, Event, Row, SafetyState, Stage, State

log = logging.getLogger(__name__)

__all__ = ["RUNNING", "SafetyState", "Supervisor", "Transition", "Unlatched"]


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


# Plain ints for the loop's per-tick comparisons (IntEnum compares cost ~0.5 µs each).
RUNNING = int(SafetyState.RUNNING)
_FAULT, _ESTOP = Event.FAULT, Event.ESTOP
_SAFE_OR_ESTOP = (SafetyState.SAFE, SafetyState.ESTOP)


class Supervisor:
    """One rig's lifecycle state and the history of how it got there."""

    def __init__(self, rig: str = "") -> None:
        self.rig = rig
        self.life = State.IDLE
        self.state = SafetyState.IDLE
        self.state_int = int(SafetyState.IDLE)
        self.transitions: list[Transition] = []
        self.after_shutdown: list[Unlatched] = []
        self._rows = ROWS[State.IDLE]

    def fire(self, event: Event, cause: str, tick: int, t_ns: int) -> Row | None:
        """Apply the table's row for (state, event), if there is one; the caller does its actions."""
        row = self._rows.get(event)
        if row is None:
            return None
        if row.to is not self.life:
            self._move(row.to, cause, tick, t_ns)
        if Do.LOG_UNLATCHED in row.actions:
            self.after_shutdown.append(Unlatched(tick, t_ns, cause))
            log.warning(
                "%safter shutdown, at tick %d (not latched: already on the safe command): %s",
                f"{self.rig}: " if self.rig else "",
                tick,
                cause,
            )
        return row

    def _move(self, to: State, cause: str, tick: int, t_ns: int) -> None:
        if to.safety is not self.state:
            tr = Transition(tick, t_ns, self.state, to.safety, cause)
            self.transitions.append(tr)
            level = logging.WARNING if to.safety in _SAFE_OR_ESTOP else logging.INFO
            log.log(
                level,
                "%ssafety %s -> %s at tick %d: %s",
                f"{self.rig}: " if self.rig else "",
                tr.from_state.name,
                tr.to_state.name,
                tick,
                cause,
            )
        self.life = to
        self.state = to.safety
        self.state_int = int(to.safety)
        self._rows = ROWS[to]

    def transition(self, to: SafetyState, cause: str, tick: int, t_ns: int) -> bool:
        """Move to the safety state `to` directly, if the table makes that move (tests, tools)."""
        target = AS_STATE[self.life.stage].get(to)
        if to is self.state or to not in ALLOWED[self.state] or target is None:
            return False
        self._move(target, cause, tick, t_ns)
        return True

    def fault(self, cause: str, tick: int, t_ns: int) -> bool:
        """Latch the safe state (an e-stop stays an e-stop); after shutdown, only report the cause."""
        before = self.state
        self.fire(_FAULT, cause, tick, t_ns)
        return self.state is not before

    def estop(self, cause: str, tick: int, t_ns: int) -> None:
        """Latch ESTOP (the sequencer's e-stop also sends it to the wire)."""
        self.fire(_ESTOP, cause, tick, t_ns)

    @property
    def shut_down(self) -> bool:
        """From the shutdown on, no fault latches."""
        return self.life.stage is not Stage.RUN

    @property
    def running(self) -> bool:
        return self.state_int == RUNNING

    def summary(self, t0_ns: int = 0) -> list[dict[str, Any]]:
        """Every transition, with times relative to `t0_ns` (the run's start)."""
        return [t.as_dict(t0_ns) for t in self.transitions]
