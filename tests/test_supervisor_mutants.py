"""What the supervisor tells a person: each transition's record in the run summary, and its log line and
level (SAFE and ESTOP are warnings). These are the mutants of supervisor.py the rest of the suite let
through (`make mutation MODULES=supervisor`)."""

from __future__ import annotations

import logging

import pytest

from spinal.firmware_host.supervisor import SafetyState, Supervisor, Transition

S = SafetyState


def test_transition_record_is_the_summary_entry() -> None:
    tr = Transition(7, 3_600_000_000_000, S.RUNNING, S.SAFE, "heartbeat lost")
    # An hour in: a divisor off by one part in 10⁹ moves the sixth decimal.
    expected = {"tick": 7, "t_s": 3600.0, "from": "RUNNING", "to": "SAFE", "cause": "heartbeat lost"}
    assert tr.as_dict() == expected
    assert tr.as_dict(600_000_000_000)["t_s"] == 3000.0
    # Microseconds: rounded to 6 decimals, not 7.
    assert Transition(0, 1_234_567, S.IDLE, S.ARMING, "").as_dict()["t_s"] == 0.001235
    # Times count from 0 by default: 1,500 ns rounds up to 2 µs, 1,499 ns down to 1 µs.
    assert Transition(0, 1_500, S.IDLE, S.ARMING, "").as_dict()["t_s"] == 0.000002


def test_summary_is_every_transition_from_the_runs_start() -> None:
    sup = Supervisor("finger")
    assert sup.transition(S.ARMING, "daemon start", 3, 2_000_000_000)
    assert sup.transition(S.RUNNING, "armed", 5, 2_500_000_000)
    sup.estop("operator", 9, 4_000_000_000)
    assert [t.tick for t in sup.transitions] == [3, 5, 9]
    assert sup.transitions[-1].cause == "operator"
    assert sup.summary() == [t.as_dict() for t in sup.transitions]
    edge = Supervisor()
    edge.transition(S.ARMING, "at 1,500 ns", 0, 1_500)
    assert edge.summary()[0]["t_s"] == 0.000002
    assert [e["t_s"] for e in sup.summary()] == [2.0, 2.5, 4.0]
    assert [e["t_s"] for e in sup.summary(1_000_000_000)] == [1.0, 1.5, 3.0]


def test_fault_reports_whether_it_moved() -> None:
    sup = Supervisor()
    assert sup.fault("first", 1, 0)
    assert sup.state is S.SAFE
    assert not sup.fault("second", 2, 0), "already SAFE: nothing moved"
    sup.estop("stop", 3, 0)
    assert not sup.fault("third", 4, 0), "an e-stop stays an e-stop"
    assert [t.cause for t in sup.transitions] == ["first", "stop"]


@pytest.mark.parametrize(("rig", "prefix"), [("finger", "finger: "), ("", "")])
def test_every_move_is_logged_with_its_cause_and_level(
    caplog: pytest.LogCaptureFixture, rig: str, prefix: str
) -> None:
    caplog.set_level(logging.DEBUG, logger="spinal.firmware_host.supervisor")
    sup = Supervisor(rig) if rig else Supervisor()
    assert sup.rig == rig
    sup.transition(S.ARMING, "daemon start", 1, 0)
    sup.transition(S.RUNNING, "armed", 2, 0)
    sup.fault("encoder stale", 3, 0)
    sup.estop("operator", 4, 0)
    sup.transition(S.IDLE, "disarm", 5, 0)
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (logging.INFO, f"{prefix}safety IDLE -> ARMING at tick 1: daemon start"),
        (logging.INFO, f"{prefix}safety ARMING -> RUNNING at tick 2: armed"),
        (logging.WARNING, f"{prefix}safety RUNNING -> SAFE at tick 3: encoder stale"),
        (logging.WARNING, f"{prefix}safety SAFE -> ESTOP at tick 4: operator"),
        (logging.INFO, f"{prefix}safety ESTOP -> IDLE at tick 5: disarm"),
    ]
