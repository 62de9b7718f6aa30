"""What a rig plug-in brings to the daemon: its config, signal table, driver, limiter and task metrics.

A rig kind is a folder `firmware_host/rigs/<kind>/` whose package exports `parse(raw, ctx) -> RigSpec`.
The daemon knows only these interfaces, so adding a rig touches no other rig and nothing in `rt/`.
Each tick of the rig runs read → policy → supervise → write, as ros2_control's hardware components do.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from spinal.firmware_host.transports.bus_load import FrameFlow
from spinal.firmware_host.transports.frame_router import FrameRouter


class ConfigError(ValueError):
    """A config file that cannot be run as written; the message names the key."""


class EnvelopeError(ValueError):
    """A policy envelope that would widen the rig's limits or makes no sense."""


@dataclass(frozen=True)
class PolicyConfig:
    """The policy a rig starts on and which signatures it accepts."""

    path: Path | None
    require_signature: bool = False
    trusted_keys: tuple[Path, ...] = ()


@dataclass(frozen=True)
class SerialFlow:
    """Bytes a serial device exchanges each rig tick (requests and replies, plus turnaround)."""

    label: str
    bytes_per_tick: float
    extra_s_per_tick: float = 0.0


@dataclass(frozen=True)
class BusRef:
    """What a rig needs of one bus: its name and the kind it must be."""

    name: str
    kind: str  # "can" or "serial"


class SignalTable:
    """A rig's named signals in preallocated arrays.

    `observed` is filled by the driver and gathered by policies; `requested` is what the policy asks,
    `command` what the limiter lets reach the wire (both per actuated signal); `supervised` holds the
    signals only the limiter sets (brakes, vents).
    """

    def __init__(
        self,
        observed: Sequence[tuple[str, str]],
        actuated: Sequence[tuple[str, str]],
        supervised: Sequence[tuple[str, str]] = (),
    ) -> None:
        self.observed_spec = list(observed)
        self.actuated_spec = list(actuated)
        self.supervised_spec = list(supervised)
        n_obs, n_act, n_sup = len(self.observed_spec), len(self.actuated_spec), len(self.supervised_spec)
        # One little-endian float64 block in telemetry's field order, so a row copies it in one slice.
        self.block = np.zeros(n_obs + 2 * n_act + n_sup, dtype="<f8")
        self.observed = self.block[:n_obs]
        self.requested = self.block[n_obs : n_obs + n_act]
        self.command = self.block[n_obs + n_act : n_obs + 2 * n_act]
        self.supervised = self.block[n_obs + 2 * n_act :]

    def as_meta(self) -> dict[str, list[list[str]]]:
        return {
            "observed": [list(s) for s in self.observed_spec],
            "actuated": [list(s) for s in self.actuated_spec],
            "supervised": [list(s) for s in self.supervised_spec],
        }


class Driver(Protocol):
    """The rig's boards as the loop sees them: decode in `read`, encode in `write`, never raise."""

    arming_steps: int
    # When a disarm goes out: after the tick's command (CAN: the command frames are fire-and-forget), or
    # before it (a half-duplex serial bus, whose tick ends with a read request the devices answer: the
    # release must not land among their replies).
    disarm_after_write: bool

    def read(self, now_ns: int) -> None:
        """Decode what arrived since the last rig tick into the signal table (CAN frames are routed
        to the driver's handlers by the daemon's receive phase; serial drivers drain their port here)."""

    def write(self, command: np.ndarray, supervised: np.ndarray, now_ns: int) -> None:
        """Encode and send this tick's command."""

    def arm_step(self, step: int, now_ns: int) -> None:
        """One step of the arming sequence (0 .. arming_steps − 1), one per rig tick."""

    def safe(self, now_ns: int) -> None:
        """One-shot actions on entering the safe state, beyond writing the safe command."""

    def estop(self, now_ns: int) -> None:
        """Stop every actuator now (sent on every e-stop, however many came before)."""

    def disarm(self, now_ns: int) -> None:
        """Release every actuator (end of run, or disarmed by the control channel)."""

    def counters(self) -> dict[str, Any]:
        """Frames decoded and dropped, for the summary."""


class Limiter(Protocol):
    """The rig's safety rules: what may reach the wire while RUNNING, and the safe command otherwise."""

    def check(self, now_ns: int) -> str | None:
        """The first sensor or plant fault that forbids running, as a cause a person reads."""

    def limit(
        self, requested: np.ndarray, command: np.ndarray, supervised: np.ndarray, now_ns: int
    ) -> str | None:
        """Write the command the request may become; return a cause if the request itself is a fault."""

    def safe_command(self, command: np.ndarray, supervised: np.ndarray) -> None:
        """The rig's own safe command (no policy file changes what "safe" means)."""

    def set_envelope(self, limits: Any, running: bool) -> None:
        """Run under a policy's limits (already checked to lie within the rig's)."""

    def start_running(self, now_ns: int) -> None:
        """Running begins (after arming, or re-arming): reset per-episode rules."""


class TaskMetrics(Protocol):
    """The rig's task outcome, tracked while it runs (the finger's switch travel, the elbow's error)."""

    extras: Sequence[tuple[str, str]]

    def start_running(self, now_ns: int) -> None:
        """Running begins."""

    def record(self, row: np.ndarray) -> None:
        """Write this rig tick's extra telemetry values (one per `extras` entry) into `row`."""

    def summary(self) -> dict[str, Any]:
        """Task metrics for the run summary and the episode API."""

    def status(self) -> dict[str, Any]:
        """A live subset for `spinal status`."""


@dataclass
class RigRuntime:
    """One rig, built: what the daemon runs each rig tick."""

    name: str
    kind: str
    divisor: int
    signals: SignalTable
    driver: Driver
    limiter: Limiter
    metrics: TaskMetrics
    describe_limits: Callable[[Any], dict[str, Any]] = field(default=lambda limits: {})
    # How a person looks at a run: panels of telemetry fields (see spinal.tools.plot), kept in the
    # telemetry header so a plot needs nothing but the file.
    plot: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class BuildContext:
    """What a rig gets to build its runtime: the opened ports by bus name and the CAN router."""

    base_hz: float
    can_ports: Mapping[str, Any]
    serial_ports: Mapping[str, Any]
    router: FrameRouter


class RigSpec(abc.ABC):
    """A parsed, checked rig section: everything known about the rig before anything is opened."""

    name: str
    kind: str
    rate_hz: float
    policy: PolicyConfig

    @abc.abstractmethod
    def signals(self) -> SignalTable:
        """A fresh signal table (its specs are what policies bind to)."""

    @abc.abstractmethod
    def buses(self) -> list[BusRef]:
        """The buses this rig uses."""

    @abc.abstractmethod
    def bus_usage(self, base_hz: float) -> dict[str, list[FrameFlow | SerialFlow]]:
        """Worst-case traffic per bus name, for the load-time bus budget."""

    @abc.abstractmethod
    def rig_limits(self) -> Any:
        """The rig's own limits (what an envelope may narrow)."""

    @abc.abstractmethod
    def envelope_limits(self, envelope: Mapping[str, Any]) -> Any:
        """The limits a policy with this envelope runs under; EnvelopeError if it would widen them."""

    @abc.abstractmethod
    def build(self, ctx: BuildContext) -> RigRuntime:
        """Open the rig on its ports: driver, limiter and metrics sharing one signal table."""

    @property
    def arming_timeout_s(self) -> float:
        """How long arming may wait for every actuator to be ready and every sensor fresh."""
        return 1.0

    def emulator_section(self) -> Mapping[str, Any]:
        """The `[emulator]` settings of this rig (bench wiring and seed; never physical constants)."""
        return getattr(self, "emulator", {})

    def divisor(self, base_hz: float) -> int:
        ratio = base_hz / self.rate_hz
        return round(ratio)


def check_rate(where: str, rate_hz: Any, base_hz: float) -> float:
    """A rig rate that is the base rate over an integer."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float) or not math.isfinite(rate_hz):
        raise ConfigError(f"[{where}] rate_hz = {rate_hz!r}: must be a number of Hz")
    if rate_hz <= 0 or rate_hz > base_hz:
        raise ConfigError(f"[{where}] rate_hz = {rate_hz}: must be in (0, {base_hz}] (the [loop] base_hz)")
    ratio = base_hz / rate_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"[{where}] rate_hz = {rate_hz}: the base rate {base_hz} Hz must be an integer multiple of it"
        )
    return float(rate_hz)
