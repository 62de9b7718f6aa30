"""The soft arm limiter's rules that no other test pinned (mutants of rigs/soft_arm/limiter.py the rest
of the suite let through), on the limiter itself: a vented chamber starts from its floor, an envelope's
minimum holds, the overflow cause, and the probe's push counted from the start of running."""

from __future__ import annotations

import numpy as np
import pytest
from soft_lockstep_util import soft_config

from spinal.firmware_host.rigs.soft_arm.limiter import SoftArmLimiter
from spinal.firmware_host.rigs.soft_arm.state import SoftArmState

PERIOD = 20_000_000


def limiter(**sections: dict) -> tuple[SoftArmLimiter, np.ndarray, np.ndarray, object]:
    spec = soft_config(**sections).rig()
    signals = spec.signals()
    lim = SoftArmLimiter(spec, SoftArmState(spec.devices, signals), PERIOD)
    return lim, signals.command, signals.supervised, spec


def test_a_vented_chamber_becomes_active_at_its_floor_then_slews() -> None:
    lim, command, supervised, _ = limiter()
    command[:] = [10.0, 20.0, 30.0, 0.0, 0.0, 0.0]  # the safe command: chambers vented
    request = np.array([10.0, 20.0, 30.0, 1.7, 0.9, 1.0])
    assert lim.limit(request, command, supervised, 0) is None
    np.testing.assert_allclose(command, [10.0, 20.0, 30.0, 1.0, 0.9, 1.0])
    assert lim.limit(request, command, supervised, PERIOD) is None
    np.testing.assert_allclose(command[3:], [1.1, 0.9, 1.0])


def test_an_envelope_minimum_holds_against_a_lower_request() -> None:
    lim, command, supervised, spec = limiter()
    lim.set_envelope(spec.envelope_limits({"P1.pressure_bar": {"min": 1.2}}), running=True)
    command[:] = [0.0, 0.0, 0.0, 1.5, 0.9, 0.9]
    for k in range(10):
        assert lim.limit(np.array([0.0, 0.0, 0.0, 0.9, 0.9, 0.9]), command, supervised, k * PERIOD) is None
    assert command[3] == pytest.approx(1.2)


def test_finite_actions_whose_sum_overflows_are_refused_with_the_cause() -> None:
    lim, command, supervised, _ = limiter()
    with np.errstate(over="ignore"):
        cause = lim.limit(np.array([1e308, 1e308, 0.0, 0.0, 0.0, 0.0]), command, supervised, 0)
    assert cause == "policy output overflows (sum of the actions is not finite)"


def test_the_probe_pushes_after_push_at_s_of_running() -> None:
    lim, command, supervised, _ = limiter(probe={"push_at_s": 0.5})
    assert supervised.shape == (4,)
    started = 10_000_000_000
    lim.start_running(started)
    request = np.array([0.0, 0.0, 0.0, 0.9, 0.9, 0.9])
    lim.limit(request, command, supervised, started + 499_999_999)
    assert supervised[3] == 0.0
    lim.limit(request, command, supervised, started + 500_000_000)
    assert supervised[3] == 10.0  # depth_mm


def test_the_vent_flags_say_closed_while_running_and_open_in_the_safe_state() -> None:
    """What telemetry records as P1-P3.vent: 0 on every limited tick, 1 in the safe command."""
    lim, command, supervised, _ = limiter(probe={"push_at_s": 0.5})
    lim.safe_command(command, supervised)
    assert supervised.tolist() == [1.0, 1.0, 1.0, 0.0]
    lim.start_running(0)
    lim.limit(np.array([0.0, 0.0, 0.0, 0.9, 0.9, 0.9]), command, supervised, 0)
    assert supervised.tolist() == [0.0, 0.0, 0.0, 0.0]
