"""A soft-arm reading no working sensor gives is a sensor fault: SAFE with its cause, vented on the wire.

The emulated devices put the impossible value in their Present items, so it reaches the daemon in the
tick's Sync Read replies like any reading: a chamber below absolute vacuum (the issue's −5000 mbar), a
winch more than a turn outside its travel, a tip outside the tracker's volume, a probe force beyond its
load cell, a displacement beyond its stroke. Odd but possible values (a vented chamber reading −20
mbar, the probe at its end stop) trip nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from soft_lockstep_util import at, fault, rig, run, safe_causes, soft_config
from test_soft_safety import _safe_on_the_wire

from spinal.device_sim.lockstep import Lockstep

FAULT_S = 2.5


def reads(change: Callable[[Any], None]) -> Callable[[Lockstep], None]:
    """From FAULT_S on, after every physics step, `change(devices)` overrides what the plant measured."""

    def start(h: Lockstep) -> None:
        emu = h.emulators["soft_arm"]
        measure = emu._measure

        def measure_then_change(elapsed_ns: int) -> None:
            measure(elapsed_ns)
            change(emu.devices)

        emu._measure = measure_then_change

    return at(FAULT_S, start)


def winch(deg: float) -> Callable[[Any], None]:
    return lambda d: setattr(d.servos[1], "present_deg", deg)


IMPOSSIBLE = [
    pytest.param(
        fault(FAULT_S, {"device": "P1", "fault": "over_pressure", "mbar": -5000}),
        "P1 (id 11) reads -5 bar, below absolute vacuum (-1.01325 bar gauge): a sensor fault",
        id="chamber-below-vacuum",
    ),
    pytest.param(
        reads(winch(720.0)), "T2 (id 2) reads 720 deg, outside [-360, 450] deg: a sensor fault", id="winch"
    ),
    pytest.param(
        reads(winch(-450.0)),
        "T2 (id 2) reads -450 deg, outside [-360, 450] deg: a sensor fault",
        id="winch-below",
    ),
    pytest.param(
        reads(lambda d: d.tracker.set_position_mm(0.0, 1500.0, 150.0)),
        "tracker (y) reads 1500 mm, outside [-1000, 1000] mm: a sensor fault",
        id="tip",
    ),
    pytest.param(
        reads(lambda d: d.probe.set_reading(-250.0, 0.0)),
        "probe (force) reads -250 N, outside [-100, 100] N: a sensor fault",
        id="probe-force",
    ),
    pytest.param(
        reads(lambda d: d.probe.set_reading(0.0, 45.0)),
        "probe (displacement) reads 45 mm, outside [-1, 31] mm: a sensor fault",
        id="probe-stroke",
    ),
]


@pytest.mark.parametrize(("setup", "cause"), IMPOSSIBLE)
def test_an_impossible_reading_is_a_sensor_fault(setup: Callable[[Lockstep], None], cause: str) -> None:
    summary, tap, _h, rows = run(soft_config(), 3.0, setup=setup)
    assert safe_causes(summary) == [cause]
    _safe_on_the_wire(tap, rows, FAULT_S, 2)


@pytest.mark.parametrize(
    "setup",
    [
        pytest.param(fault(FAULT_S, {"device": "P2", "fault": "over_pressure", "mbar": -20}), id="offset"),
        pytest.param(reads(lambda d: d.probe.set_reading(3.0, 30.5)), id="probe-at-its-end-stop"),
        pytest.param(reads(winch(-5.0)), id="winch-a-little-below-0"),
    ],
)
def test_an_odd_but_possible_reading_trips_nothing(setup: Callable[[Lockstep], None]) -> None:
    summary, _, _, _ = run(soft_config(), 3.0, setup=setup)
    assert [t["to"] for t in rig(summary)["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]
