"""What the control channel needs of a running daemon, so the control package never imports the daemon."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.policy_loader import LoadedPolicy
from spinal.firmware_host.policy_store import PolicyStore


class DaemonHandle(Protocol):
    """A daemon whose loop takes commands at tick boundaries (`spinal.firmware_host.daemon.Daemon` is
    one). `rig` is a rig's name; None means every rig (arm, disarm) or the only one."""

    config: DaemonConfig
    store: PolicyStore | None

    @property
    def finished(self) -> bool: ...

    def post(self, fn: Callable[[int, int], Any], timeout_s: float = 2.0) -> Any: ...

    def activate(self, loaded: LoadedPolicy) -> int: ...

    def set_shadow(self, loaded: LoadedPolicy | None, rig: str | None = None) -> int: ...

    def arm(self, rig: str | None = None) -> str: ...

    def disarm(self, rig: str | None = None) -> str: ...

    def request_estop(self, cause: str) -> None: ...

    def control_lost(self, cause: str) -> None: ...

    def status(self) -> dict[str, Any]: ...

    def safety_state(self) -> str: ...

    def latest_telemetry(self, rig: str | None = None) -> dict[str, Any]: ...
