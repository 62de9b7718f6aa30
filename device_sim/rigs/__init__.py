"""The emulator's rig registry: each rig kind is a folder here, as in `firmware_host/rigs/`.

A rig package exports `build_emulator(spec, endpoints) -> Emulator`; an `Emulator` is the bench for
one rig: `advance_to(t_ns)` steps its physics and boards, `fault(request)` injects a fault,
`reset()` puts the bench back home with its boards rebooted, `close()` lets go of its buses.
"""

from __future__ import annotations

import importlib
import pkgutil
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


def known_kinds() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if m.ispkg)


def bench_config(kind: str, overrides: Sequence[str] | None = None) -> Any:
    """The emulated bench's own default wiring for a rig kind (`device_sim/rigs/<kind>/bench.toml`),
    with `--set` overrides."""
    from pathlib import Path

    from spinal.firmware_host.config import load_config

    if kind not in known_kinds():
        raise ValueError(f"no emulator for rig kind {kind!r}; emulated rigs: {known_kinds()}")
    return load_config(Path(__file__).parent / kind / "bench.toml", overrides)


def build_emulator(spec: RigSpec, endpoints: Endpoints, seed: int | None = None) -> Emulator:
    """The emulated bench for a configured rig."""
    if spec.kind not in known_kinds():
        raise ValueError(f"no emulator for rig kind {spec.kind!r}; emulated rigs: {known_kinds()}")
    module = importlib.import_module(f"{__name__}.{spec.kind}")
    return module.build_emulator(spec, endpoints, seed)
