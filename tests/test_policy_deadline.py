"""No policy can hold the loop: a step is timed at load against its share of the tick (the figure in the
refusal), and at run time a late step's actions are not used, a second late step in a row (or a step
still running at the next rig tick) latches SAFE, and the other rig in the loop runs on untouched. Real
slow ONNX models (chains of matrix products) and a pure-Python executor that burns CPU, in lockstep."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from fes_lockstep_util import ROOT, Wire, fes_config, private, transitions
from lockstep_util import Scripted, Sniffer, contract_of
from onnx_models import chain, executor, policy_file

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.daemon import RunOptions
from spinal.firmware_host.policy_loader import LoadedPolicy, PolicyRejected, load_for_rig
from spinal.firmware_host.shadow import ShadowRun
from spinal.firmware_host.supervisor import SafetyState

BOTH = ROOT / "configs" / "finger_fes.toml"
FES_PERIOD_NS = 40_000_000


def both(tag: str = "deadline") -> DaemonConfig:
    """The finger and the FES elbow in one loop, on buses of their own."""
    cfg = replace(load_config(BOTH), store_dir=None, control=ControlConfig(enabled=False))
    return private(cfg, tag)


def fes_loaded(cfg: DaemonConfig, onnx_bytes: bytes, executor_bytes: bytes | None = None) -> LoadedPolicy:
    """The FES ONNX policy file of `onnx_bytes`, verified for this loop; its executor replaced by one of
    `executor_bytes` where given (a model the load-time timing would refuse, to drive the run-time rules)."""
    loaded = load_for_rig(
        policy_file(onnx_bytes), cfg.rig("fes"), cfg.loop.base_hz, rigs_in_loop=len(cfg.rigs)
    )
    return loaded if executor_bytes is None else replace(loaded, policy=executor(executor_bytes))


def run_both(cfg: DaemonConfig, fes: LoadedPolicy, duration: float = 1.5, setup: Any = None) -> Any:
    finger_wire = Sniffer(cfg, "can0")
    fes_wire = Wire(cfg)
    h = Lockstep(cfg, RunOptions(duration_s=duration, lockstep=True), initial={"fes": fes})
    fes_wire.attach(h)
    if setup is not None:
        setup(h)
    try:
        summary = h.run()
    finally:
        finger_wire.collect()
        fes_wire.close()
    return summary, finger_wire, fes_wire


def at(summary: dict[str, Any], rig: str, to: str) -> float:
    return next(t for t, state, _ in transitions(summary, rig) if state == to)


def test_a_slow_model_is_refused_at_load_with_its_figure_and_a_fast_one_loads() -> None:
    cfg = both()
    slow = policy_file(chain(3))  # ~0.8 GFLOP a step: milliseconds on any core
    with pytest.raises(PolicyRejected) as err:
        load_for_rig(slow, cfg.rig("fes"), cfg.loop.base_hz, rigs_in_loop=2)
    message = str(err.value)
    assert "policy step takes" in message and "ms of CPU" in message
    assert "its share of the 5 ms tick with 2 rigs in the loop is 1 ms" in message
    took = float(message.split("takes ")[1].split(" ms")[0])
    assert took > 1.0
    # The FES rig on its own loop (25 Hz: a 40 ms tick) has 16 ms: a model a quarter that size fits.
    alone = fes_config()
    loaded = load_for_rig(policy_file(chain(1)), alone.rig(), alone.loop.base_hz)
    assert 0 < loaded.step_ns <= loaded.budget_ns == 16_000_000
    assert loaded.describe()["step_ms_at_load"] > 0


def test_a_late_onnx_step_is_not_used_the_second_latches_safe_and_the_finger_runs_on() -> None:
    cfg = both()
    quiet = fes_loaded(cfg, chain(1, n=8))
    late = fes_loaded(cfg, chain(1, n=8), chain(3))  # always asks a biceps pulse, ~5 ms of CPU a step
    q, finger_q, _ = run_both(cfg, quiet)
    s, finger_s, fes_s = run_both(both("late"), late)
    fes = transitions(s, "fes")
    assert [to for _, to, _ in fes] == ["ARMING", "RUNNING", "SAFE", "IDLE"], fes
    assert "over its 1 ms budget 2 times in a row" in fes[2][2]
    # The first step is at the tick after the one that armed; SAFE at the next: the second late step.
    running, safe = at(s, "fes", "RUNNING"), at(s, "fes", "SAFE")
    assert round((safe - running) * 1e9) == 2 * FES_PERIOD_NS
    assert s["rigs"]["fes"]["policy_steps"] == {"budget_ms": 1.0, "late": 2}
    # Neither late step's biceps pulse reached the stimulator; every brake went on at SAFE.
    assert fes_s.pulses() == []
    t_safe = round(safe * 1e9)
    assert [b for t, b in fes_s.brake_commands() if t >= t_safe] and all(
        b == (True, True, True) for t, b in fes_s.brake_commands() if t >= t_safe
    )
    # The finger ran every tick as it does beside a quick FES policy: the same log, bit for bit.
    assert [to for _, to, _ in transitions(s, "finger")] == ["ARMING", "RUNNING", "IDLE"]
    assert s["rigs"]["finger"]["telemetry_sha256"] == q["rigs"]["finger"]["telemetry_sha256"]
    assert len(finger_s.torques_ma()[1]) == len(finger_q.torques_ma()[1]) > 200


def test_late_steps_are_judged_on_cpu_time_in_lockstep_so_a_seed_reproduces() -> None:
    cfg = both()
    late = fes_loaded(cfg, chain(1, n=8), chain(3))
    a, _, _ = run_both(cfg, late, duration=0.8)
    b, _, _ = run_both(both("again"), replace(late, policy=executor(chain(3))), duration=0.8)
    for rig in ("finger", "fes"):
        assert a["rigs"][rig]["telemetry_sha256"] == b["rigs"][rig]["telemetry_sha256"], rig


def test_a_late_shadow_is_dropped_and_the_active_policy_runs_on() -> None:
    cfg = both()
    quiet = fes_loaded(cfg, chain(1, n=8))
    plain, _, _ = run_both(cfg, quiet)
    candidate = fes_loaded(cfg, chain(1, n=8), chain(3))

    def shadow(h: Lockstep) -> None:
        r = h.daemon.rig("fes")
        r.set_shadow(ShadowRun(candidate, r.signals.actuated_spec, r.timing))

    shadowed, _, _ = run_both(both("shadow"), quiet, setup=shadow)
    fes = shadowed["rigs"]["fes"]
    assert fes["shadow"] is None, "dropped at its first late step"
    assert [to for _, to, _ in transitions(shadowed, "fes")] == ["ARMING", "RUNNING", "IDLE"]
    assert fes["telemetry_sha256"] == plain["rigs"]["fes"]["telemetry_sha256"]


class Burner(Scripted):
    """A pure-Python policy that asks 900 mA on every tendon after burning `cpu_s` of CPU each step."""

    def __init__(self, contract: Any, cpu_s: float) -> None:
        super().__init__(contract, lambda tick: np.full(len(contract.actions), 900.0))
        self.cpu_s = cpu_s

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        end = time.thread_time() + self.cpu_s
        while time.thread_time() < end:
            pass
        super().step(observation, tick, out)


def test_a_slow_pure_python_policy_steps_inline_and_goes_safe_on_its_second_late_step(
    finger_config: DaemonConfig,
) -> None:
    sniffer = Sniffer(finger_config, "can0")
    policy = Burner(contract_of(finger_config), 0.003)  # 3 ms of CPU against the finger's 2 ms
    h = Lockstep(finger_config, RunOptions(duration_s=1.0, lockstep=True), policies={"finger": policy})
    summary = h.run()
    sniffer.collect()
    finger = transitions(summary, "finger")
    assert [to for _, to, _ in finger] == ["ARMING", "RUNNING", "SAFE", "IDLE"], finger
    assert "over its 2 ms budget 2 times in a row" in finger[2][2]
    assert round((at(summary, "finger", "SAFE") - at(summary, "finger", "RUNNING")) * 1e9) == 2 * 5_000_000
    torques = sniffer.torques_ma()
    assert max(max(v) for v in torques.values()) <= 250.0 + 1e-3, "no late 900 mA reached a motor"
    _, rows = h.daemon.telemetry("finger")
    safe = rows["state"] == SafetyState.SAFE
    assert safe.sum() > 100 and (rows["command"][safe] == 250.0).all()


class EveryOther(Burner):
    """Late on every odd step (3 ms of CPU against the finger's 2 ms), quick on every even one."""

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        if tick % 2:
            Burner.step(self, observation, tick, out)
        else:
            out[:] = 300.0


def test_late_steps_that_never_come_twice_in_a_row_hold_without_latching(finger_config: DaemonConfig) -> None:
    sniffer = Sniffer(finger_config, "can0")
    policy = EveryOther(contract_of(finger_config), 0.003)
    h = Lockstep(finger_config, RunOptions(duration_s=1.0, lockstep=True), policies={"finger": policy})
    summary = h.run()
    sniffer.collect()
    assert [to for _, to, _ in transitions(summary, "finger")] == ["ARMING", "RUNNING", "IDLE"]
    assert summary["rigs"]["finger"]["policy_steps"]["late"] > 50
    assert max(max(v) for v in sniffer.torques_ma().values()) <= 300.0 + 1e-3, "no late 900 mA on the wire"
