"""One object per rig kind, found by entry point: everything the product needs to know about a rig.

A rig registers a `RigPlugin` in the entry point group `spinal.rigs` (pyproject
`[project.entry-points."spinal.rigs"]`), so a rig can ship as its own installed distribution. The parts
that live in higher layers (the emulator, the CLI's policy makers, doctor checks, panels) are `Ref`s,
"module:attribute" strings imported only by the layer that uses them: the daemon never imports them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from spinal.firmware_host.config_schema import Section
from spinal.firmware_host.rig import RigSpec


class PluginError(ValueError):
    """A plug-in whose reference cannot be loaded (a typo in its target, a missing module)."""


@dataclass(frozen=True)
class Ref:
    """`"package.module:attribute[.attribute]"`, imported on `load()` and not before."""

    target: str

    def __post_init__(self) -> None:
        module, sep, attr = self.target.partition(":")
        if not sep or not module or not attr:
            raise PluginError(f"reference {self.target!r}: must read 'package.module:attribute'")

    def load(self) -> Any:
        module, _, attr = self.target.partition(":")
        try:
            obj: Any = importlib.import_module(module)
            for part in attr.split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError) as exc:
            raise PluginError(f"reference {self.target!r} does not load: {exc}") from None
        return obj


@dataclass(frozen=True)
class PolicyMaker:
    """A rig's default-policy maker for `spinal policy NAME`: its options and what writes the file.

    `make(args)` returns the line to print (it raises ValueError or OSError with a one-line reason)."""

    help: str
    add_arguments: Callable[[Any], None]
    make: Callable[[Any], str]


@dataclass(frozen=True)
class RigPlugin:
    """A rig kind: its config, its parts in each layer, and the tools' views of it."""

    kind: str  # "finger"
    aliases: tuple[str, ...]  # ("soft",) for soft_arm, ("fes",) for fes_elbow
    summary: str  # one line for `spinal config reference`
    sections: tuple[Section, ...]  # its config sections
    parse: Callable[..., RigSpec]  # (table, base_dir, where, base_hz, buses) -> RigSpec
    runtime: Ref | None = None  # build(spec, ctx) -> RigRuntime: driver, limiter and metrics on its ports
    emulator: Ref | None = None  # build_emulator(spec, endpoints, seed) -> Emulator
    bench: Ref | None = None  # the Path of its emulated bench's TOML config
    default_policies: Mapping[str, Ref] = field(default_factory=dict)  # name -> PolicyMaker
    doctor: Ref | None = None  # bus_checks(spec, bus_name) -> list of doctor checks
    device_tables: Mapping[str, Ref] = field(default_factory=dict)  # "dbc" -> tables(spec, bus) writer
    status_panel: Ref | None = None  # panel(view) -> rich renderable for `spinal status`
    cli: Ref | None = None  # add_parsers(subparsers): the rig's own verbs

    @property
    def names(self) -> tuple[str, ...]:
        """Every name the rig answers to: its kind, then its aliases."""
        return (self.kind, *self.aliases)
