"""One rig's lifecycle as one table, (state, event) → (state, actions), as ros2_control's managed
lifecycle has it: a state is what the rig is doing, an event what happened, a row what follows.

The supervisor holds the state and records every move that changes the safety state (IDLE, ARMING,
RUNNING, SAFE, ESTOP: what telemetry and the summary record) with its cause, tick and time; the
sequencer turns what happens (a request, the warm-up's end, a tick of arming, the end of the shutdown
hold) into events and performs the actions of each row. A (state, event) pair the table does not list
leaves the state as it is and does nothing. `docs/architecture.md` prints this table (`make docs`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum, IntEnum


class SafetyState(IntEnum):
    """What telemetry records each rig tick; every lifecycle state is one of these."""

    IDLE = 0
    ARMING = 1
    RUNNING = 2
    SAFE = 3
    ESTOP = 4


class Stage(Enum):
    """The daemon's run: running, holding the safe command after a shutdown, or disarmed to the end."""

    RUN = "run"
    SHUTDOWN = "shutdown"
    DONE = "done"


class State(Enum):
    """A lifecycle state: its safety state, its stage, and what it means."""

    IDLE = ("IDLE", SafetyState.IDLE, Stage.RUN, "the safe command; arms by itself once the warm-up is over")
    DISARMED = ("DISARMED", SafetyState.IDLE, Stage.RUN, "the safe command, released; arms when asked")
    ARMING = ("ARMING", SafetyState.ARMING, Stage.RUN, "the safe command while the driver's arm steps go out")
    RUNNING = ("RUNNING", SafetyState.RUNNING, Stage.RUN, "the policy's request, limited")
    SAFE_ENTERED = (
        "SAFE_ENTERED",
        SafetyState.SAFE,
        Stage.RUN,
        "SAFE, latched since the last supervise phase: the driver's safe actions are still to go out",
    )
    SAFE = ("SAFE", SafetyState.SAFE, Stage.RUN, "the safe command; arms again only when asked")
    ESTOP = ("ESTOP", SafetyState.ESTOP, Stage.RUN, "the safe command; a disarm acknowledges it")
    HOLDING = (
        "HOLDING",
        SafetyState.IDLE,
        Stage.SHUTDOWN,
        "shutdown: the safe command for `hold_safe_s`; a fault is logged, not latched",
    )
    HOLDING_ESTOP = ("HOLDING_ESTOP", SafetyState.ESTOP, Stage.SHUTDOWN, "shutdown with the e-stop latched")
    DONE = ("DONE", SafetyState.IDLE, Stage.DONE, "disarmed after the hold; a fault is logged, not latched")
    DONE_ESTOP = ("DONE_ESTOP", SafetyState.ESTOP, Stage.DONE, "disarmed after the hold, the e-stop latched")

    def __init__(self, label: str, safety: SafetyState, stage: Stage, doc: str) -> None:
        self.safety = safety
        self.stage = stage
        self.doc = doc


class Event(Enum):
    """What happened, and who says so."""

    WARMED_UP = "the sequencer: IDLE at or past the warm-up tick"
    ARM = "the control channel asks to arm"
    DISARM = "the control channel asks to disarm"
    ESTOP = "an e-stop (control channel, signal), every time"
    FAULT = "a fault: a limiter cause, a policy that raised, a refused encode, a lost bus, deadline misses"
    SHUTDOWN = "the end of the run (duration, signal, `spinal control stop`)"
    ARM_STEP = "the sequencer: ARMING with arm steps left (one a tick)"
    READY = "the sequencer: every arm step sent and the limiter's check passes"
    ARMING_TIMEOUT = "the sequencer: still not ready `arming_timeout_s` after arming began"
    SUPERVISED = "the supervise phase of a rig tick is over"
    HELD = "the sequencer: `hold_safe_s` since the shutdown"


class Do(Enum):
    """What a row does beyond moving the state (the wire actions go out around the tick's command)."""

    BEGIN_ARMING = "arm steps from 0, the arming timeout from now"
    SEND_ARM_STEP = "queue the driver's next arm step (before the tick's command)"
    START_RUNNING = "limiter and task metrics start running; the policy's episode starts"
    COUNT_TIMEOUT = "count the arming timeout (the summary's `arming_timeouts`)"
    SEND_SAFE = "queue the driver's one-shot safe actions (before the tick's command)"
    SEND_ESTOP = "queue the driver's e-stop (before the tick's command)"
    SEND_DISARM = "queue the driver's disarm (after the command; before it on a half-duplex bus)"
    BEGIN_HOLD = "the hold counts from this tick"
    LOG_UNLATCHED = "log the fault and list it in the summary's `faults_after_shutdown`"
    REFUSE_ESTOP = "refuse: the e-stop is latched, a disarm must acknowledge it first"
    REFUSE_SHUTDOWN = "refuse: the daemon is shutting down"


@dataclass(frozen=True)
class Row:
    """In `state`, on `event`: move to `to` and do `actions`, in order."""

    state: State
    event: Event
    to: State
    actions: tuple[Do, ...] = ()


S, E = State, Event
_RUN_STATES = (S.IDLE, S.DISARMED, S.ARMING, S.RUNNING, S.SAFE_ENTERED, S.SAFE, S.ESTOP)


def _rows(states: Iterable[State], event: Event, to: State | None, *actions: Do) -> list[Row]:
    """One row per state; `to=None` stays in the state."""
    return [Row(s, event, s if to is None else to, actions) for s in states]


TABLE: tuple[Row, ...] = tuple(
    # Arming: by itself after the warm-up, or when asked (from IDLE, DISARMED or SAFE).
    _rows([S.IDLE], E.WARMED_UP, S.ARMING, Do.BEGIN_ARMING)
    + _rows([S.IDLE, S.DISARMED, S.SAFE_ENTERED, S.SAFE], E.ARM, S.ARMING, Do.BEGIN_ARMING)
    + _rows([S.ESTOP, S.HOLDING_ESTOP, S.DONE_ESTOP], E.ARM, None, Do.REFUSE_ESTOP)
    + _rows([S.HOLDING, S.DONE], E.ARM, None, Do.REFUSE_SHUTDOWN)
    + _rows([S.ARMING], E.ARM_STEP, None, Do.SEND_ARM_STEP)
    + _rows([S.ARMING], E.READY, S.RUNNING, Do.START_RUNNING)
    + _rows([S.ARMING], E.ARMING_TIMEOUT, S.SAFE_ENTERED, Do.COUNT_TIMEOUT)
    # Faults latch SAFE while the rig runs; after the shutdown they are only reported.
    + _rows([S.IDLE, S.DISARMED, S.ARMING, S.RUNNING], E.FAULT, S.SAFE_ENTERED)
    + _rows([S.HOLDING, S.DONE], E.FAULT, None, Do.LOG_UNLATCHED)
    + _rows([S.SAFE_ENTERED], E.SUPERVISED, S.SAFE, Do.SEND_SAFE)
    # An e-stop always latches and always goes out, however many came before.
    + _rows(_RUN_STATES, E.ESTOP, S.ESTOP, Do.SEND_ESTOP)
    + _rows([S.HOLDING, S.HOLDING_ESTOP], E.ESTOP, S.HOLDING_ESTOP, Do.SEND_ESTOP)
    + _rows([S.DONE, S.DONE_ESTOP], E.ESTOP, S.DONE_ESTOP, Do.SEND_ESTOP)
    # A disarm releases the actuators from any state (and acknowledges an e-stop).
    + _rows(_RUN_STATES, E.DISARM, S.DISARMED, Do.SEND_DISARM)
    + _rows([S.HOLDING, S.HOLDING_ESTOP], E.DISARM, S.HOLDING, Do.SEND_DISARM)
    + _rows([S.DONE, S.DONE_ESTOP], E.DISARM, S.DONE, Do.SEND_DISARM)
    # Shutdown: the safe command for the hold (an e-stop stays latched to the end), then a disarm.
    + _rows([s for s in _RUN_STATES if s is not S.ESTOP], E.SHUTDOWN, S.HOLDING, Do.BEGIN_HOLD)
    + _rows([S.ESTOP], E.SHUTDOWN, S.HOLDING_ESTOP, Do.BEGIN_HOLD)
    + _rows([S.HOLDING], E.HELD, S.DONE, Do.SEND_DISARM)
    + _rows([S.HOLDING_ESTOP], E.HELD, S.DONE_ESTOP, Do.SEND_DISARM)
)

# The table by state, then event: one dict lookup a fired event, no tuple built on the loop.
ROWS: dict[State, dict[Event, Row]] = {s: {} for s in State}
for _row in TABLE:
    if _row.event in ROWS[_row.state]:
        raise ValueError(f"two rows for ({_row.state.name}, {_row.event.name})")
    ROWS[_row.state][_row.event] = _row
del _row

# The safety moves the table makes: what a direct `Supervisor.transition` may do.
ALLOWED: dict[SafetyState, frozenset[SafetyState]] = {
    safety: frozenset(r.to.safety for r in TABLE if r.state.safety is safety and r.to.safety is not safety)
    for safety in SafetyState
}

# The lifecycle state a safety state is in each stage (for a direct `Supervisor.transition`): IDLE in
# the run stage is the one that arms by itself, as a rig back in IDLE without a disarm does.
AS_STATE: dict[Stage, dict[SafetyState, State]] = {
    Stage.RUN: {
        SafetyState.IDLE: S.IDLE,
        SafetyState.ARMING: S.ARMING,
        SafetyState.RUNNING: S.RUNNING,
        SafetyState.SAFE: S.SAFE_ENTERED,
        SafetyState.ESTOP: S.ESTOP,
    },
    Stage.SHUTDOWN: {SafetyState.IDLE: S.HOLDING, SafetyState.ESTOP: S.HOLDING_ESTOP},
    Stage.DONE: {SafetyState.IDLE: S.DONE, SafetyState.ESTOP: S.DONE_ESTOP},
}


def markdown() -> str:
    """The table as docs/architecture.md prints it: the states, the rows, and what each event and
    action means."""
    lines = [
        "| state | safety state | stage | meaning |",
        "| --- | --- | --- | --- |",
        *(f"| {s.name} | {s.safety.name} | {s.stage.value} | {s.doc} |" for s in State),
        "",
        "| state | event | next state | actions |",
        "| --- | --- | --- | --- |",
    ]
    for s in State:
        for r in ROWS[s].values():
            to = "(stays)" if r.to is s else r.to.name
            actions = ", ".join(a.name for a in r.actions) or "—"
            lines.append(f"| {s.name} | {r.event.name} | {to} | {actions} |")
    lines += ["", "| event | fired by |", "| --- | --- |", *(f"| {e.name} | {e.value} |" for e in Event)]
    lines += ["", "| action | what it does |", "| --- | --- |", *(f"| {a.name} | {a.value} |" for a in Do)]
    return "\n".join(lines) + "\n"
