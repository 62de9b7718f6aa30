"""The finger limiter's rules that no other test drove (mutants of rigs/finger/limiter.py the rest of
the suite let through): a stale Iq, which only exists when the boards broadcast Get_Iq (iq_hz > 0);
each rule's bound and the figures its cause gives; an envelope's maximum walked all the way."""

from __future__ import annotations

import math
import sys
from dataclasses import replace

import numpy as np
from conftest import ROOT
from lockstep_util import at, rig, run, with_section
from test_supervisor import PERIOD as PERIOD_NS
from test_supervisor import Bench, finger_spec

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.config import DaemonConfig, load_config
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rigs.finger.spec import FingerSpec
from spinal.firmware_host.rigs.finger.state import TendonState
from spinal.firmware_host.supervisor import SafetyState
from spinal.rt.telemetry import read_telemetry

PERIOD_S = 0.005
IQ_HZ = 200.0


def with_iq(config: DaemonConfig, tag: str) -> DaemonConfig:
    cfg = with_section(config, "boards", iq_hz=IQ_HZ)
    return cfg.with_bus_addresses({"can0": f"{config.buses[0].address}-iq-{tag}"})


def test_a_stale_iq_goes_safe_within_its_age_limit(finger_config: DaemonConfig, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """At 200 Hz Get_Iq the limit is 2.5 Iq periods (12.5 ms): the third tick without one latches SAFE."""
    cfg = with_iq(finger_config, "stale")
    drop = at(1.0, lambda h: h.emulators["finger"].board("FDS").faults.drop_tx.add(cs.Cmd.GET_IQ))
    summary, _, _ = run(cfg, 1.5, setup=drop, telemetry_path=tmp_path / "t.tlm")
    moves = rig(summary)["safety_transitions"]
    safe = [t for t in moves if t["to"] == "SAFE"]
    assert len(safe) == 1 and safe[0]["cause"].startswith("FDS Iq stale: "), moves
    _, rows = read_telemetry(tmp_path / "t.tlm")
    safe_tick = int(rows["tick"][np.argmax(rows["state"] == SafetyState.SAFE)])
    fault_tick = round(1.0 / PERIOD_S)
    assert 1 <= safe_tick - fault_tick <= 3, (fault_tick, safe_tick)


def test_iq_on_time_never_trips(finger_config: DaemonConfig) -> None:
    summary, _, _ = run(with_iq(finger_config, "fresh"), 1.5)
    assert [t["to"] for t in rig(summary)["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]


def test_a_board_that_never_sends_iq_never_arms(finger_config: DaemonConfig) -> None:
    cfg = with_iq(finger_config, "never")

    def silent(h: Lockstep) -> None:
        h.emulators["finger"].board("LUM").faults.drop_tx.add(cs.Cmd.GET_IQ)

    summary, _, _ = run(cfg, 2.0, setup=silent)
    moves = rig(summary)["safety_transitions"]
    assert "RUNNING" not in [t["to"] for t in moves]
    assert [t["cause"] for t in moves if t["to"] == "SAFE"] == ["arming timed out: LUM Iq never received"]


# --- each rule's bound and message, on a hand-filled state (as test_supervisor's Bench) ------------

NOW = 2_000_000_000
ENCODER_LIMIT = int((2.0 + 0.5) * PERIOD_NS)  # encoder_max_age_periods + half a period of jitter
HEARTBEAT_LIMIT = 100_000_000
IQ_LIMIT = int(2.5 / IQ_HZ * 1e9)


def bench_with_iq() -> Bench:
    spec = finger_spec()
    b = Bench(replace(spec, boards={**spec.boards, "iq_hz": IQ_HZ}))
    b.fresh(NOW)
    b.state.iq_stamp_ns[:] = [NOW] * 6
    return b


def first_cause(b: Bench) -> str | None:
    return b.limiter.check(NOW)


def test_every_rule_at_its_bound_passes_and_leaves_the_cause_to_the_next() -> None:
    """An age exactly at its limit, a length exactly at the window's edge, is allowed: with a later rule
    broken as well, the cause named is the later rule's."""
    later_rules = {
        "encoder": (lambda s: s.encoder_stamp_ns.__setitem__(2, NOW - ENCODER_LIMIT), "heartbeat"),
        "heartbeat": (lambda s: s.heartbeat_stamp_ns.__setitem__(2, NOW - HEARTBEAT_LIMIT), "Iq"),
        "Iq": (lambda s: s.iq_stamp_ns.__setitem__(2, NOW - IQ_LIMIT), "axis error"),
        "excursion low": (lambda s: s.length_m.__setitem__(2, -0.030), "frozen"),
        "excursion high": (lambda s: s.length_m.__setitem__(2, 0.030), "frozen"),
    }
    breaks = {
        "heartbeat": lambda s: s.heartbeat_stamp_ns.__setitem__(4, NOW - HEARTBEAT_LIMIT - 1),
        "Iq": lambda s: s.iq_stamp_ns.__setitem__(4, NOW - IQ_LIMIT - 1),
        "axis error": lambda s: s.axis_error.__setitem__(4, int(cs.AxisError.DRV_FAULT)),
        "frozen": lambda s: freeze(s, 4),
    }
    for at_bound, (set_bound, later) in later_rules.items():
        b = bench_with_iq()
        set_bound(b.state)
        assert first_cause(b) is None, at_bound
        breaks[later](b.state)
        cause = first_cause(b)
        assert cause is not None and cause.startswith(f"{b.spec.names[4]} "), (at_bound, cause)
        assert later in cause, (at_bound, cause)


def freeze(s: TendonState, i: int) -> None:
    s.same_frames[i] = 40
    s.cmd_lo[i], s.cmd_hi[i] = 300.0, 900.0


def test_each_cause_names_the_tendon_and_its_figures() -> None:
    b = bench_with_iq()
    b.state.encoder_stamp_ns[1] = NOW - 12_600_000
    assert first_cause(b) == "FDS encoder stale: 12.6 ms old > 12.5 ms"
    b = bench_with_iq()
    b.state.heartbeat_stamp_ns[3] = NOW - 150_400_000
    assert first_cause(b) == "RI heartbeat lost: 150 ms old"
    b = bench_with_iq()
    b.state.iq_stamp_ns[0] = NOW - 13_000_000
    assert first_cause(b) == "FDP Iq stale: 13.0 ms old"
    b = bench_with_iq()
    b.state.axis_state[5] = int(cs.AxisState.IDLE)
    assert first_cause(b) == "LUM axis left closed loop: state IDLE"
    b = bench_with_iq()
    b.state.length_m[2] = 0.0305
    assert first_cause(b) == "EI excursion 30.50 mm outside [-30.0, 30.0] mm"


def test_an_envelope_narrowing_only_the_maximum_is_walked_all_the_way() -> None:
    spec = finger_spec()
    b = Bench(spec)
    req = np.full(6, 1800.0)
    outs = []
    for tick in range(12):
        b.fresh(tick * PERIOD_NS)
        outs.append(b.command(req, tick, tick * PERIOD_NS))
    b.limiter.set_envelope(spec.envelope_limits({"*": {"max": 1000.0}}), running=True)
    for tick in range(12, 30):
        b.fresh(tick * PERIOD_NS)
        outs.append(b.command(req, tick, tick * PERIOD_NS))
    got = np.array(outs)
    assert got[11].tolist() == [1800.0] * 6
    assert np.abs(np.diff(got, axis=0)).max() <= 200.0
    assert got[-10:].tolist() == [[1000.0] * 6] * 10, "the new maximum reached, and held"


def test_a_walk_ends_at_the_new_envelopes_slew() -> None:
    """From a slow envelope to a faster one while running: the walk goes at the slower slew, and the
    faster one applies once the limits are reached."""
    spec = finger_spec()
    b = Bench(spec)
    b.limiter.set_envelope(spec.envelope_limits({"*": {"max": 1500.0, "slew_per_tick": 50.0}}), running=False)
    b.limiter.start_running(0)
    b.limiter.set_envelope(spec.envelope_limits({"*": {"max": 1300.0, "slew_per_tick": 150.0}}), running=True)
    assert (b.limiter.slew == 50.0).all()
    for tick in range(8):
        b.fresh(tick * PERIOD_NS)
        b.command(np.full(6, 250.0), tick, tick * PERIOD_NS)
    assert (b.limiter.hi == 1300.0).all() and (b.limiter.slew == 150.0).all()
    b.fresh(8 * PERIOD_NS)
    assert b.command(np.full(6, 1800.0), 8, 8 * PERIOD_NS).tolist() == [400.0] * 6


def test_a_frozen_encoder_at_exactly_the_frame_count_and_the_change() -> None:
    b = bench_with_iq()
    b.state.same_frames[3] = 40
    b.state.cmd_lo[3], b.state.cmd_hi[3] = 300.0, 400.0
    expected = "RI encoder frozen: 40 identical estimates while its command moved from 300 to 400 mA"
    assert first_cause(b) == expected
    b.state.cmd_hi[3] = 399.5
    assert first_cause(b) is None, "a command that moved less than 100 mA proves nothing"
    b.state.cmd_hi[3], b.state.same_frames[3] = 400.0, 39
    assert first_cause(b) is None


def test_a_walk_goes_at_the_slower_of_the_two_slews() -> None:
    spec = finger_spec()
    b = Bench(spec)
    req = np.full(6, 1800.0)
    for tick in range(12):
        b.fresh(tick * PERIOD_NS)
        b.command(req, tick, tick * PERIOD_NS)
    b.limiter.set_envelope(spec.envelope_limits({"*": {"max": 1000.0, "slew_per_tick": 50.0}}), running=True)
    outs = []
    for tick in range(12, 40):
        b.fresh(tick * PERIOD_NS)
        outs.append(b.command(req, tick, tick * PERIOD_NS))
    steps = -np.diff(np.array(outs)[:, 0])
    assert steps[:15].tolist() == [50.0] * 15, "walked down at the new envelope's 50 mA a tick"


def test_an_overflowing_sum_is_refused_with_its_cause() -> None:
    b = Bench()
    b.fresh(0)
    with np.errstate(over="ignore"):  # numpy's own sum overflows: that is the point
        b.command(np.full(6, 1e308), 0, 0)
    assert b.sup.state == SafetyState.SAFE
    assert b.sup.transitions[-1].cause == "policy output overflows (sum of currents is not finite)"


def test_a_healthy_state_at_every_bound_takes_the_one_combined_test() -> None:
    """The rules are worked through one by one only when the combined test fails (the loop's budget
    counts on it): at every bound at once it must pass on its own."""
    b = bench_with_iq()
    s = b.state
    s.encoder_stamp_ns[0] = NOW - ENCODER_LIMIT
    s.heartbeat_stamp_ns[1] = NOW - HEARTBEAT_LIMIT
    s.iq_stamp_ns[2] = NOW - IQ_LIMIT
    s.length_m[3], s.length_m[4] = -0.030, 0.030
    s.same_frames[5] = 39

    def walked(*args: object) -> None:
        raise AssertionError("the per-rule walk ran on a healthy state")

    b.limiter._first_fault = walked  # type: ignore[method-assign]
    assert b.limiter.check(NOW) is None


def test_long_timeouts_are_exact_to_the_nanosecond() -> None:
    """A 10 s heartbeat timeout and a 0.5 Hz Get_Iq (a 5 s Iq limit): one nanosecond past either latches."""
    spec = finger_spec(heartbeat_timeout_s=10.0)
    b = Bench(replace(spec, boards={**spec.boards, "iq_hz": 0.5}))
    now = 20_000_000_000
    b.fresh(now)
    b.state.iq_stamp_ns[:] = [now - 5_000_000_000] * 6
    b.state.heartbeat_stamp_ns[2] = now - 10_000_000_000
    assert b.limiter.check(now) is None
    b.state.iq_stamp_ns[4] = now - 5_000_000_001
    assert b.limiter.check(now) == f"{b.spec.names[4]} Iq stale: 5000.0 ms old"
    b.state.heartbeat_stamp_ns[2] = now - 10_000_000_001
    assert b.limiter.check(now) == f"{b.spec.names[2]} heartbeat lost: 10000 ms old"


def test_the_hands_request_whose_numpy_sum_overflows_is_refused() -> None:
    """On the hand's 14 tendons numpy sums pairwise: −M, 0, 0, 0, M, M overflows there (M + M) though a
    running sum never does; values this large go to numpy's sum, which decides, as it always did."""
    hand = load_config(ROOT / "configs" / "hand.toml").rig()
    assert isinstance(hand, FingerSpec) and len(hand.names) == 14
    b = Bench(hand)
    b.fresh(0)
    big = 0.9 * sys.float_info.max
    req = np.array([-big, 0.0, 0.0, 0.0, big, big] + [0.0] * 8)
    assert math.isfinite(sum(req.tolist()))
    with np.errstate(over="ignore"):
        b.command(req, 0, 0)
    assert b.sup.transitions[-1].cause == "policy output overflows (sum of currents is not finite)"


def test_figures_in_the_causes_are_exact_at_large_ages() -> None:
    """A millionth's error in a figure shows only at large ones: an age of 1,000 s, and a limit of 1,000 s."""
    spec = finger_spec(encoder_max_age_periods=199_999.5, heartbeat_timeout_s=10.0)
    b = Bench(replace(spec, boards={**spec.boards, "iq_hz": 0.5}))
    now = 3_000_000_000_000
    b.fresh(now)
    b.state.iq_stamp_ns[:] = [now] * 6
    b.state.encoder_stamp_ns[1] = now - 1_000_000_000_001
    assert b.limiter.check(now) == "FDS encoder stale: 1000000.0 ms old > 1000000.0 ms"
    b.fresh(now)
    b.state.heartbeat_stamp_ns[3] = now - 1_000_000_000_000
    assert b.limiter.check(now) == "RI heartbeat lost: 1000000 ms old"
    b.fresh(now)
    b.state.iq_stamp_ns[0] = now - 1_000_000_000_000
    assert b.limiter.check(now) == "FDP Iq stale: 1000000.0 ms old"
