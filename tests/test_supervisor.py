"""The finger's limiter under the generic supervisor: limits, slew, and every fault that must latch SAFE."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import FINGER_CONFIG
from hypothesis import example, given, settings
from hypothesis import strategies as st

from spinal.firmware_host.config import load_config
from spinal.firmware_host.envelope import ActionLimits
from spinal.firmware_host.protocols.cansimple import AxisError, AxisState
from spinal.firmware_host.rig_run import apply_limits
from spinal.firmware_host.rigs.finger.limiter import TendonLimiter
from spinal.firmware_host.rigs.finger.spec import FingerSpec
from spinal.firmware_host.rigs.finger.state import NEVER, TendonState
from spinal.firmware_host.supervisor import SafetyState, Supervisor

PERIOD = 5_000_000


def finger_spec(**safety: float) -> FingerSpec:
    spec = load_config(FINGER_CONFIG).rig()
    assert isinstance(spec, FingerSpec)
    return replace(spec, safety={**spec.safety, **safety})


class Bench:
    """A limiter and a supervisor on a hand-filled state: what the daemon's supervise phase does."""

    def __init__(self, spec: FingerSpec | None = None, running: bool = True) -> None:
        self.spec = spec or finger_spec()
        self.signals = self.spec.signals()
        self.state = TendonState(self.spec.names, self.signals)
        n = len(self.spec.names)
        self.state.axis_state[:] = [AxisState.CLOSED_LOOP_CONTROL] * n
        self.limiter = TendonLimiter(self.spec, self.state, PERIOD)
        self.sup = Supervisor("finger")
        self.limiter.safe_command(self.signals.command, self.signals.supervised)
        if running:
            self.sup.transition(SafetyState.ARMING, "test", 0, 0)
            self.sup.transition(SafetyState.RUNNING, "test", 0, 0)
            self.limiter.start_running(0)

    def fresh(self, now: int) -> None:
        n = len(self.spec.names)
        self.state.encoder_stamp_ns[:] = [now] * n
        self.state.heartbeat_stamp_ns[:] = [now] * n

    def command(self, requested: np.ndarray, tick: int, now: int) -> np.ndarray:
        self.signals.requested[:] = requested
        apply_limits(self.sup, self.limiter, self.signals, tick, now)
        return self.signals.command.copy()


def test_clamps_to_floor_and_cap_and_slews() -> None:
    b = Bench()
    outs = []
    for tick in range(20):
        now = tick * PERIOD
        b.fresh(now)
        outs.append(b.command(np.array([5000.0, -5000.0, 1000.0, 250.0, 1800.0, 0.0]), tick, now))
    outs = np.array(outs)
    assert outs.min() >= 250.0 and outs.max() <= 1800.0
    steps = np.abs(np.diff(np.vstack([np.full(6, 250.0), outs]), axis=0))
    assert steps.max() <= 200.0 + 1e-9
    assert outs[-1, 0] == 1800.0 and outs[-1, 1] == 250.0 and outs[-1, 2] == 1000.0
    assert b.sup.state == SafetyState.RUNNING


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_policy_output_latches_safe(bad: float) -> None:
    b = Bench()
    b.fresh(0)
    b.command(np.full(6, 800.0), 0, 0)
    req = np.full(6, 800.0)
    req[3] = bad
    out = b.command(req, 1, 0)
    assert b.sup.state == SafetyState.SAFE
    assert (out == 250.0).all()
    assert "RI" in b.sup.transitions[-1].cause
    out = b.command(np.full(6, 800.0), 2, 0)
    assert b.sup.state == SafetyState.SAFE and (out == 250.0).all()


def test_stale_encoder_latches_safe_after_two_periods() -> None:
    b = Bench()
    b.fresh(0)
    b.state.encoder_stamp_ns[2] = 0
    for tick in range(1, 4):
        now = tick * PERIOD
        b.state.heartbeat_stamp_ns[:] = [now] * 6
        b.state.encoder_stamp_ns[:] = [now, now, 0, now, now, now]
        b.command(np.full(6, 600.0), tick, now)
        if tick <= 2:
            assert b.sup.state == SafetyState.RUNNING
    assert b.sup.state == SafetyState.SAFE
    assert b.sup.transitions[-1].cause.startswith("EI encoder stale")


def test_a_signal_never_received_says_so() -> None:
    b = Bench()
    now = 10 * PERIOD
    b.fresh(now)
    b.state.encoder_stamp_ns[1] = NEVER
    b.command(np.full(6, 600.0), 10, now)
    assert b.sup.transitions[-1].cause == "FDS encoder never received"


def test_axis_error_and_open_loop_latch_safe() -> None:
    b = Bench()
    b.fresh(0)
    b.state.axis_error[4] = AxisError.DRV_FAULT
    b.command(np.full(6, 600.0), 0, 0)
    assert b.sup.state == SafetyState.SAFE and "PI axis error" in b.sup.transitions[-1].cause

    b = Bench()
    b.fresh(0)
    b.state.axis_state[0] = AxisState.IDLE
    b.command(np.full(6, 600.0), 0, 0)
    assert b.sup.state == SafetyState.SAFE and "FDP axis left closed loop" in b.sup.transitions[-1].cause


@pytest.mark.parametrize("state", [9, 10, 13, 255])
def test_an_axis_state_numerically_above_closed_loop_latches_safe(state: int) -> None:
    b = Bench()
    b.fresh(0)
    b.state.axis_state[2] = state
    b.command(np.full(6, 600.0), 0, 0)
    assert b.sup.state == SafetyState.SAFE and "EI axis left closed loop" in b.sup.transitions[-1].cause


def test_excursion_window_and_heartbeat_loss() -> None:
    b = Bench()
    b.fresh(0)
    b.state.length_m[5] = 0.05
    b.command(np.full(6, 600.0), 0, 0)
    assert b.sup.state == SafetyState.SAFE and "LUM excursion" in b.sup.transitions[-1].cause

    b = Bench()
    now = int(0.5e9)
    b.fresh(now)
    b.state.heartbeat_stamp_ns[1] = now - int(0.2e9)
    b.command(np.full(6, 600.0), 0, now)
    assert b.sup.state == SafetyState.SAFE and "FDS heartbeat lost" in b.sup.transitions[-1].cause


def test_heartbeat_timeout_boundary() -> None:
    """Just inside the timeout stays RUNNING; one nanosecond past it latches SAFE."""
    timeout = int(finger_spec().safety["heartbeat_timeout_s"] * 1e9)
    now = int(2e9)
    inside = Bench()
    inside.fresh(now)
    inside.state.heartbeat_stamp_ns[3] = now - timeout
    inside.command(np.full(6, 600.0), 0, now)
    assert inside.sup.state == SafetyState.RUNNING
    outside = Bench()
    outside.fresh(now)
    outside.state.heartbeat_stamp_ns[3] = now - timeout - 1
    outside.command(np.full(6, 600.0), 0, now)
    assert outside.sup.state == SafetyState.SAFE and "RI heartbeat lost" in outside.sup.transitions[-1].cause


def test_frozen_encoder_latches_safe_only_while_commanded_to_move() -> None:
    frames = int(finger_spec().safety["frozen_encoder_frames"])
    b = Bench()
    s = b.state
    s.same_frames[1] = frames
    s.cmd_lo[1], s.cmd_hi[1] = 400.0, 420.0  # the command barely moved: a tendon at rest
    b.fresh(0)
    b.command(np.full(6, 600.0), 0, 0)
    assert b.sup.state == SafetyState.RUNNING
    s.cmd_hi[1] = 700.0
    b.command(np.full(6, 600.0), 1, 0)
    assert b.sup.state == SafetyState.SAFE and "FDS encoder frozen" in b.sup.transitions[-1].cause


def test_estop_latches_and_is_not_downgraded() -> None:
    b = Bench()
    b.fresh(0)
    b.sup.estop("operator", 3, 0)
    b.sup.fault("later fault", 4, 0)
    assert b.sup.state == SafetyState.ESTOP
    assert not b.sup.transition(SafetyState.RUNNING, "try", 5, 0)
    assert (b.command(np.full(6, 1500.0), 6, 0) == 250.0).all()
    assert [t.to_state for t in b.sup.transitions] == [
        SafetyState.ARMING,
        SafetyState.RUNNING,
        SafetyState.ESTOP,
    ]


def test_not_running_outputs_the_rigs_floor() -> None:
    b = Bench(finger_spec(floor_ma=300.0), running=False)
    assert (b.command(np.full(6, 1500.0), 0, 0) == 300.0).all()


def test_a_raised_envelope_minimum_never_moves_the_safe_floor() -> None:
    """Running may be narrowed to [1750, 1800] mA, but arming, SAFE and shutdown hold the rig's 250."""
    spec = finger_spec()
    b = Bench(spec, running=False)
    b.limiter.set_envelope(spec.envelope_limits({"floor_ma": 1750.0}), running=False)
    assert (b.command(np.full(6, 1800.0), 0, 0) == 250.0).all(), "arming holds the rig's floor"
    b.sup.transition(SafetyState.ARMING, "test", 0, 0)
    b.sup.transition(SafetyState.RUNNING, "test", 0, 0)
    b.limiter.start_running(0)
    outs = []
    for tick in range(12):
        b.fresh(tick * PERIOD)
        outs.append(b.command(np.full(6, 1800.0), tick, tick * PERIOD))
    outs = np.array(outs)
    assert np.abs(np.diff(np.vstack([np.full(6, 250.0), outs]), axis=0)).max() <= 200.0 + 1e-9
    assert (outs[-1] >= 1750.0).all()
    b.state.axis_error[0] = AxisError.DRV_FAULT
    out = b.command(np.full(6, 1800.0), 12, 12 * PERIOD)
    assert b.sup.state == SafetyState.SAFE and (out == 250.0).all(), (
        "SAFE is the rig's floor, not the envelope's"
    )


def test_a_narrower_envelope_while_running_is_walked_to_at_the_slew_rate() -> None:
    spec = finger_spec()
    b = Bench(spec)
    outs = []
    req = np.array([1800.0, 250.0, 1800.0, 250.0, 600.0, 1100.0])
    for tick in range(12):
        b.fresh(tick * PERIOD)
        outs.append(b.command(req, tick, tick * PERIOD))
    narrow = spec.envelope_limits({"*": {"min": 1000.0, "max": 1200.0, "slew_per_tick": 150.0}})
    b.limiter.set_envelope(narrow, running=True)
    for tick in range(12, 40):
        b.fresh(tick * PERIOD)
        outs.append(b.command(req, tick, tick * PERIOD))
    outs = np.array(outs)
    assert np.abs(np.diff(outs, axis=0)).max() <= 200.0 + 1e-9, "a swap never makes the output jump"
    assert outs.min() >= 250.0 and outs.max() <= 1800.0
    np.testing.assert_allclose(outs[-1], [1200.0, 1000.0, 1200.0, 1000.0, 1000.0, 1100.0])
    assert b.sup.state == SafetyState.RUNNING and (b.limiter.slew == 150.0).all()


@pytest.mark.parametrize(
    ("envelope", "words"),
    [
        ({"floor_ma": 200.0}, "FDP.current_mA min 200 mA is below the rig's 250 mA"),
        ({"slew_ma_per_tick": 300.0}, "slew_per_tick 300 mA is above the rig's 200 mA"),
        ({"cap_ma": 2500.0}, "max 2500 mA is above the rig's 1800 mA"),
        ({"LUM.current_mA": {"min": 900.0, "max": 800.0}}, "LUM.current_mA min 900 ≥ max 800"),
        ({"XYZ.current_mA": {"max": 800.0}}, "not an action of this rig"),
        ({"FDP.current_mA": {"max": float("nan")}}, "must be a finite number"),
        ({"FDP.current_mA": {"ceiling": 1.0}}, "unknown limits ['ceiling']"),
    ],
)
def test_envelopes_that_widen_or_make_no_sense_are_refused(envelope: dict, words: str) -> None:
    from spinal.firmware_host.rig import EnvelopeError

    with pytest.raises(EnvelopeError, match=None) as info:
        finger_spec().envelope_limits(envelope)
    assert words in str(info.value)


def test_per_action_envelope_narrows_only_that_action() -> None:
    limits: ActionLimits = finger_spec().envelope_limits({"EI.current_mA": {"max": 900.0}})
    assert limits.hi.tolist() == [1800.0, 1800.0, 900.0, 1800.0, 1800.0, 1800.0]


def _numpy_limit(requested: np.ndarray, command: np.ndarray, lo, hi, slew) -> str | np.ndarray:  # type: ignore[no-untyped-def]
    """The limiter's rule as numpy states it (the formula its Python loop must equal, bit for bit)."""
    with np.errstate(over="ignore", invalid="ignore"):
        if not np.isfinite(float(np.add.reduce(requested))):
            return "fault"
    a = np.maximum(command - slew, lo)
    b = np.minimum(command + slew, hi)
    return np.clip(np.minimum(np.maximum(requested, a), b), lo, hi)


_CURRENTS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 250.0, 1800.0, 1e308, -1e308]),
    st.floats(-3000.0, 3000.0),
)


@pytest.mark.filterwarnings("ignore:overflow encountered")  # 1e308 requests overflow numpy's sum, as meant
@settings(max_examples=300, deadline=None)
@given(
    st.lists(_CURRENTS, min_size=6, max_size=6),
    st.lists(st.floats(0.0, 2000.0), min_size=6, max_size=6),
    st.lists(st.sampled_from([0.0, -0.0, 250.0, 400.0, 1000.0]), min_size=6, max_size=6),
    st.sampled_from([1800.0, 1200.0, 250.0]),
    st.sampled_from([200.0, 0.5, 1e-9]),
)
def test_the_clamp_is_numpys_formula_bit_for_bit(requested, command, lo, hi, slew) -> None:  # type: ignore[no-untyped-def]
    limiter = Bench().limiter
    limiter.lo[:], limiter.hi[:], limiter.slew[:] = lo, hi, slew
    limiter._sync()
    req, cmd = np.array(requested), np.array(command)
    expected = _numpy_limit(req, cmd, limiter.lo, limiter.hi, limiter.slew)
    cause = limiter.limit(req, cmd, np.zeros(0), 0)
    if isinstance(expected, str):
        assert cause is not None and "policy output" in cause
    else:
        assert cause is None
        assert cmd.tobytes() == expected.tobytes()


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.sampled_from([0, 3 * PERIOD, 10 * PERIOD, NEVER]), min_size=6, max_size=6),
    st.lists(st.sampled_from([0, 3 * PERIOD, 30 * PERIOD, NEVER]), min_size=6, max_size=6),
    st.lists(st.sampled_from([0, 0, 0, 0x20]), min_size=6, max_size=6),
    st.lists(st.sampled_from([8, 8, 8, 1, 9]), min_size=6, max_size=6),
    st.lists(st.sampled_from([0.0, 0.01, -0.029999, 0.03, 0.0300001, -0.05]), min_size=6, max_size=6),
    st.lists(st.sampled_from([0, 39, 40, 41]), min_size=6, max_size=6),
    st.lists(st.sampled_from([0.0, 99.0, 100.0, 500.0]), min_size=6, max_size=6),
    st.lists(st.sampled_from([0.0, 0.0, 0.0, 0.0, 280.0, -1e6]), min_size=6, max_size=6),
)
# Every other rule passes and one encoder velocity was refused: the happy path must not pass it.
@example([0] * 6, [0] * 6, [0] * 6, [8] * 6, [0.0] * 6, [0] * 6, [0.0] * 6, [0.0, 280.0, 0.0, 0.0, 0.0, 0.0])
def test_the_combined_check_never_hides_a_rule(enc, hb, error, state, lengths, same, moved, refused) -> None:  # type: ignore[no-untyped-def]
    """The one-expression happy path passes exactly when working through every rule finds nothing."""
    b = Bench()
    s = b.state
    s.implausible_velocity[:] = refused
    now = 10 * PERIOD
    s.encoder_stamp_ns[:] = [now - e if e != NEVER else NEVER for e in enc]
    s.heartbeat_stamp_ns[:] = [now - h if h != NEVER else NEVER for h in hb]
    s.axis_error[:], s.axis_state[:], s.same_frames[:] = error, state, same
    s.length_m[:] = lengths
    s.cmd_lo[:] = [300.0] * 6
    s.cmd_hi[:] = [300.0 + m for m in moved]
    assert b.limiter.check(now) == b.limiter._first_fault(now, s.length_m.tolist())
