"""The FES rig's device faults in real time: the daemon against the emulated bench on a thread of its
process, the default PID stimulating, one fault after a quiet stretch; checked on what the daemon handed to
the buses (bench/sensor_latency.py's FES case, which stamps both ends with perf_counter_ns).

Always: the rig goes SAFE with the fault's cause, every brake is commanded on and Ll_Stop goes out, and
no pulse follows the Ll_Stop. Timing depends on this shared machine's scheduling: a run that misses the
target (brakes on and Ll_Stop within two 40 ms periods of the device's last good message, one for an
EMCY), or whose emulator thread was starved into a late answer before the fault came (the rule is one
period for every answer), is retried, three in all."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

# bench/ is scripts run from the repository's root as `python -m bench.NAME`: import them the same way.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench import sensor_latency

TIMING_FAULTS = ("goniometer stale", "no acknowledgement", "consecutive deadline misses")
CASES = [
    ("stimulator silent", "no acknowledgement of", 2),
    ("exoskeleton silent", "goniometer stale: no reading for 1 tick", 2),
    ("EMCY", "EMCY 0x5000 (HARDWARE)", 1),
]


def _within(run: dict[str, Any], periods: int) -> bool:
    limit = periods * sensor_latency.FES_PERIOD_MS
    return max(run["brakes_on_ms"], run["ll_stop_ms"]) <= limit


@pytest.mark.parametrize(("fault", "fragment", "periods"), CASES, ids=[c[0] for c in CASES])
def test_a_device_fault_stops_the_rig_on_the_wire_within_its_periods(
    fault: str, fragment: str, periods: int
) -> None:
    runs = []
    for _ in range(3):
        run = _run(fault)
        runs.append(run)
        if run is None:
            continue
        assert run["stopped"] and fragment in str(run["cause"]), run
        assert run["pulses_after_stop"] == 0, run
        if _within(run, periods):
            break
    else:
        raise AssertionError(f"three runs in a row outside {periods} periods or pre-empted: {runs}")


def _run(fault: str) -> dict[str, Any] | None:
    """One run, or None when a timing fault stopped the rig before the fault was put in."""
    run = sensor_latency.fes_fault_run(fault)
    if not run["fault_applied"]:
        assert any(f in str(run["cause"]) for f in TIMING_FAULTS), run
        return None
    return run


def test_a_stuck_goniometer_stops_the_rig_after_ten_pulses_that_should_have_moved_it() -> None:
    run = next(r for r in (_run("stuck goniometer") for _ in range(3)) if r is not None)
    assert run["stopped"] and "goniometer stuck: 10 pulses" in str(run["cause"]), run
    assert run["pulses_after_stop"] == 0
    # The PID was still ramping its width at the fault: a few pulses below half the cap's charge first.
    assert 10 <= run["pulses_from_fault_to_stop"] <= 16, run
