"""A policy's step with a deadline, so that no policy can hold the loop.

Each rig's policies get a share of the base tick (`step_budget_ns`: the policies of one tick, active
and shadow on every rig, together at most `POLICY_TICK_SHARE` of it). An executor that releases the
GIL while it computes (onnxruntime does, for the whole run) steps on a thread of its own: the loop
hands it the observation and waits for it at most the budget, then goes on with the tick either way,
and tells the executor to abandon the step (onnxruntime's `RunOptions.terminate`, honoured between
nodes). The thread runs SCHED_FIFO one below the loop while a step is due, and as an ordinary thread
once the loop has given up on it: what is left of an overrunning step shares a core fairly, so it can
neither delay the loop nor keep an ordinary thread that holds the GIL off its core.

A pure-Python executor holds the GIL the loop needs, so a thread beside the loop could not run beside
it: it steps inline, its CPU time measured. Either way a step that took more than the budget — wall
time on the real-time clock, the thread's CPU time on the simulated one, where the simulated time does
not move during a call and a seed's telemetry must not depend on how busy the machine is — is *late*:
its actions are not used, and the rig decides what that means (`rig_run`).
"""

from __future__ import annotations

import _thread
import contextlib
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from spinal.policies.base import Policy
from spinal.rt.process import below_the_loop

# Every policy of one base tick (each rig's active and shadow) together within this share of it.
POLICY_TICK_SHARE = 0.8
# On the simulated clock a threaded step is waited for this long (wall time) before it is given up
# as stuck: a healthy step never takes it, however loaded the machine, so lockstep stays reproducible.
LOCKSTEP_STUCK_S = 1.0
THREAD_STACK_BYTES = 1024 * 1024  # mlockall locks every thread's stack: small, but room for the executor

OK, LATE = 0, 1


def step_budget_ns(base_hz: float, rigs: int) -> int:
    """One policy's share of the base tick when `rigs` rigs share the loop (each an active and a shadow)."""
    return round(POLICY_TICK_SHARE / (2 * max(rigs, 1)) * 1e9 / base_hz)


@dataclass(frozen=True)
class StepTiming:
    """How a rig's policies are timed: the budget, the clock's kind, and the loop's SCHED_FIFO priority
    and CPUs. A policy thread runs one priority below the loop, on the loop's CPUs where they are set, so
    the loop preempts a step the moment it wakes and the step preempts no other thread of the process
    elsewhere (one preempted while holding the GIL would keep the loop waiting for it)."""

    budget_ns: int
    lockstep: bool = False
    loop_priority: int | None = None
    loop_cpus: tuple[int, ...] | None = None


class PolicyCall:
    """One executor's steps on preallocated buffers: `obs` in, `act` out, each step OK or LATE."""

    def __init__(self, policy: Policy, n_obs: int, n_act: int, timing: StepTiming, name: str) -> None:
        self.policy = policy
        self.obs = np.zeros(n_obs)
        self.act = np.zeros(n_act)
        self.timing = timing
        self.budget_ns = timing.budget_ns
        self.threaded = bool(getattr(policy, "releases_gil", False))
        self.busy = False  # a threaded step given up at its deadline has not returned yet
        self.last_ns = 0  # the last step's time (CPU, or wall when it was given up)
        self.steps = 0
        self.late = 0
        self.late_in_a_row = 0  # late steps in a row that were late by their own work (or stuck)
        self._wait_s = (
            max(timing.budget_ns / 1e9, LOCKSTEP_STUCK_S) if timing.lockstep else timing.budget_ns / 1e9
        )
        self._closed = False
        if not self.threaded:
            return
        self._tick = 0
        self._begun = False
        self._counted = False
        self._deadline_ns = 0
        self._tid = 0
        self._fifo: os.sched_param | None = None  # the thread's SCHED_FIFO priority, where granted
        self._demoted = False
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._cpu_ns = 0
        self._go = _thread.allocate_lock()
        self._done = _thread.allocate_lock()
        self._go.acquire()
        self._done.acquire()
        previous = threading.stack_size(THREAD_STACK_BYTES)
        try:
            self._thread = threading.Thread(target=self._work, name=f"policy-{name}", daemon=True)
            self._thread.start()
        finally:
            threading.stack_size(previous)
        self._started.wait()

    # -- the loop's side --------------------------------------------------------------------------

    def run(self, tick: int) -> int:
        """Step on `obs` into `act`: OK, or LATE (`act` must not be used). A step that raised re-raises
        here, on the loop thread."""
        if self.busy:  # the caller polls first; a step still running is never handed another
            return LATE
        self.steps += 1
        if not self.threaded:
            t0 = time.thread_time_ns()
            self.policy.step(self.obs, tick, self.act)
            self.last_ns = time.thread_time_ns() - t0
            return self._judge()
        if self._demoted:
            self._set_priority(self._fifo)
        t0 = time.perf_counter_ns()
        self._tick = tick
        self._begun = False
        self._deadline_ns = t0 + self.budget_ns
        self._go.release()
        if not self._done.acquire(True, self._wait_s):
            self.busy = True
            self.last_ns = time.perf_counter_ns() - t0
            self.late += 1
            # A step that had begun counts at once; one not yet begun (the thread was kept from its core)
            # is left to run, and counts once it has returned, if its own CPU time was over (`poll`).
            self._counted = self._begun
            if self._counted:
                self.late_in_a_row += 1
                abort = getattr(self.policy, "abort_step", None)
                if abort is not None:
                    abort()
                if self._fifo is not None:  # what is left of the step preempts no one
                    self._set_priority(None)
            return LATE
        self.last_ns = self._cpu_ns
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        return self._judge()

    def poll(self) -> bool:
        """Whether a step given up at its deadline is still running. Once it has returned it is dropped,
        and judged on its own CPU time: late by the clock but not by its own work (its thread kept from
        its core), it no longer counts; begun late but over its budget, it does."""
        if self.busy and self._done.acquire(False):
            self.busy = False
            self._error = None
            clear = getattr(self.policy, "clear_abort", None)
            if clear is not None:
                clear()
            over = self._cpu_ns > self.budget_ns
            if self._counted and not over:
                self.late_in_a_row -= 1
            elif over and not self._counted:
                self.late_in_a_row += 1
        return self.busy

    @property
    def running(self) -> bool:
        """Whether its thread is still alive (a closed call's ends once its last step returns)."""
        return self.threaded and self._thread.is_alive()

    def close(self, wait_s: float = 0.0) -> None:
        """End the thread; a step still running ends it when it returns, waited for up to `wait_s` (at
        the end of a run: a process must not exit under a step running in onnxruntime)."""
        if self._closed:
            if wait_s and self.threaded:
                self._thread.join(wait_s)
            return
        self._closed = True
        if self.threaded:
            if self.busy:
                abort = getattr(self.policy, "abort_step", None)
                if abort is not None:
                    abort()
            with contextlib.suppress(RuntimeError):  # unlocked: a step handed over is pending, and the
                self._go.release()  # thread sees `_closed` before and after it
            if wait_s:
                self._thread.join(wait_s)

    def _set_priority(self, fifo: os.sched_param | None) -> None:
        """The policy thread back to its SCHED_FIFO priority, or (None) down to an ordinary thread: a
        step given up at its deadline must not preempt an ordinary thread holding the GIL the loop needs."""
        policy, param = (os.SCHED_FIFO, fifo) if fifo is not None else (os.SCHED_OTHER, os.sched_param(0))
        with contextlib.suppress(OSError):  # the thread has ended
            os.sched_setscheduler(self._tid, policy, param)
        self._demoted = fifo is None

    def _judge(self) -> int:
        if self.last_ns > self.budget_ns:
            self.late += 1
            self.late_in_a_row += 1
            return LATE
        self.late_in_a_row = 0
        return OK

    # -- the policy's thread ----------------------------------------------------------------------

    def _work(self) -> None:
        self._tid = threading.get_native_id()
        if not self.timing.lockstep:
            below_the_loop(self.timing.loop_priority)
            if os.sched_getscheduler(0) == os.SCHED_FIFO:
                self._fifo = os.sched_getparam(0)
            if self.timing.loop_cpus:
                with contextlib.suppress(OSError, ValueError):  # refused as the loop's own would be
                    os.sched_setaffinity(0, self.timing.loop_cpus)
        self._started.set()
        while True:
            self._go.acquire()
            if self._closed:
                return
            if self._fifo is not None and time.perf_counter_ns() > self._deadline_ns:
                self._set_priority(None)  # begun after its deadline: it runs as the loop left it, ordinary
            t0 = time.thread_time_ns()
            self._begun = True
            try:
                self.policy.step(self.obs, self._tick, self.act)
            except BaseException as exc:  # handed to the loop thread, which latches SAFE on it
                self._error = exc
            self._cpu_ns = time.thread_time_ns() - t0
            self._done.release()
            if self._closed:
                return
