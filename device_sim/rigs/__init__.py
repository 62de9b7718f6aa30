"""The emulator's side of the rig registry: each rig's plug-in names its `build_emulator` and bench.

A rig's `build_emulator(spec, endpoints, seed) -> Emulator` builds the bench for
one rig: `advance_to(t_ns)` steps its physics and boards, `fault(request)` injects a fault,
`reset()` puts the bench back home with its boards rebooted, `close()` lets go of its buses.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from spinal.firmware_host.rig import RigSpec


class Emulator(Protocol):
    """One rig's emulated bench."""

    def advance_to(self, t_ns: int) -> None:
        """Consume what arrived, integrate the physics up to `t_ns`, publish what is due."""

    def fault(self, request: dict[str, Any]) -> str:
        """Apply a fault request; returns what it was applied to (raises FaultError if refused)."""

    def reset(self) -> None:
        """Back to the start: plant home, boards rebooted, time at zero."""

    def close(self) -> None:
        """Release the buses."""


@dataclass(frozen=True)
class Endpoints:
    """How an emulator reaches its buses, by the config's bus names: a python-can bus for a CAN bus,
    a serial endpoint (`read() -> bytes`, `write(bytes)`) for a serial one."""

    can: Callable[[str], Any]
    serial: Callable[[str], Any]


def _emulator_of(kind: str) -> Any:
    """The emulator part of a rig's plug-in; a rig without one is refused with those that have one."""
    from spinal.firmware_host.rig import ConfigError
    from spinal.firmware_host.rigs import plugin, plugins

    try:
        found = plugin(kind)
    except ConfigError:
        found = None
    if found is None or found.emulator is None or found.bench is None:
        emulated = sorted(name for p in plugins() if p.emulator is not None for name in p.names)
        raise ValueError(f"no emulator for rig kind {kind!r}; emulated rigs: {emulated}")
    return found


def bench_config(kind: str, overrides: Sequence[str] | None = None) -> Any:
    """The emulated bench's own default wiring for a rig kind or alias (its plug-in's bench TOML), with
    `--set` overrides."""
    from spinal.firmware_host.config import load_config

    return load_config(_emulator_of(kind).bench.load(), overrides)


def build_emulator(spec: RigSpec, endpoints: Endpoints, seed: int | None = None) -> Emulator:
    """The emulated bench for a configured rig, built by its plug-in."""
    return _emulator_of(spec.kind).emulator.load()(spec, endpoints, seed)  # type: ignore[no-any-return]
