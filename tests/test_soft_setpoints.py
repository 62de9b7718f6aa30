"""The `setpoints` policy kind the soft arm ships with: rows held from their ticks on, the payload codec,
what it refuses, and the shipped default policy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spinal.firmware_host.rigs.soft_arm.default_policy import default_policy, default_steps
from spinal.firmware_host.rigs.soft_arm.spec import ACTIONS
from spinal.policies.bundle import BundleError, unpack_bundle
from spinal.policies.kinds import build_policy
from spinal.policies.setpoints import (
    SetpointsError,
    SetpointsPayload,
    decode_payload,
    encode_payload,
    setpoints_bundle,
)


def policy(steps: list[tuple[float, tuple[float, ...]]]):  # type: ignore[no-untyped-def]
    data = setpoints_bundle(name="t", rig="soft_arm", rate_hz=50.0, actions=ACTIONS, steps=steps)
    return build_policy(unpack_bundle(data))


def outputs(p, ticks: range) -> np.ndarray:  # type: ignore[no-untyped-def]
    out = np.empty(len(ACTIONS))
    rows = []
    for t in ticks:
        p.step(np.empty(0), t, out)
        rows.append(out.copy())
    return np.array(rows)


def test_each_row_holds_from_its_tick_until_the_next() -> None:
    a, b, c = (0, 0, 0, 0.9, 0.9, 0.9), (10, 20, 30, 1.0, 1.1, 1.2), (90, 90, 90, 1.7, 1.7, 1.7)
    p = policy([(0.0, a), (0.1, b), (1.0, c)])  # ticks 0, 5, 50 at 50 Hz
    got = outputs(p, range(60))
    assert (got[:5] == a).all() and (got[5:50] == b).all() and (got[50:] == c).all()
    p.reset()
    assert (outputs(p, range(3)) == a).all()
    assert (outputs(p, range(100, 101)) == c).all()
    assert (outputs(p, range(7, 8)) == b).all(), "an episode restarted without a reset starts over"


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.integers(1, 10_000), min_size=0, max_size=8, unique=True),
    st.integers(0, 2**32 - 1),
)
def test_payload_round_trip(later_ticks: list[int], seed: int) -> None:
    ticks = np.array([0, *sorted(later_ticks)], dtype=np.int64)
    values = np.random.default_rng(seed).uniform(-100, 100, (len(ticks), 6))
    back = decode_payload(encode_payload(SetpointsPayload(ticks, values)))
    assert np.array_equal(back.ticks, ticks) and np.array_equal(back.values, values)


@pytest.mark.parametrize(
    ("ticks", "values", "match"),
    [
        ([1], [[0.0] * 6], "start at 0"),
        ([0, 5, 5], [[0.0] * 6] * 3, "increase strictly"),
        ([0], [[np.nan] * 6], "NaN"),
        ([0, 1], [[0.0] * 6], "must be"),
        ([], np.zeros((0, 6)), "K > 0"),
    ],
)
def test_bad_payloads_are_refused(ticks: list[int], values: list[list[float]], match: str) -> None:
    with pytest.raises(SetpointsError, match=match):
        SetpointsPayload(np.array(ticks, dtype=np.int64), np.array(values, dtype=float))


def test_a_table_that_does_not_fit_the_actions_is_refused() -> None:
    data = setpoints_bundle(
        name="t", rig="soft_arm", rate_hz=50.0, actions=ACTIONS[:5], steps=[(0.0, (0,) * 6)]
    )
    with pytest.raises(BundleError, match="6 setpoint columns for 5 actions"):
        build_policy(unpack_bundle(data))


def test_the_default_is_configuration_one_and_reproducible() -> None:
    # Seed 002's configuration I (V-B 1) as the table it is: T2, T3 released to 30° at 1 s, then P1 from
    # 0.9 to 1.7 bar in 0.2 bar steps a second (the file's bytes are the shipped .spol's: test_soft_config).
    assert default_steps() == [
        (0.0, (0.0, 0.0, 0.0, 0.9, 0.9, 0.9)),
        (1.0, (0.0, 30.0, 30.0, 0.9, 0.9, 0.9)),
        (2.0, (0.0, 30.0, 30.0, 1.1, 0.9, 0.9)),
        (3.0, (0.0, 30.0, 30.0, 1.3, 0.9, 0.9)),
        (4.0, (0.0, 30.0, 30.0, 1.5, 0.9, 0.9)),
        (5.0, (0.0, 30.0, 30.0, 1.7, 0.9, 0.9)),
    ]
    b = unpack_bundle(default_policy())
    assert b.manifest.rig == "soft_arm" and b.manifest.kind == "setpoints" and b.manifest.observations == ()
    got = outputs(build_policy(b), range(0, 400))
    assert got[:, 0].max() == 0.0 and got[-1, 1] == got[-1, 2] == 30.0  # T2, T3 released around P1
    assert sorted(set(got[:, 3])) == [0.9, 1.1, 1.3, 1.5, 1.7] and (got[:, 4:] == 0.9).all()
