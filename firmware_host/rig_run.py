"""One rig in the loop: its policy slot, supervisor, sequencer and telemetry, run read → policy →
supervise → write on every rig tick (a divisor of the base tick).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spinal.firmware_host.policy_loader import LoadedPolicy
from spinal.firmware_host.policy_runner import LATE, PolicyCall, StepTiming, step_budget_ns
from spinal.firmware_host.rig import Limiter, RigRuntime, RigSpec, SignalTable
from spinal.firmware_host.sequencer import Sequencer
from spinal.firmware_host.shadow import ShadowRun
from spinal.firmware_host.supervisor import RUNNING, SafetyState, Supervisor
from spinal.rt.scheduler import TickInfo
from spinal.rt.telemetry import TelemetryRing

log = logging.getLogger(__name__)

# A policy step late this many times in a row latches SAFE (the first late step holds the last request).
MAX_LATE_STEPS = 2
STEP_END_WAIT_S = 5.0  # at the end of a run, for a step still running in onnxruntime to end


@dataclass
class PolicySlot:
    """The running policy with its preallocated buffers (its call's), the rig tick its episode began,
    and how its steps are timed (built off the loop: a threaded executor's thread starts here)."""

    loaded: LoadedPolicy
    since_tick: int
    timing: StepTiming | None = None
    call: PolicyCall = field(init=False)
    obs: np.ndarray = field(init=False)
    act: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        b = self.loaded.binding
        timing = self.timing or StepTiming(self.loaded.budget_ns)
        self.call = PolicyCall(
            self.loaded.policy, len(b.observation_index), len(b.action_index), timing, self.loaded.rig
        )
        self.obs, self.act = self.call.obs, self.call.act


def _run_of(index: np.ndarray) -> slice | None:
    """`index` as a slice where it names consecutive signals (a view copies in a fifth of a take)."""
    if len(index) and (np.diff(index) == 1).all():
        return slice(int(index[0]), int(index[-1]) + 1)
    return None


def telemetry_dtype(rt: RigRuntime) -> np.dtype:
    """One row per rig tick: loop timing, safety state, every signal, and the rig's task extras."""
    s = rt.signals
    fields: list[tuple[Any, ...]] = [
        ("tick", "<u8"),
        ("t_ns", "<i8"),
        ("lateness_ns", "<i8"),
        ("exec_ns", "<i8"),
        ("state", "u1"),
        ("missed", "u1"),
        ("policy_seq", "<u4"),
        ("observed", "<f8", (len(s.observed_spec),)),
        ("requested", "<f8", (len(s.actuated_spec),)),
        ("command", "<f8", (len(s.actuated_spec),)),
    ]
    if s.supervised_spec:
        fields.append(("supervised", "<f8", (len(s.supervised_spec),)))
    for name, unit in rt.metrics.extras:
        fields.append((name, "<i8" if unit == "ns" else "<f8"))
    return np.dtype(fields)


def apply_limits(sup: Supervisor, limiter: Limiter, s: SignalTable, tick: int, now: int) -> None:
    """The supervisor's last word on this tick's command: the limited request while RUNNING (a fault
    latches SAFE on the spot), the rig's own safe command in every other state."""
    if sup.state_int == RUNNING:
        cause = limiter.check(now)
        if cause is None:
            cause = limiter.limit(s.requested, s.command, s.supervised, now)
        if cause is not None:
            sup.fault(cause, tick, now)
    if sup.state_int != RUNNING:
        limiter.safe_command(s.command, s.supervised)


class RigRun:
    """A rig, its policy and its supervisor on the daemon's loop."""

    def __init__(
        self,
        spec: RigSpec,
        runtime: RigRuntime,
        loaded: LoadedPolicy,
        *,
        base_hz: float,
        warmup_s: float,
        hold_safe_s: float,
        telemetry_path: Path | None,
        telemetry_capacity: int,
        lockstep: bool,
        header: dict[str, Any],
        rigs_in_loop: int = 1,
        loop_priority: int | None = None,
        loop_cpus: tuple[int, ...] | None = None,
    ) -> None:
        self.spec = spec
        self.rt = runtime
        self.name = runtime.name
        self.divisor = runtime.divisor
        self.signals = runtime.signals
        self.supervisor = Supervisor(runtime.name)
        rig_hz = base_hz / runtime.divisor
        self.sequencer = Sequencer(
            runtime.driver,
            runtime.limiter,
            self.supervisor,
            warmup_ticks=round(warmup_s * rig_hz),
            arming_timeout_ns=round(spec.arming_timeout_s * 1e9),
            hold_ticks=max(1, round(hold_safe_s * rig_hz)),
            on_running=self._on_running,
        )
        self.timing = StepTiming(step_budget_ns(base_hz, rigs_in_loop), lockstep, loop_priority, loop_cpus)
        self.late_steps = 0
        self.retired: list[PolicyCall] = []  # closed calls whose thread may still run a step
        self.active = PolicySlot(loaded, since_tick=0, timing=self.timing)
        self._bind_views()
        self.limits = loaded.limits
        runtime.limiter.set_envelope(loaded.limits, running=False)
        self.shadow: ShadowRun | None = None
        self.policy_seq = 0
        self.activations: list[dict[str, Any]] = [{"tick": 0, **loaded.describe()}]
        self.rig_tick = 0
        self.now_ns = 0
        self.ran_this_tick = False
        runtime.limiter.safe_command(self.signals.command, self.signals.supervised)
        self.signals.requested[:] = self.signals.command
        self.ring = TelemetryRing(
            telemetry_dtype(runtime),
            telemetry_capacity,
            telemetry_path,
            header,
            overflow="flush" if lockstep else "drop",
        )
        self._columns = self.ring.columns
        self._row = self.ring.row_struct(
            ["tick", "t_ns", "lateness_ns", "exec_ns", "state", "missed", "policy_seq"]
        )
        self._row_size = self.ring.dtype.itemsize
        # The signals follow those fields in the row, in the signal table's block order.
        signal_fields = ["observed", "requested", "command"] + (
            ["supervised"] if self.signals.supervised_spec else []
        )
        fields = self.ring.dtype.fields or {}
        start = fields["observed"][1]
        offsets, at = [], start
        for f in signal_fields:
            offsets.append(at)
            at += fields[f][0].itemsize
        if [fields[f][1] for f in signal_fields] != offsets or at - start != self.signals.block.nbytes:
            raise ValueError("the telemetry row's signal fields are not laid out as the signal table's block")
        self._block_at = (start, start + self.signals.block.nbytes)
        self._block = memoryview(self.signals.block.view(np.uint8))

    # -- the rig tick ---------------------------------------------------------------------------

    def tick(self, tick: int, now_ns: int) -> None:
        """read → policy → supervise → write in one call (the phases, untimed)."""
        self.read(tick, now_ns)
        self.policy()
        self.supervise()
        self.write()

    def read(self, tick: int, now_ns: int) -> None:
        self.rig_tick = tick // self.divisor
        self.now_ns = now_ns
        self.ran_this_tick = True
        self.rt.driver.read(now_ns)

    def policy(self) -> None:
        if self.supervisor.state_int != RUNNING:
            return
        slot = self.active
        call = slot.call
        if call.busy and call.poll():
            self.supervisor.fault(
                f"policy step still running at the next rig tick: over its {call.budget_ns / 1e6:.3g} ms "
                "budget",
                self.rig_tick,
                self.now_ns,
            )
            return
        b = slot.loaded.binding
        rel = self.rig_tick - slot.since_tick
        if rel % b.divisor:
            return
        signals = self.signals
        if self._obs_view is not None:
            slot.obs[:] = self._obs_view
        else:  # mode="clip" skips the bounds check (indices were checked at bind time)
            np.take(signals.observed, b.observation_index, out=slot.obs, mode="clip")
        try:
            late = call.run(rel // b.divisor) == LATE
        except Exception as exc:  # a policy bug must end in the safe state, never in a dead loop
            self.supervisor.fault(f"policy raised {type(exc).__name__}: {exc}", self.rig_tick, self.now_ns)
            return
        if late:  # its actions are not used: the last request holds, as between a slow policy's steps
            self.late_steps += 1
            if call.late_in_a_row >= MAX_LATE_STEPS:
                self.supervisor.fault(
                    f"policy step over its {call.budget_ns / 1e6:.3g} ms budget {call.late_in_a_row} times "
                    f"in a row (the last took {call.last_ns / 1e6:.3g} ms)",
                    self.rig_tick,
                    self.now_ns,
                )
            return
        if self._act_view is not None:
            self._act_view[:] = slot.act
        else:
            signals.requested[b.action_index] = slot.act
        shadow = self.shadow
        if shadow is not None and not (self.rig_tick - shadow.since_tick) % shadow.divisor:
            try:
                shadow.step(
                    signals.observed, (self.rig_tick - shadow.since_tick) // shadow.divisor, signals.requested
                )
            except Exception as exc:  # a broken or late candidate is dropped, the active policy carries on
                log.error(
                    "%s: shadow policy raised %s: %s; shadow stopped", self.name, type(exc).__name__, exc
                )
                self._retire(shadow.call)
                self.shadow = None

    def supervise(self) -> None:
        tick, now = self.rig_tick, self.now_ns
        self.sequencer.step(tick, now)
        apply_limits(self.supervisor, self.rt.limiter, self.signals, tick, now)
        self.sequencer.after_supervise()

    def write(self) -> None:
        seq = self.sequencer
        now = self.now_ns
        seq.flush_before(now)
        s = self.signals
        try:
            self.rt.driver.write(s.command, s.supervised, now)
        except ValueError as exc:  # only a value the wire cannot carry fails to encode: fail safe
            self.supervisor.fault(f"command refused by the encoder: {exc}", self.rig_tick, now)
            self.rt.limiter.safe_command(s.command, s.supervised)
            self.rt.driver.write(s.command, s.supervised, now)
        seq.flush_after(now)

    def record(self, info: TickInfo) -> None:
        """One telemetry row: the loop's fields with one struct call, the signals as one byte copy of
        the signal table's block, then the rig's task extras (a column store per field costs ~10 µs)."""
        self.ran_this_tick = False
        i = self.ring.claim()
        at = i * self._row_size
        raw = self.ring.raw
        self._row.pack_into(
            raw,
            at,
            self.rig_tick,
            info.deadline_ns,
            info.lateness_ns,
            info.exec_ns,
            self.supervisor.state_int,
            info.missed,
            self.policy_seq,
        )
        start, end = self._block_at
        raw[at + start : at + end] = self._block
        self.rt.metrics.record(self._columns, i, self.now_ns)
        self.ring.commit()

    # -- policy and safety changes (on the loop thread, at a tick boundary) ----------------------

    def _on_running(self, tick: int, now_ns: int) -> None:
        self.rt.metrics.start_running(now_ns)
        self.restart_policy(tick)

    def restart_policy(self, tick: int) -> None:
        """Start the active (and shadow) policy's episode at this rig tick (a step still running past
        its deadline keeps the policy: the next rig tick faults on it)."""
        self.active.since_tick = tick
        self.active.call.late_in_a_row = 0
        if not self.active.call.poll():
            self.active.loaded.policy.reset()
        self.signals.requested[:] = self.signals.command
        if self.shadow is not None:
            self.shadow.since_tick = tick
            self.shadow.loaded.policy.reset()

    def _bind_views(self) -> None:
        """Views of the signals the active policy reads and writes, where each is one run of them."""
        b = self.active.loaded.binding
        obs, act = _run_of(b.observation_index), _run_of(b.action_index)
        self._obs_view = self.signals.observed[obs] if obs is not None else None
        self._act_view = self.signals.requested[act] if act is not None else None

    def new_slot(self, loaded: LoadedPolicy) -> PolicySlot:
        """A slot for `loaded`, timed as this rig's policies are (off the loop: it may start a thread)."""
        return PolicySlot(loaded, since_tick=0, timing=self.timing)

    def swap(self, slot: PolicySlot, record: dict[str, Any]) -> None:
        self._retire(self.active.call)
        self.active = slot
        self._bind_views()
        self.limits = slot.loaded.limits
        self.rt.limiter.set_envelope(slot.loaded.limits, running=self.supervisor.state == SafetyState.RUNNING)
        self.policy_seq += 1
        self.activations.append({"tick": self.rig_tick, **record})
        self.restart_policy(self.rig_tick)

    def set_shadow(self, run: ShadowRun | None) -> None:
        if run is not None:
            run.since_tick = self.active.since_tick
        if self.shadow is not None:
            self._retire(self.shadow.call)
        self.shadow = run

    def _retire(self, call: PolicyCall) -> None:
        """Close a call (never waiting: this is the loop thread) and keep it until its thread ends."""
        call.close()
        self.retired = [c for c in self.retired if c.running]
        if call.running:
            self.retired.append(call)

    def close(self) -> None:
        """End the policies' threads (the run is over), waiting a bounded time for a step still running."""
        calls = [*self.retired, self.active.call, *([self.shadow.call] if self.shadow is not None else [])]
        for call in calls:
            call.close(wait_s=STEP_END_WAIT_S)

    # -- reports --------------------------------------------------------------------------------

    def status(self, t0_ns: int) -> dict[str, Any]:
        return {
            "kind": self.rt.kind,
            "state": self.supervisor.state.name,
            "tick": self.rig_tick,
            "active": {**self.active.loaded.describe(), "since_tick": self.active.since_tick},
            "shadow": self.shadow.report() if self.shadow is not None else None,
            # Only the last ten are built: the list grows over a long run, and status is asked often.
            "transitions": [t.as_dict(t0_ns) for t in self.supervisor.transitions[-10:]],
            "task": self.rt.metrics.status(),
        }

    def summary(self, t0_ns: int) -> dict[str, Any]:
        return {
            "kind": self.rt.kind,
            "rate_hz": self.spec.rate_hz,
            "final_state": self.supervisor.state.name,
            "safety_transitions": self.supervisor.summary(t0_ns),
            "faults_after_shutdown": [f.as_dict(t0_ns) for f in self.supervisor.after_shutdown],
            "arming_timeouts": self.sequencer.arming_timeouts,
            "policy": self.active.loaded.describe(),
            "policy_steps": {
                "budget_ms": round(self.timing.budget_ns / 1e6, 3),
                "late": self.late_steps,
            },
            "limits": self.rt.describe_limits(self.limits),
            "activations": self.activations,
            "shadow": self.shadow.report() if self.shadow is not None else None,
            "task": self.rt.metrics.summary(),
            "frames": self.rt.driver.counters(),
            "telemetry": {
                "path": str(self.ring.path) if self.ring.path else None,
                "rows": self.ring.rows_written,
                "dropped": self.ring.dropped,
                "not_written": self.ring.rows_not_written,  # after a write failed (disk full)
                "error": self.ring.failure.error if self.ring.failure else None,
            },
        }
