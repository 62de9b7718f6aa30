"""The FES limiter's bounds and causes that no other test pinned (mutants of rigs/fes_elbow/limiter.py
the rest of the suite let through), on test_fes_limiter's hand-filled bench; and a request of finite
values whose sum overflows, which raised StopIteration in the loop until a mutant showed it."""

from __future__ import annotations

import numpy as np
import pytest
from test_fes_limiter import CAP, NOTHING, Bench, P, fes_spec, pulse

from spinal.firmware_host.rigs.fes_elbow.limiter import FesLimiter
from spinal.firmware_host.rigs.fes_elbow.state import NEVER

TARGET, TOLERANCE, SETTLE = 120.0, 2.0, 5.0  # configs/fes.toml: target_deg, brake_tolerance_deg, ..._deg_s


@pytest.mark.parametrize("slot", [0, 1, 2, 3])
def test_finite_values_whose_sum_overflows_are_refused_not_raised(slot: int) -> None:
    b = Bench()
    b.step(pulse(triceps=(5.0, 200.0)))
    request = np.zeros(4)
    request[slot] = request[(slot + 1) % 4] = 1e308
    b.assert_safe_now(b.step(request), "policy output overflows (sum of the actions is not finite)")


@pytest.mark.parametrize(("state", "words"), [(-1, "never heard"), (0x03, "state 0x03"), (0, "initialising")])
def test_a_board_not_operational_is_named(state: int, words: str) -> None:
    b = Bench()
    b.state.exo_state = state
    b.step(NOTHING)
    assert b.safe and b.cause == f"exoskeleton board is {words}, not operational"


def test_the_brake_trigger_needs_strictly_inside_the_tolerance_and_the_velocity() -> None:
    for angle, velocity, settles in [
        (TARGET + TOLERANCE, 0.0, False),
        (TARGET - TOLERANCE, 0.0, False),
        (TARGET + TOLERANCE - 1e-9, 0.0, True),
        (TARGET, SETTLE, False),
        (TARGET, -SETTLE, False),
        (TARGET, SETTLE - 1e-9, True),
    ]:
        b = Bench()
        b.angle, b.velocity = angle, velocity
        out = b.step(pulse(triceps=(5.0, 200.0)))
        assert (b.state.settled_ns != NEVER) is settles, (angle, velocity)
        assert bool((out == 0).all()) is settles, (angle, velocity, out)


@pytest.mark.parametrize(("width", "sent"), [(1.0, 1.0), (1.9, 1.0), (2.0, 2.0), (0.99, 0.0)])
def test_a_width_of_one_microsecond_is_a_pulse(width: float, sent: float) -> None:
    for channel in ("biceps", "triceps"):
        b = Bench()
        out = b.step(pulse(**{channel: (5.0, width)}))
        i = 0 if channel == "biceps" else 2
        assert out[i : i + 2].tolist() == ([5.0, sent] if sent else [0.0, 0.0]), (channel, width)
        assert not b.safe


@pytest.mark.parametrize("current", [0.0, 0.5])
def test_currents_from_zero_up_are_not_negative(current: float) -> None:
    b = Bench()
    assert b.step(pulse(biceps=(current, 200.0))).tolist() == [current, 200.0, 0.0, 0.0]
    assert not b.safe


def limiter_at(spec_changes: dict[str, float]) -> tuple[Bench, int]:
    """A bench whose limiter is driven directly at any nanosecond (not only at tick times)."""
    b = Bench(fes_spec(**spec_changes))
    return b, b.limiter.interval_ns


def limit_at(b: Bench, request: np.ndarray, now_ns: int) -> str | None:
    b.fresh()
    return b.limiter.limit(request, np.zeros(4), np.zeros(3), now_ns)


def test_the_minimum_interval_is_exact_to_the_nanosecond() -> None:
    b, interval = limiter_at({"min_pulse_interval_s": 0.12})
    assert interval == 120_000_000 - P // 2  # half a period of wake jitter allowed
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000) is None
    early = limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000 + interval - 1)
    assert early == "two biceps pulses 100 ms apart: at most one per 120 ms"
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000 + interval) is None


def test_the_pulses_per_minute_window_is_exact_to_the_nanosecond() -> None:
    b, _ = limiter_at({"max_pulses_per_minute": 3, "episode_timeout_s": 600.0})
    first = 1_000_000_000
    for k in range(3):
        assert limit_at(b, pulse(triceps=(5.0, 100.0)), first + k * 1_000_000_000) is None
    minute = 60_000_000_000
    assert limit_at(b, pulse(triceps=(5.0, 100.0)), first + minute - 1) == (
        "triceps: more than 3 pulses in a minute"
    )
    assert limit_at(b, pulse(triceps=(5.0, 100.0)), first + minute) is None


def test_the_boards_heartbeat_limit_is_exact_to_the_nanosecond() -> None:
    b = Bench()
    limit = b.limiter.heartbeat_max_ns
    assert limit == round(2.5 * b.spec.exoskeleton["heartbeat_ms"] * 1_000_000)
    b.fresh()
    b.state.exo_heartbeat_ns = b.now - limit
    assert b.limiter.check(b.now) is None
    b.state.exo_heartbeat_ns = b.now - limit - 1
    assert b.limiter.check(b.now) == f"exoskeleton heartbeat lost: {(limit + 1) / 1e6:.0f} ms old"


def test_co_stimulation_refused_in_so_many_words() -> None:
    b = Bench()
    b.step(pulse(biceps=(5.0, 300.0), triceps=(5.0, 300.0)))
    assert b.safe
    assert b.cause == "biceps and triceps pulses on one tick: this policy does not allow co-stimulation"


def test_long_intervals_are_exact_to_the_nanosecond() -> None:
    b, interval = limiter_at({"min_pulse_interval_s": 2.0, "episode_timeout_s": 600.0})
    assert interval == 2_000_000_000 - P // 2
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000) is None
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000 + interval - 1) is not None
    b, interval = limiter_at({"min_pulse_interval_s": 2.0, "episode_timeout_s": 600.0})
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000) is None
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000 + interval) is None


def test_no_repetition_times_out_before_one_starts() -> None:
    """A limiter that has never started running (the daemon arming long after its start) has no
    repetition to time out."""
    spec = fes_spec()
    b = Bench(spec)
    fresh = FesLimiter(spec, b.state, P)
    b.tick = 10_000  # 400 s into the run, far past the 2 s repetition timeout
    b.fresh()
    assert fresh.check(b.now) is None


def test_the_stuck_count_starts_from_zero_each_repetition() -> None:
    """Nine unmoved pulses in one repetition and nine in the next are not ten."""
    b = Bench()
    for _ in range(11):  # pulses 1..10 sent, 1..9 shown unmoved by the readings
        b.step(CAP)
    assert not b.safe
    b.limiter.start_running(b.now)  # the next repetition
    for _ in range(10):  # pulses sent; the first reading shows the last repetition's 10th pulse
        b.step(CAP)
    assert not b.safe, b.sup.transitions
    b.assert_safe_now(b.step(CAP), "goniometer stuck: 10 pulses")


def test_goniometer_age_bound_and_causes() -> None:
    b = Bench()
    b.fresh()
    limit = b.limiter.max_age_ns
    assert limit == round(0.5 * P)  # goniometer_max_age_periods 0, + ½ period of wake jitter
    b.state.reading_tick_ns = b.now - limit
    assert b.limiter.check(b.now) is None
    b.state.reading_tick_ns = b.now - P
    assert b.limiter.check(b.now) == "goniometer stale: no reading for 1 tick(s) (40.0 ms)"
    b.state.reading_tick_ns = NEVER
    assert b.limiter.check(b.now) == "goniometer never received"
    # Figures a millionth apart show only at large ones: a limit of 4,000 s, and a board silent 1,000 s.
    b = Bench(fes_spec(goniometer_max_age_periods=99_999.5))
    b.tick = 200_000
    b.fresh()
    b.state.reading_tick_ns = b.now - 4_000_000_000_001
    assert b.limiter.check(b.now) == "goniometer stale: no reading for 100000 tick(s) (4000000.0 ms)"
    b = Bench(fes_spec(goniometer_max_age_periods=99_999.5))
    b.tick = 200_000
    b.fresh()
    b.state.exo_heartbeat_ns = b.now - 1_000_000_000_000
    assert b.limiter.check(b.now) == "exoskeleton heartbeat lost: 1000000 ms old"


@pytest.mark.parametrize("angle", [50.0, 180.0])
def test_the_elbow_at_the_ends_of_its_range_is_inside_it(angle: float) -> None:
    b = Bench()
    b.angle = angle
    b.fresh()
    assert b.limiter.check(b.now) is None


def test_an_unconfigured_limiter_refuses_co_stimulation() -> None:
    """Before any envelope is set (the daemon always sets one first) co-stimulation is not allowed."""
    spec = fes_spec()
    b = Bench(spec)
    fresh = FesLimiter(spec, b.state, P)
    fresh.start_running(b.now)
    b.fresh()
    cause = fresh.limit(pulse(biceps=(5.0, 300.0), triceps=(5.0, 300.0)), np.zeros(4), np.zeros(3), b.now)
    assert cause == "biceps and triceps pulses on one tick: this policy does not allow co-stimulation"


def test_the_overflow_and_interval_causes_word_for_word() -> None:
    b = Bench()
    b.step(np.array([1e308, 1e308, 0.0, 0.0]))
    assert b.cause == "policy output overflows (sum of the actions is not finite)"
    # Figures a millionth apart show only at large ones: pulses 1,000 s apart, at most one per 2,000 s.
    b, _ = limiter_at({"min_pulse_interval_s": 2000.0, "episode_timeout_s": 1e6})
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_000_000_000) is None
    assert limit_at(b, pulse(biceps=(5.0, 100.0)), 1_001_000_000_000) == (
        "two biceps pulses 1000000 ms apart: at most one per 2e+06 ms"
    )


def test_the_timeout_cause_gives_the_configured_time() -> None:
    # 1,000.375 s is exact in binary and prints as 1000.38 (six significant digits, half to even).
    b = Bench(fes_spec(episode_timeout_s=1000.375))
    b.tick = 25_010
    b.fresh()
    assert b.limiter.check(b.now) == "repetition timeout: not settled within 1000.38 s"
