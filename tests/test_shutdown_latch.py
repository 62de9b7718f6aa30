"""Nothing latches after shutdown: deadline misses while the daemon winds down (a loaded machine, once in
six finger + FES runs) are reported, not turned into IDLE → SAFE after the rigs already reached their
safe command, and the run's exit code stays that of the run.

The misses are forced on the simulated clock: from a given time on, every tick wakes 2 ms late (the
threshold is 1 ms, three in a row are a fault), exactly as a stalled machine would wake the loop.
"""

from __future__ import annotations

from dataclasses import replace

from fes_lockstep_util import ROOT, private

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.daemon import RunOptions
from spinal.tools.cli import EXIT_OK, EXIT_SAFE, run_exit_code

CONFIG = ROOT / "configs" / "finger_fes.toml"
DURATION_S = 1.5
LATE_NS = 2_000_000


def both() -> DaemonConfig:
    cfg = replace(load_config(CONFIG), store_dir=None, control=ControlConfig(enabled=False))
    return private(cfg, "latch")


def run_late_from(late_from_s: float) -> dict:
    """A finger + FES lockstep run whose every tick from `late_from_s` on wakes LATE_NS late."""
    h = Lockstep(both(), RunOptions(duration_s=DURATION_S, lockstep=True))
    clock = h.clock
    on_time = clock.sleep_until

    def late(deadline_ns: int) -> int:
        wake = on_time(deadline_ns)
        return clock.advance(LATE_NS) if deadline_ns >= late_from_s * 1e9 else wake

    clock.sleep_until = late  # type: ignore[method-assign]
    return h.run()


def states(summary: dict, rig: str) -> list[str]:
    return [t["to"] for t in summary["rigs"][rig]["safety_transitions"]]


def test_deadline_misses_during_the_shutdown_hold_do_not_latch_safe() -> None:
    summary = run_late_from(DURATION_S + 0.01)  # from the tick after shutdown began
    assert summary["max_consecutive_misses"] >= 3, "the misses were there"
    for rig in ("finger", "fes"):
        assert states(summary, rig) == ["ARMING", "RUNNING", "IDLE"], summary["rigs"][rig]
        assert summary["rigs"][rig]["final_state"] == "IDLE"
        after = summary["rigs"][rig]["faults_after_shutdown"]
        assert [f["cause"] for f in after] == ["3 consecutive deadline misses"], after
        assert after[0]["t_s"] > summary["rigs"][rig]["safety_transitions"][-1]["t_s"]
    assert run_exit_code(summary) == EXIT_OK


def test_the_same_misses_while_running_still_latch_safe() -> None:
    summary = run_late_from(1.0)
    for rig in ("finger", "fes"):
        assert states(summary, rig)[:3] == ["ARMING", "RUNNING", "SAFE"], summary["rigs"][rig]
        safe = summary["rigs"][rig]["safety_transitions"][2]
        assert safe["cause"] == "3 consecutive deadline misses"
        assert summary["rigs"][rig]["faults_after_shutdown"] == []
    assert run_exit_code(summary) == EXIT_SAFE


def test_an_estop_after_shutdown_still_latches() -> None:
    """Only faults are not latched after shutdown: a stop is never refused."""
    h = Lockstep(both(), RunOptions(duration_s=DURATION_S, lockstep=True))
    done: list[int] = []

    def estop_in_the_hold(t_ns: int) -> None:
        if t_ns >= (DURATION_S + 0.02) * 1e9 and not done:
            done.append(t_ns)
            h.daemon.request_estop("operator, during the shutdown hold")

    h.clock.add_listener(estop_in_the_hold)
    summary = h.run()
    for rig in ("finger", "fes"):
        assert states(summary, rig) == ["ARMING", "RUNNING", "IDLE", "ESTOP"], summary["rigs"][rig]
