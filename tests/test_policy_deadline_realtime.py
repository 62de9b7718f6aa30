"""In real time, a policy step that overruns never holds the loop: the finger (200 Hz) keeps its
deadlines beside an FES policy whose step takes tens of milliseconds, the FES rig writes its safe
command at its next tick, and an e-stop sent while that step is still running reaches the wire within
a period. The model is a real ONNX network; the step cap it would fail at load is raised for it, to
stand for a model that is slow for reasons a load-time check cannot see (another machine, contention)."""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from fes_lockstep_util import ROOT, private, with_section
from onnx_models import chain, executor, one_product, policy_file

from spinal.device_sim.inprocess import EmulatorThread
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.daemon import Daemon, RunOptions
from spinal.firmware_host.policy_loader import load_for_rig
from spinal.firmware_host.policy_runner import LATE, OK, PolicyCall, StepTiming
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.supervisor import SafetyState
from spinal.policies import onnx_check
from spinal.rt.process import below_the_loop

BOTH = ROOT / "configs" / "finger_fes.toml"
FINGER_PERIOD_NS = 5_000_000
FES_PERIOD_NS = 40_000_000
TRIES = 5  # the timing part is retried with this bound: a loaded machine may stall any one run


@pytest.fixture
def big_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(onnx_check, "MAX_STEP_FLOP", 1 << 40)


def realtime_config(tag: str, path: Path = BOTH) -> DaemonConfig:
    """A shipped config in real time; the sensor-age rules relaxed so only the policy can latch the FES
    rig SAFE, and misses counted, never latched, so the finger's own timing is measured, not faulted."""
    cfg = replace(load_config(path), store_dir=None, control=ControlConfig(enabled=False))
    cfg = private(cfg, tag)
    cfg = replace(
        cfg,
        process=replace(cfg.process, mlockall=False),
        loop=replace(cfg.loop, max_consecutive_misses=1 << 30),
    )
    for spec in cfg.rigs:
        if spec.kind == "finger":
            relaxed = {"encoder_max_age_periods": 4000.0, "heartbeat_timeout_s": 3600.0}
            cfg = cfg.with_rig(replace(spec, safety={**spec.safety, **relaxed}))  # type: ignore[call-arg, attr-defined]
    return with_section(cfg, "safety", goniometer_max_age_periods=1000.0, goniometer_frozen_ticks=100000)


def test_a_step_is_given_up_at_its_deadline_and_abandoned_between_nodes(big_steps: None) -> None:
    policy = executor(chain(4, n=1024))  # four products of ~2 GFLOP: tens of milliseconds
    call = PolicyCall(policy, 3, 4, StepTiming(budget_ns=1_000_000), "test")
    try:
        call.obs[:] = (120.0, 0.0, 0.0)
        # The work done is judged in CPU seconds (this process's, every thread's), which a loaded
        # machine does not stretch; the wait for the deadline in wall seconds, retried with a bound.
        for attempt in range(TRIES):
            t0, c0 = time.perf_counter(), time.process_time()
            whole = policy.choose(call.obs)  # the whole step, on this thread
            full_s, full_cpu = time.perf_counter() - t0, time.process_time() - c0
            assert whole == 1
            t0, c0 = time.perf_counter(), time.process_time()
            assert call.run(0) == LATE
            waited = time.perf_counter() - t0
            assert call.busy
            end = time.monotonic() + 30.0
            while call.poll():
                assert time.monotonic() < end
                time.sleep(0.001)
            abandoned_cpu = time.process_time() - c0
            if (waited < full_s / 4 and abandoned_cpu < full_cpu * 3 / 4) or attempt == TRIES - 1:
                break
        assert waited < full_s / 4, (waited, full_s)
        assert abandoned_cpu < full_cpu * 3 / 4, (abandoned_cpu, full_cpu)  # after a node, not at the end
        quick = PolicyCall(executor(chain(1, n=8)), 3, 4, StepTiming(budget_ns=1_000_000_000), "quick")
        quick.obs[:] = call.obs
        assert quick.run(0) == OK and quick.act.tolist() == [8.0, 250.0, 0.0, 0.0]
        quick.close()
        assert call.run(1) in (OK, LATE), "the call runs again once its abandoned step is dropped"
    finally:
        call.close()


class Sleeper:
    """A threaded policy late by the clock but not by its own work (its step waits, using no CPU), as a
    step whose thread is kept from its core is."""

    releases_gil = True

    def reset(self) -> None:
        """Stateless."""

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        time.sleep(0.005)
        out[:] = 1.0


def test_a_step_late_by_the_clock_but_not_by_its_own_work_does_not_count(big_steps: None) -> None:
    """Both are late (their actions unused); only the one over its budget in CPU counts towards SAFE."""
    for policy, counts in ((Sleeper(), 0), (executor(chain(4, n=1024)), 1)):
        call = PolicyCall(policy, 3, 4, StepTiming(budget_ns=1_000_000), "count")  # type: ignore[arg-type]
        try:
            # On time only if this thread was itself held up past the step's end (a loaded machine).
            assert call.run(0) == LATE or isinstance(policy, Sleeper)
            end = time.monotonic() + 30.0
            while call.poll():
                assert time.monotonic() < end
                time.sleep(0.001)
            assert call.late_in_a_row == counts, type(policy).__name__
        finally:
            call.close(wait_s=5.0)


class EmulatorBelowTheLoop(EmulatorThread):
    """The in-process emulator, its thread one priority below the loop as the daemon's own threads are
    (`below_the_loop`), so that other processes' load cannot make its boards late (`spinal run` runs
    the emulator in a process of its own)."""

    def __init__(self, config: DaemonConfig) -> None:
        super().__init__(config, rate_hz=200.0)  # boards answer within a 25 Hz rig's tick, as real ones do
        self._priority = config.process.sched_fifo_priority

    def _run(self) -> None:
        below_the_loop(self._priority)
        super()._run()


def run_realtime(tmp: Path, tag: str, cfg: DaemonConfig, rig: str, seconds: float) -> dict[str, Any]:
    """A real-time run whose `rig` steps one product of 2048 × 2048 matrices (~17 GFLOP in one node, which
    no abort cuts short once begun), always asking a biceps pulse; an e-stop is sent once the rig went
    SAFE on it, while that step may still run."""
    fast = load_for_rig(
        policy_file(chain(1, n=8)), cfg.rig(rig), cfg.loop.base_hz, rigs_in_loop=len(cfg.rigs)
    )
    slow = replace(fast, policy=executor(one_product(2048)))
    log = tmp / f"{tag}.log"
    options = RunOptions(duration_s=seconds, telemetry_path=tmp / f"{tag}.tlm", can_log=log)
    daemon = Daemon(cfg, options, initial={rig: slow})
    emulator = EmulatorBelowTheLoop(cfg)
    out: dict[str, Any] = {}
    thread = threading.Thread(target=lambda: out.update(daemon.run()), daemon=True)
    thread.start()
    emulator.start()
    run = daemon.rig(rig)
    end = time.monotonic() + 60.0
    while run.supervisor.state != SafetyState.SAFE and time.monotonic() < end and thread.is_alive():
        time.sleep(0.0005)
    sent = {"busy": run.active.call.busy, "wall": time.time(), "loop_ns": time.perf_counter_ns()}
    daemon.request_estop("operator, while the step may still run")
    thread.join(timeout=120.0)
    emulator.close()
    frames = [m for m in can.CanutilsLogReader(str(log)) if not m.is_rx and m.timestamp >= sent["wall"]]
    return {
        "summary": out,
        "daemon": daemon,
        "rows": {r.name: daemon.telemetry(r.name)[1] for r in daemon.rigs},
        "sent": sent,
        "frames": frames,
        "pulses": next(e for e in emulator.emulators if hasattr(e, "stimulator")).stimulator.counters.pulses,  # type: ignore[attr-defined]
    }


def armed(r: dict[str, Any], rig: str) -> bool:
    """Whether `rig` armed at all (on a loaded machine an emulated board can miss its arming deadline:
    that run says nothing about policies, and is tried again)."""
    return bool((r["rows"][rig]["state"] == SafetyState.RUNNING).any())


def safe_after_first_step(r: dict[str, Any], rig: str) -> tuple[int, int, int]:
    """(first policy step row, first SAFE row, ns between them) of `rig`'s telemetry."""
    rows = r["rows"][rig]
    running = np.flatnonzero(rows["state"] == SafetyState.RUNNING)
    first = int(running[0]) + 1  # its first policy step is the tick after the one that armed
    safe = np.flatnonzero(rows["state"] == SafetyState.SAFE)
    assert len(safe) and safe[0] > first, r["summary"]["rigs"][rig]["safety_transitions"]
    return first, int(safe[0]), int(rows["t_ns"][safe[0]] - rows["t_ns"][first])


def causes(r: dict[str, Any], rig: str) -> list[str]:
    return [t["cause"] for t in r["summary"]["rigs"][rig]["safety_transitions"]]


def test_a_late_fes_step_costs_the_finger_no_deadline_and_a_stop_gets_through(
    big_steps: None, tmp_path: Path
) -> None:
    for attempt in range(TRIES):
        r = run_realtime(tmp_path, f"both{attempt}", realtime_config("rt-both"), "fes", 1.6)
        if not armed(r, "fes") and attempt < TRIES - 1:
            continue
        fes, finger = r["rows"]["fes"], r["rows"]["finger"]
        first, safe, safe_ns = safe_after_first_step(r, "fes")
        assert any("policy step" in c and "budget" in c for c in causes(r, "fes")), causes(r, "fes")
        # What the FES rig wrote at SAFE: no stimulation, every brake on; no pulse ever reached the
        # stimulator although the model asks one every step.
        assert (fes["command"][safe] == 0).all() and (fes["supervised"][safe] == 1).all()
        assert r["pulses"] == 0
        # The finger beside it: RUNNING on every tick from the FES step to the stop, and its lateness
        # (kept RUNNING is a timing figure too: on a loaded machine its board's watchdog may fire).
        t0 = fes["t_ns"][first]
        window = (finger["t_ns"] >= t0) & (finger["state"] == SafetyState.RUNNING)
        quiet = (finger["t_ns"] >= t0 - 300_000_000) & (finger["t_ns"] < t0 - 20_000_000)
        ran = np.flatnonzero(window)
        finger_safe = [
            t["cause"] for t in r["summary"]["rigs"]["finger"]["safety_transitions"] if t["to"] == "SAFE"
        ]
        kept = (
            len(ran) > 0
            and ran[0] == np.searchsorted(finger["t_ns"], t0)
            and len(ran) == ran[-1] - ran[0] + 1
            and finger["t_ns"][ran[-1]] >= fes["t_ns"][safe]
            and not finger_safe
        )
        if not kept:
            if attempt < TRIES - 1:
                continue
            raise AssertionError(f"the finger did not run on every tick through the attack: {finger_safe}")
        late_max = int(finger["lateness_ns"][window].max())
        estops = [
            m.timestamp
            for m in r["frames"]
            if m.channel == "can0"
            and not m.is_extended_id
            and cs.split_id(m.arbitration_id)[1] == cs.Cmd.ESTOP
        ]
        assert estops, "the e-stop reached the finger's bus"
        estop_ms = (min(estops) - r["sent"]["wall"]) * 1e3
        figures = {
            "fes_safe_after_first_step_ms": safe_ns / 1e6,
            "finger_late_max_ms": late_max / 1e6,
            "finger_quiet_late_max_ms": int(finger["lateness_ns"][quiet].max()) / 1e6,
            "finger_missed": int(finger["missed"][window].sum()),
            "estop_to_wire_ms": estop_ms,
            "step_still_running_at_estop": r["sent"]["busy"],
        }
        timely = safe_ns <= FES_PERIOD_NS and late_max < FINGER_PERIOD_NS and estop_ms < 5.0 + 3.0
        if timely:
            break
    print(figures)
    assert safe_ns <= FES_PERIOD_NS, figures  # SAFE at the next rig tick: within two of its periods
    assert late_max < FINGER_PERIOD_NS, figures  # the step alone takes ~0.1 s: the loop never waited on it
    assert estop_ms < 5.0 + 3.0, figures  # a finger period, plus the tick that carries the stop


def test_a_step_still_running_at_the_next_tick_latches_safe_and_a_stop_gets_through(
    big_steps: None, tmp_path: Path
) -> None:
    cfg = realtime_config("rt-fes", BOTH.with_name("fes.toml"))
    for attempt in range(TRIES):
        r = run_realtime(tmp_path, f"fes{attempt}", cfg, "fes", 3.0)
        if not armed(r, "fes") and attempt < TRIES - 1:
            continue
        _, safe, safe_ns = safe_after_first_step(r, "fes")
        assert any("still running at the next rig tick" in c for c in causes(r, "fes")), causes(r, "fes")
        fes = r["rows"]["fes"]
        assert (fes["command"][safe] == 0).all() and (fes["supervised"][safe] == 1).all()
        assert r["pulses"] == 0
        estop = next(t for t in r["summary"]["rigs"]["fes"]["safety_transitions"] if t["to"] == "ESTOP")
        latched_ms = (r["daemon"].started_ns + estop["t_s"] * 1e9 - r["sent"]["loop_ns"]) / 1e6
        brakes = [m.timestamp for m in r["frames"] if m.channel == "exoskeleton"]
        wire_ms = (min(brakes) - r["sent"]["wall"]) * 1e3 if brakes else None
        figures = {
            "fes_safe_after_first_step_ms": safe_ns / 1e6,
            "step_still_running_at_estop": r["sent"]["busy"],
            "estop_latched_after_ms": latched_ms,
            "first_exoskeleton_frame_after_ms": wire_ms,
        }
        if safe_ns <= FES_PERIOD_NS and r["sent"]["busy"] and wire_ms is not None and wire_ms < 43.0:
            break
    print(figures)
    assert safe_ns <= FES_PERIOD_NS, figures
    assert r["sent"]["busy"], figures  # the stop below was sent while the step still ran
    assert latched_ms < 43.0 and wire_ms is not None and wire_ms < 43.0, figures  # a 40 ms period, + 3 ms
