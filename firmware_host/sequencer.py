"""Arming, re-arming, e-stop, disarm and shutdown of one rig, as one explicit sequence.

Requests (the control channel, a signal, the end of the run) are applied at the rig's tick boundary;
what they need on the wire is queued as one-shot driver actions the write phase runs around the
tick's command. Every e-stop queues an e-stop for the wire, however many came before.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from spinal.firmware_host.daemon_errors import CommandRefused
from spinal.firmware_host.rig import Driver, Limiter
from spinal.firmware_host.supervisor import SafetyState, Supervisor


class Stage(Enum):
    RUN = "run"
    SHUTDOWN = "shutdown"
    DONE = "done"


@dataclass(frozen=True)
class Action:
    """One message for the wire: before this tick's command, or after it (a disarm)."""

    name: str
    fn: Callable[[int], None]
    after_write: bool = False


class Sequencer:
    """The lifecycle of one rig around its supervisor."""

    def __init__(
        self,
        driver: Driver,
        limiter: Limiter,
        supervisor: Supervisor,
        *,
        warmup_ticks: int,
        arming_timeout_ns: int,
        hold_ticks: int,
        on_running: Callable[[int, int], None],
    ) -> None:
        self.driver = driver
        self.limiter = limiter
        self.supervisor = supervisor
        self.warmup_ticks = warmup_ticks
        self.arming_timeout_ns = arming_timeout_ns
        self.hold_ticks = hold_ticks
        self.on_running = on_running
        # A half-duplex serial driver sends its release before the tick's read request, not into its
        # replies; CAN drivers release after the tick's command (the default).
        self.disarm_after_write = bool(getattr(driver, "disarm_after_write", True))
        self.stage = Stage.RUN
        self.want_armed = True
        self.actions: list[Action] = []
        self.arm_step = 0
        self.arm_started_ns = 0
        self.shutdown_tick = -1
        self.arming_timeouts = 0
        self._last_state = supervisor.state

    # -- requests -------------------------------------------------------------------------------

    def estop(self, cause: str, tick: int, now_ns: int) -> None:
        """Latch ESTOP and send the rig's e-stop now, every time one is asked for."""
        self.supervisor.estop(cause, tick, now_ns)
        self.actions.append(Action("estop", self.driver.estop))

    def disarm(self, cause: str, tick: int, now_ns: int) -> None:
        """Back to IDLE (also acknowledges an e-stop) and release the actuators; stays disarmed."""
        self.want_armed = False
        self.supervisor.transition(SafetyState.IDLE, cause, tick, now_ns)
        self.actions.append(Action("disarm", self.driver.disarm, after_write=self.disarm_after_write))

    def arm(self, cause: str, tick: int, now_ns: int) -> str:
        """Arm (again) from IDLE or SAFE; an e-stop must be acknowledged by a disarm first."""
        sup = self.supervisor
        if sup.state == SafetyState.ESTOP:
            raise CommandRefused("e-stop is latched: disarm first to acknowledge it, then arm")
        if self.stage is not Stage.RUN:
            raise CommandRefused("the daemon is shutting down")
        self.want_armed = True
        if sup.state in (SafetyState.IDLE, SafetyState.SAFE):
            self._start_arming(cause, tick, now_ns)
        return sup.state.name

    def shutdown(self, cause: str, tick: int, now_ns: int) -> None:
        """Hold the safe command for the hold time, then disarm (an e-stop stays latched to the end)."""
        if self.stage is not Stage.RUN:
            return
        self.stage = Stage.SHUTDOWN
        self.shutdown_tick = tick
        if self.supervisor.state != SafetyState.ESTOP:
            self.supervisor.transition(SafetyState.IDLE, cause, tick, now_ns)
        self.supervisor.shut_down = True  # on the safe command to the end: nothing latches SAFE now

    # -- each rig tick --------------------------------------------------------------------------

    def _start_arming(self, cause: str, tick: int, now_ns: int) -> None:
        if self.supervisor.transition(SafetyState.ARMING, cause, tick, now_ns):
            self.arm_step = 0
            self.arm_started_ns = now_ns

    def step(self, tick: int, now_ns: int) -> None:
        """Advance arming and shutdown; runs before the limiter each rig tick."""
        sup = self.supervisor
        if (
            self.stage is Stage.RUN
            and sup.state == SafetyState.IDLE
            and self.want_armed
            and tick >= self.warmup_ticks
        ):
            self._start_arming("daemon start" if not sup.transitions else "re-armed", tick, now_ns)
        if sup.state == SafetyState.ARMING:
            self._arming(tick, now_ns)
        if self.stage is Stage.SHUTDOWN and tick - self.shutdown_tick >= self.hold_ticks:
            self.actions.append(Action("disarm", self.driver.disarm, after_write=self.disarm_after_write))
            self.stage = Stage.DONE

    def _arming(self, tick: int, now_ns: int) -> None:
        if self.arm_step < self.driver.arming_steps:
            step = self.arm_step
            self.actions.append(
                Action(f"arm step {step}", lambda now, step=step: self.driver.arm_step(step, now))
            )
            self.arm_step += 1
            return
        problem = self.limiter.check(now_ns)
        if problem is None:
            self.supervisor.transition(
                SafetyState.RUNNING, "armed: every actuator ready, sensors fresh", tick, now_ns
            )
            self.limiter.start_running(now_ns)
            self.on_running(tick, now_ns)
        elif now_ns - self.arm_started_ns > self.arming_timeout_ns:
            self.arming_timeouts += 1
            self.supervisor.fault(f"arming timed out: {problem}", tick, now_ns)

    def after_supervise(self) -> None:
        """On entering SAFE, the driver's one-shot safe actions go out with this tick's command."""
        state = self.supervisor.state
        if state != self._last_state:
            if state == SafetyState.SAFE:
                self.actions.append(Action("safe", self.driver.safe))
            self._last_state = state

    def flush_before(self, now_ns: int) -> None:
        if self.actions:
            for a in [a for a in self.actions if not a.after_write]:
                a.fn(now_ns)
            self.actions = [a for a in self.actions if a.after_write]

    def flush_after(self, now_ns: int) -> None:
        if self.actions:
            for a in self.actions:
                a.fn(now_ns)
            self.actions = []

    @property
    def done(self) -> bool:
        return self.stage is Stage.DONE and not self.actions
