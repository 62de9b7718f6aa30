"""The lifecycle table itself: the doc prints it, its safety moves are the supervisor's, every run ends,
and the shutdown rule ("nothing latches after shutdown; an e-stop still does") holds in every row."""

from __future__ import annotations

from pathlib import Path

from spinal.firmware_host.lifecycle import ALLOWED, ROWS, TABLE, Do, Event, SafetyState, Stage, State
from spinal.tools.lifecycle_doc import render

ROOT = Path(__file__).resolve().parents[1]
IDLE, ARMING, RUNNING, SAFE, ESTOP = SafetyState


def test_the_architecture_page_prints_the_table_as_the_code_has_it() -> None:
    doc = (ROOT / "docs" / "architecture.md").read_text()
    assert render(doc) == doc, "run `make docs` (python -m spinal.tools.lifecycle_doc docs/architecture.md)"


def test_the_safety_moves_are_the_supervisors() -> None:
    """What a direct `Supervisor.transition` may do, as it was written out before the table."""
    written_out = {
        IDLE: {ARMING, SAFE, ESTOP},
        ARMING: {RUNNING, SAFE, ESTOP, IDLE},
        RUNNING: {SAFE, ESTOP, IDLE},
        SAFE: {ESTOP, IDLE, ARMING},
        ESTOP: {IDLE},
    }
    assert written_out == ALLOWED


def test_every_state_is_reached_and_every_run_can_end() -> None:
    reached, frontier = {State.IDLE}, [State.IDLE]
    while frontier:
        for row in ROWS[frontier.pop()].values():
            if row.to not in reached:
                reached.add(row.to)
                frontier.append(row.to)
    assert reached == set(State)
    for state in State:  # from anywhere, a shutdown and the hold lead to a disarmed end
        to = ROWS[state][Event.SHUTDOWN].to if state.stage is Stage.RUN else state
        to = ROWS[to][Event.HELD].to if to.stage is Stage.SHUTDOWN else to
        assert to.stage is Stage.DONE, state


def test_nothing_latches_after_shutdown_and_an_estop_always_does() -> None:
    for row in TABLE:
        if row.state.stage is not Stage.RUN:
            assert row.to.stage is not Stage.RUN, f"{row}: back to the run stage"
            assert row.to.safety in (IDLE, ESTOP), f"{row}: only IDLE or ESTOP after the shutdown"
        if row.event is Event.FAULT:
            latched = row.to.safety is SAFE
            assert latched == (row.state.stage is Stage.RUN), row
            assert latched or row.actions == (Do.LOG_UNLATCHED,), row
    for state in State:
        row = ROWS[state][Event.ESTOP]
        assert row.to.safety is ESTOP and row.actions == (Do.SEND_ESTOP,), state
        assert ROWS[state][Event.DISARM].actions == (Do.SEND_DISARM,), state
