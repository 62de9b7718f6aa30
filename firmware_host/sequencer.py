"""Arming, re-arming, e-stop, disarm and shutdown of one rig: the lifecycle table's events and actions.

Requests (the control channel, a signal, the end of the run) are applied at the rig's tick boundary;
each tick the sequencer fires the events the tick brings (the warm-up's end, an arm step due, ready,
an arming timeout, the end of the shutdown hold). What a row needs on the wire is queued as one-shot
driver actions the write phase runs around the tick's command. Every e-stop queues an e-stop for the
wire, however many came before.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from spinal.firmware_host.daemon_errors import CommandRefused
from spinal.firmware_host.lifecycle import Do, Event, Stage, State
from spinal.firmware_host.rig import Driver, Limiter
from spinal.firmware_host.supervisor import Supervisor

_IDLE, _ARMING, _SHUTDOWN, _DONE = State.IDLE, State.ARMING, Stage.SHUTDOWN, Stage.DONE
_SUPERVISED = Event.SUPERVISED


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
        self.disarm_after_write = driver.disarm_after_write
        self.actions: list[Action] = []
        self.arm_step = 0
        self.arm_started_ns = 0
        self.shutdown_tick = -1
        self.arming_timeouts = 0
        self._tick = 0  # the tick `step` last ran (the supervise phase's, for `after_supervise`)
        self._now_ns = 0
        self._do: dict[Do, Callable[[int, int], None]] = {
            Do.BEGIN_ARMING: self._begin_arming,
            Do.SEND_ARM_STEP: self._send_arm_step,
            Do.START_RUNNING: self._start_running,
            Do.COUNT_TIMEOUT: self._count_timeout,
            Do.SEND_SAFE: lambda tick, now: self.actions.append(Action("safe", driver.safe)),
            Do.SEND_ESTOP: lambda tick, now: self.actions.append(Action("estop", driver.estop)),
            Do.SEND_DISARM: lambda tick, now: self.actions.append(
                Action("disarm", driver.disarm, after_write=self.disarm_after_write)
            ),
            Do.BEGIN_HOLD: self._begin_hold,
            Do.LOG_UNLATCHED: lambda tick, now: None,  # the supervisor's own
            Do.REFUSE_ESTOP: _refuse("e-stop is latched: disarm first to acknowledge it, then arm"),
            Do.REFUSE_SHUTDOWN: _refuse("the daemon is shutting down"),
        }
        missing = set(Do) - set(self._do)
        if missing:
            raise ValueError(f"no sequencer action for {sorted(d.name for d in missing)}")

    def fire(self, event: Event, cause: str, tick: int, now_ns: int) -> None:
        """Move the supervisor by the table's row for this event and do the row's actions."""
        row = self.supervisor.fire(event, cause, tick, now_ns)
        if row is not None:
            for do in row.actions:
                self._do[do](tick, now_ns)

    # -- requests -------------------------------------------------------------------------------

    def estop(self, cause: str, tick: int, now_ns: int) -> None:
        """Latch ESTOP and send the rig's e-stop now, every time one is asked for."""
        self.fire(Event.ESTOP, cause, tick, now_ns)

    def disarm(self, cause: str, tick: int, now_ns: int) -> None:
        """Back to IDLE (also acknowledges an e-stop) and release the actuators; stays disarmed."""
        self.fire(Event.DISARM, cause, tick, now_ns)

    def arm(self, cause: str, tick: int, now_ns: int) -> str:
        """Arm (again) from IDLE or SAFE; an e-stop must be acknowledged by a disarm first."""
        self.fire(Event.ARM, cause, tick, now_ns)
        return self.supervisor.state.name

    def shutdown(self, cause: str, tick: int, now_ns: int) -> None:
        """Hold the safe command for the hold time, then disarm (an e-stop stays latched to the end)."""
        self.fire(Event.SHUTDOWN, cause, tick, now_ns)

    # -- each rig tick --------------------------------------------------------------------------

    def step(self, tick: int, now_ns: int) -> None:
        """Fire what this tick brings (arming, the hold's end); runs before the limiter each rig tick."""
        self._tick, self._now_ns = tick, now_ns
        sup = self.supervisor
        if sup.life is _IDLE and tick >= self.warmup_ticks:
            self.fire(Event.WARMED_UP, "daemon start" if not sup.transitions else "re-armed", tick, now_ns)
        if sup.life is _ARMING:
            if self.arm_step < self.driver.arming_steps:
                self.fire(Event.ARM_STEP, f"arm step {self.arm_step}", tick, now_ns)
            else:
                problem = self.limiter.check(now_ns)
                if problem is None:
                    self.fire(Event.READY, "armed: every actuator ready, sensors fresh", tick, now_ns)
                elif now_ns - self.arm_started_ns > self.arming_timeout_ns:
                    self.fire(Event.ARMING_TIMEOUT, f"arming timed out: {problem}", tick, now_ns)
        if sup.life.stage is _SHUTDOWN and tick - self.shutdown_tick >= self.hold_ticks:
            self.fire(Event.HELD, "the shutdown hold is over", tick, now_ns)

    def after_supervise(self) -> None:
        """The supervise phase is over: on entering SAFE, the driver's one-shot safe actions go out with
        this tick's command."""
        self.fire(_SUPERVISED, "supervised", self._tick, self._now_ns)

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
        return self.supervisor.life.stage is _DONE and not self.actions

    # -- the table's actions ----------------------------------------------------------------------

    def _begin_arming(self, tick: int, now_ns: int) -> None:
        self.arm_step = 0
        self.arm_started_ns = now_ns

    def _send_arm_step(self, tick: int, now_ns: int) -> None:
        step = self.arm_step
        self.actions.append(Action(f"arm step {step}", lambda now: self.driver.arm_step(step, now)))
        self.arm_step += 1

    def _start_running(self, tick: int, now_ns: int) -> None:
        self.limiter.start_running(now_ns)
        self.on_running(tick, now_ns)

    def _count_timeout(self, tick: int, now_ns: int) -> None:
        self.arming_timeouts += 1

    def _begin_hold(self, tick: int, now_ns: int) -> None:
        self.shutdown_tick = tick


def _refuse(message: str) -> Callable[[int, int], None]:
    def refuse(tick: int, now_ns: int) -> None:
        raise CommandRefused(message)

    return refuse
