"""A policy's envelope narrows the rig's limits by action name: a named entry wins over `"*"` whatever
their order in the file, and an envelope that leaves no range (min = max) or no motion (slew 0) is
refused, on its own and as the finger rig reads its legacy keys."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FINGER_CONFIG

from spinal.firmware_host.config import load_config
from spinal.firmware_host.envelope import ActionLimits, narrow
from spinal.firmware_host.rig import EnvelopeError

RIG = ActionLimits(("a", "b"), np.array([0.0, 0.0]), np.array([10.0, 10.0]), np.array([2.0, 2.0]))


@pytest.mark.parametrize(
    "envelope",
    [
        {"a": {"max": 5.0, "slew_per_tick": 0.5}, "*": {"max": 8.0, "slew_per_tick": 1.0}},
        {"*": {"max": 8.0, "slew_per_tick": 1.0}, "a": {"max": 5.0, "slew_per_tick": 0.5}},
    ],
)
def test_a_named_entry_wins_over_the_wildcard_in_any_order(envelope: dict) -> None:
    limits = narrow(RIG, envelope)
    assert limits.hi.tolist() == [5.0, 8.0] and limits.slew.tolist() == [0.5, 1.0]
    assert limits.lo.tolist() == [0.0, 0.0]


def test_the_finger_legacy_cap_is_the_wildcard_and_a_named_tendon_still_wins() -> None:
    """The finger turns floor_ma/cap_ma/slew_ma_per_tick into `"*"` after the named entries."""
    spec = load_config(FINGER_CONFIG).rig()
    limits = spec.envelope_limits({"FDP.current_mA": {"max": 800.0}, "cap_ma": 1500.0})
    assert limits.hi.tolist() == [800.0] + [1500.0] * 5


@pytest.mark.parametrize(
    ("envelope", "words"),
    [
        ({"a": {"min": 5.0, "max": 5.0}}, "envelope makes no sense: a min 5 ≥ max 5"),
        ({"*": {"min": 4.0}, "b": {"max": 4.0}}, "b min 4 ≥ max 4"),
        ({"a": {"slew_per_tick": 0.0}}, "a slew_per_tick 0 must be positive"),
        ({"*": {"slew_per_tick": 0}}, "b slew_per_tick 0 must be positive"),
    ],
)
def test_no_range_or_no_motion_is_refused(envelope: dict, words: str) -> None:
    with pytest.raises(EnvelopeError) as err:
        narrow(RIG, envelope)
    assert words in str(err.value)


def test_the_finger_refuses_a_zero_slew_and_an_equal_floor_and_cap() -> None:
    spec = load_config(FINGER_CONFIG).rig()
    with pytest.raises(EnvelopeError, match="slew_per_tick 0 mA must be positive"):
        spec.envelope_limits({"slew_ma_per_tick": 0.0})
    with pytest.raises(EnvelopeError, match="min 900 ≥ max 900"):
        spec.envelope_limits({"floor_ma": 900.0, "cap_ma": 900.0})
