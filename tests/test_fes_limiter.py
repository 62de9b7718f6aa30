"""The FES limiter under the generic supervisor, on a hand-filled state: every rule latches stimulation
off and every brake on, on the tick it is seen; the brake trigger; quantisation to the wire's steps."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from fes_lockstep_util import FES_CONFIG

from spinal.firmware_host.config import load_config
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rig_run import apply_limits
from spinal.firmware_host.rigs.fes_elbow.limiter import FesLimiter
from spinal.firmware_host.rigs.fes_elbow.spec import FesSpec
from spinal.firmware_host.rigs.fes_elbow.state import NEVER, ElbowState
from spinal.firmware_host.supervisor import SafetyState, Supervisor

P = 40_000_000
NOTHING = np.zeros(4)
SAFE_BRAKES = [1.0, 1.0, 1.0]
RUNNING_BRAKES = [0.0, 1.0, 1.0]


def fes_spec(**safety: Any) -> FesSpec:
    spec = load_config(FES_CONFIG).rig()
    assert isinstance(spec, FesSpec)
    return replace(spec, safety={**spec.safety, **safety})


def pulse(biceps: tuple[float, float] = (0.0, 0.0), triceps: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    return np.array([*biceps, *triceps], dtype=float)


class Bench:
    """A limiter and a supervisor on a hand-filled state: what the daemon's supervise phase does."""

    def __init__(self, spec: FesSpec | None = None, envelope: dict[str, Any] | None = None) -> None:
        self.spec = spec or fes_spec()
        self.signals = self.spec.signals()
        self.state = ElbowState(self.signals)
        self.limiter = FesLimiter(self.spec, self.state, P)
        self.limiter.set_envelope(self.spec.envelope_limits(envelope or {}), running=False)
        self.sup = Supervisor("fes")
        s = self.state
        s.stim_ready = s.exo_ready = True
        s.stim_startup = s.exo_startup = None
        s.exo_state = int(co.NmtState.OPERATIONAL)
        self.tick = 0
        self.angle = 92.0
        self.velocity = 0.0
        self.fresh()
        self.limiter.safe_command(self.signals.command, self.signals.supervised)
        self.sup.transition(SafetyState.ARMING, "test", 0, 0)
        self.sup.transition(SafetyState.RUNNING, "test", 0, 0)
        self.limiter.start_running(0)

    @property
    def now(self) -> int:
        return self.tick * P

    def fresh(self) -> None:
        """A new reading (what the exoskeleton driver does with a TPDO) on this tick."""
        s = self.state
        s.observed[0] = self.angle
        s.observed[1] = self.velocity
        s.observed[3:6] = self.signals.supervised  # the brakes as last commanded
        s.angle_counts = round(self.angle * 10)
        s.tpdos += 1
        s.angle_stamp_ns = s.reading_tick_ns = self.now
        s.exo_heartbeat_ns = self.now

    def step(self, requested: np.ndarray, fresh: bool = True) -> np.ndarray:
        if fresh:
            self.fresh()
        self.signals.requested[:] = requested
        apply_limits(self.sup, self.limiter, self.signals, self.tick, self.now)
        command = self.signals.command
        self.state.charge_last_tick[:] = [command[0] * command[1], command[2] * command[3]]  # what was sent
        self.tick += 1
        return command.copy()

    @property
    def safe(self) -> bool:
        return self.sup.state == SafetyState.SAFE

    @property
    def cause(self) -> str:
        return self.sup.transitions[-1].cause

    def assert_safe_now(self, out: np.ndarray, fragment: str) -> None:
        """SAFE latched on this very tick: nothing to the stimulator, every brake on."""
        assert self.safe, self.sup.transitions
        assert fragment in self.cause, self.cause
        assert (out == 0).all(), out
        assert self.signals.supervised.tolist() == SAFE_BRAKES


def test_a_pulse_within_the_caps_passes_quantised_to_the_wires_steps() -> None:
    b = Bench()
    out = b.step(pulse(triceps=(8.8, 300.9)))
    assert not b.safe
    assert out.tolist() == [0.0, 0.0, 8.5, 300.0], "0.5 mA and 1 µs steps, rounded down, never up"
    assert b.signals.supervised.tolist() == RUNNING_BRAKES, "elbow free, shoulder locked while running"
    assert b.step(pulse(biceps=(8.0, 500.0))).tolist() == [8.0, 500.0, 0.0, 0.0], "the caps themselves pass"


def test_no_width_is_no_pulse_whatever_the_current() -> None:
    b = Bench()
    assert b.step(pulse(biceps=(99.0, 0.0), triceps=(-5.0, 0.4))).tolist() == [0.0] * 4
    assert not b.safe


@pytest.mark.parametrize(
    ("request_", "fragment"),
    [
        (pulse(biceps=(8.5, 300.0)), "biceps current 8.5 mA above its cap 8 mA"),
        (pulse(triceps=(9.01, 300.0)), "triceps current 9.01 mA above its cap 9 mA"),
        (pulse(triceps=(131.0, 300.0)), "above its cap"),
        (pulse(biceps=(5.0, 501.0)), "biceps pulse width 501 µs above its cap 500 µs"),
        (pulse(triceps=(5.0, 5000.0)), "triceps pulse width"),
        (pulse(triceps=(-1.0, 300.0)), "negative"),
        (pulse(biceps=(5.0, 300.0), triceps=(5.0, 300.0)), "co-stimulation"),
        (np.array([np.nan, 0, 0, 0]), "policy output nan for biceps.current_mA"),
        (np.array([0, 0, 0, np.inf]), "triceps.pulse_width_us"),
    ],
)
def test_a_request_that_breaks_a_rule_goes_safe_on_its_tick(request_: np.ndarray, fragment: str) -> None:
    b = Bench()
    b.step(pulse(triceps=(5.0, 200.0)))
    b.assert_safe_now(b.step(request_), fragment)
    for _ in range(3):  # and SAFE holds whatever is asked next
        assert (b.step(pulse(triceps=(5.0, 200.0))) == 0).all()


def test_an_envelope_narrows_the_caps_and_may_allow_co_stimulation() -> None:
    b = Bench(envelope={"triceps.pulse_width_us": {"max": 200.0}, "co_stimulation": True})
    assert b.step(pulse(biceps=(5.0, 300.0), triceps=(5.0, 150.0))).tolist() == [5.0, 300.0, 5.0, 150.0]
    b.assert_safe_now(b.step(pulse(triceps=(5.0, 201.0))), "triceps pulse width 201 µs above its cap 200 µs")


def test_two_pulses_closer_than_the_minimum_interval_go_safe() -> None:
    b = Bench(fes_spec(min_pulse_interval_s=0.12))
    b.step(pulse(biceps=(5.0, 100.0)))
    b.step(NOTHING)
    b.assert_safe_now(
        b.step(pulse(biceps=(5.0, 100.0))), "two biceps pulses 80 ms apart: at most one per 120 ms"
    )


def test_at_the_minimum_interval_pulses_pass() -> None:
    b = Bench(fes_spec(min_pulse_interval_s=0.08))
    for k in range(10):
        b.step(pulse(triceps=(5.0, 100.0)) if k % 2 == 0 else NOTHING)
    assert not b.safe


def test_more_pulses_per_minute_than_allowed_go_safe() -> None:
    b = Bench(fes_spec(max_pulses_per_minute=5, episode_timeout_s=600.0))
    for _ in range(5):
        b.step(pulse(triceps=(5.0, 100.0)))
        b.step(NOTHING)
    b.assert_safe_now(b.step(pulse(triceps=(5.0, 100.0))), "triceps: more than 5 pulses in a minute")


def test_the_minute_is_a_sliding_window() -> None:
    b = Bench(fes_spec(max_pulses_per_minute=3, episode_timeout_s=600.0))
    for k in range(1600):  # a pulse every 25 s: never more than 3 in any minute
        b.step(pulse(biceps=(5.0, 100.0)) if k % 625 == 0 else NOTHING)
    assert not b.safe
    b.step(pulse(biceps=(5.0, 100.0)))
    b.step(NOTHING)
    b.assert_safe_now(b.step(pulse(biceps=(5.0, 100.0))), "more than 3 pulses in a minute")


@pytest.mark.parametrize("angle", [49.9, 180.1, -3.0])
def test_the_elbow_outside_its_range_goes_safe(angle: float) -> None:
    b = Bench()
    b.step(pulse(triceps=(5.0, 200.0)))
    b.angle = angle
    b.assert_safe_now(b.step(pulse(triceps=(5.0, 200.0))), "outside [50, 180]°")


def test_a_tick_without_a_new_reading_goes_safe() -> None:
    """The default: every tick brings the TPDO that answers the last tick's SYNC."""
    b = Bench()
    b.step(pulse(triceps=(5.0, 200.0)))
    out = b.step(pulse(triceps=(5.0, 200.0)), fresh=False)
    b.assert_safe_now(out, "goniometer stale: no reading for 1 tick(s) (40.0 ms)")


def test_a_goniometer_older_than_its_configured_age_goes_safe() -> None:
    b = Bench(fes_spec(goniometer_max_age_periods=2.0))
    b.step(pulse(triceps=(5.0, 200.0)))
    b.step(pulse(triceps=(5.0, 200.0)), fresh=False)  # one period old
    b.step(pulse(triceps=(5.0, 200.0)), fresh=False)  # two: still inside the limit (+ ½ period)
    assert not b.safe
    b.assert_safe_now(b.step(pulse(triceps=(5.0, 200.0)), fresh=False), "no reading for 3 tick(s) (120.0 ms)")


def test_a_goniometer_never_received_blocks_running() -> None:
    b = Bench()
    b.state.reading_tick_ns = NEVER
    b.assert_safe_now(b.step(NOTHING, fresh=False), "goniometer never received")


CAP = pulse(triceps=(9.0, 500.0))  # the subject's triceps cap at the width cap: 4500 nC
HALF = pulse(triceps=(9.0, 250.0))  # half that charge: still a pulse that should move the elbow


def test_a_goniometer_still_under_pulses_that_should_move_it_goes_safe() -> None:
    """A reading shows the pulses of the tick before the last (it samples just after the tick's own):
    the 10th pulse into an unchanged angle is seen two ticks after it was sent."""
    b = Bench()
    for k in range(11):
        b.step(CAP if k % 3 else HALF)  # pulses 1..10 sent; 1..9 shown by the readings so far
        assert not b.safe, (k, b.sup.transitions)
    b.assert_safe_now(b.step(CAP), "goniometer stuck: 10 pulses that should move the elbow left it at 92.0°")


@pytest.mark.parametrize(
    ("between", "what"),
    [
        (NOTHING, "no pulse"),
        (pulse(triceps=(9.0, 249.0)), "a pulse below half the cap's charge"),
        (pulse(biceps=(8.0, 500.0), triceps=(9.0, 500.0)), "biceps and triceps together"),
    ],
)
def test_ticks_that_need_not_move_the_elbow_neither_count_nor_forgive(between: np.ndarray, what: str) -> None:
    b = Bench(envelope={"co_stimulation": True})
    for _ in range(9):
        b.step(CAP)
        for _ in range(3):
            b.step(between)
    assert not b.safe, what
    b.step(CAP)
    b.step(NOTHING)
    b.assert_safe_now(b.step(NOTHING), "goniometer stuck: 10 pulses")


def test_an_angle_that_moves_or_an_engaged_elbow_brake_starts_the_count_again() -> None:
    b = Bench()
    for _ in range(11):  # nine pulses shown, the angle still
        b.step(CAP)
    b.angle += 0.1  # one count
    for _ in range(10):
        b.step(CAP)
    b.fresh()
    b.state.brake_engaged[0] = 1.0  # the board says the elbow is locked: nothing should move it
    b.step(CAP, fresh=False)
    for _ in range(9):
        b.step(CAP)
    assert not b.safe, b.sup.transitions
    b.step(CAP)
    assert b.safe and "goniometer stuck: 10 pulses" in b.cause


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("ack_late", "no acknowledgement of triceps pulse (packet 7) within 40 ms", "no acknowledgement"),
        ("stim_fault", "stimulator General_Error: TRANSFER_ERROR", "General_Error"),
        ("stim_fault", "stimulator refused triceps pulse (packet 3): PARAMETER_ERROR", "refused"),
        ("exo_fault", "exoskeleton EMCY 0x8130 (HEARTBEAT), error register 0x11", "EMCY 0x8130"),
        ("exo_state", int(co.NmtState.PRE_OPERATIONAL), "pre-operational, not operational"),
        ("stim_ready", False, "stimulator start-up"),
    ],
)
def test_a_device_fault_goes_safe_on_the_tick_it_is_seen(field: str, value: Any, fragment: str) -> None:
    b = Bench()
    b.step(pulse(triceps=(5.0, 200.0)))
    setattr(b.state, field, value)
    b.assert_safe_now(b.step(pulse(triceps=(5.0, 200.0))), fragment)


def test_a_lost_board_heartbeat_goes_safe() -> None:
    b = Bench()
    b.step(NOTHING)
    b.state.exo_heartbeat_ns = b.now - 260_000_000
    b.state.angle_stamp_ns = b.now
    b.signals.requested[:] = NOTHING
    apply_limits(b.sup, b.limiter, b.signals, b.tick, b.now)
    assert b.safe and "exoskeleton heartbeat lost: 260 ms old" in b.cause


def test_a_repetition_that_does_not_settle_in_time_goes_safe() -> None:
    b = Bench()
    for _ in range(50):  # 50 steps of 40 ms: the papers' 2 s repetition
        b.step(pulse(triceps=(5.0, 100.0)) if b.tick % 2 else NOTHING)
    b.assert_safe_now(b.step(pulse(triceps=(5.0, 100.0))), "repetition timeout: not settled within 2 s")


def test_the_brake_trigger_locks_the_elbow_and_stops_stimulation_for_the_repetition() -> None:
    b = Bench()
    target = b.spec.subject["target_deg"]
    b.angle, b.velocity = target - 3.0, 3.0  # within 5° but not 2°
    assert b.step(pulse(triceps=(9.0, 300.0)))[3] == 300.0
    b.angle, b.velocity = target - 1.5, 12.0  # within 2° but moving
    assert b.step(pulse(triceps=(9.0, 300.0)))[3] == 300.0
    b.angle, b.velocity = target - 1.5, -4.0
    assert b.state.settled_ns == NEVER
    out = b.step(pulse(triceps=(9.0, 300.0)))
    assert (out == 0).all() and b.signals.supervised.tolist() == SAFE_BRAKES
    assert b.state.settled_ns == 2 * P, "that tick is the setting time"
    b.angle, b.velocity = target - 10.0, 0.0
    for _ in range(80):  # holds past the repetition timeout: a settled repetition is not a fault
        assert (b.step(pulse(triceps=(9.0, 300.0))) == 0).all()
    assert b.sup.state == SafetyState.RUNNING
    b.angle = 20.0  # the range (and every other check) still applies while holding
    b.step(NOTHING)
    assert b.safe


def test_re_arming_starts_a_new_repetition() -> None:
    b = Bench()
    b.angle = b.spec.subject["target_deg"]
    b.step(NOTHING)
    assert b.state.settled_ns != NEVER
    b.sup.fault("test", b.tick, b.now)
    b.step(NOTHING)
    b.sup.transition(SafetyState.ARMING, "again", b.tick, b.now)
    b.sup.transition(SafetyState.RUNNING, "again", b.tick, b.now)
    b.limiter.start_running(b.now)
    b.angle = 92.0
    assert b.step(pulse(triceps=(9.0, 300.0)))[3] == 300.0
    assert b.state.settled_ns == NEVER and b.state.episode_start_ns == (b.tick - 1) * P
