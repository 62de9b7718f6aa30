"""The rig registry: every `RigPlugin` installed in the entry point group `spinal.rigs`.

The built-in rigs (finger, fes_elbow, soft_arm) register in spinal's own pyproject; a lab's rig
registers in its distribution's, and is found the same way. Nothing here names a rig.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from importlib.metadata import EntryPoint, distributions
from pathlib import Path
from typing import Any

from spinal.firmware_host.plugin import RigPlugin
from spinal.firmware_host.rig import BuildContext, ConfigError, RigRuntime, RigSpec

GROUP = "spinal.rigs"


def _entry_points() -> list[tuple[EntryPoint, str]]:
    """Every distribution's entry points in the group, the first of each name kept. Read distribution by
    distribution: `entry_points()` keeps only the first copy of a distribution on sys.path, and a stale
    `spinal.egg-info` in a source checkout would hide the installed one's."""
    found: dict[str, tuple[EntryPoint, str]] = {}
    for dist in distributions():
        for ep in dist.entry_points:
            if ep.group == GROUP and ep.name not in found:
                found[ep.name] = (ep, dist.metadata["Name"] or "")
    return [found[name] for name in sorted(found)]


@cache
def _installed() -> tuple[dict[str, RigPlugin], dict[str, str], dict[str, str]]:
    """(plug-ins by kind, kind by alias, distribution by kind), read once from the installed metadata."""
    by_kind: dict[str, RigPlugin] = {}
    alias: dict[str, str] = {}
    dist: dict[str, str] = {}
    for ep, dist_name in _entry_points():
        found = ep.load()
        if not isinstance(found, RigPlugin) or found.kind != ep.name:
            raise ConfigError(
                f"entry point {GROUP}:{ep.name} ({ep.value}) is not a RigPlugin of kind {ep.name!r}"
            )
        by_kind[found.kind] = found
        dist[found.kind] = dist_name
    for p in by_kind.values():
        for name in p.aliases:
            if name in by_kind or name in alias:
                raise ConfigError(f"rig alias {name!r} of {p.kind!r} is taken by {alias.get(name, name)!r}")
            alias[name] = p.kind
    return by_kind, alias, dist


def plugins() -> tuple[RigPlugin, ...]:
    """Every installed rig, by kind."""
    return tuple(_installed()[0].values())


def known_kinds() -> list[str]:
    """Every installed rig kind."""
    return sorted(_installed()[0])


def _choices() -> str:
    by_kind, alias, _ = _installed()
    aliases = ", ".join(f"{a} = {k}" for a, k in sorted(alias.items()))
    return f"{sorted(by_kind)}" + (f" (aliases: {aliases})" if aliases else "")


def plugin(kind: Any, where: str = "rig") -> RigPlugin:
    """The plug-in of a rig kind or alias; an unknown one is refused with the installed kinds."""
    by_kind, alias, _ = _installed()
    if isinstance(kind, str):
        found = by_kind.get(alias.get(kind, kind))
        if found is not None:
            return found
    raise ConfigError(f"[{where}] kind = {kind!r}: must be one of {_choices()}")


def distribution(kind: str) -> str:
    """The installed distribution that brings a rig kind (`spinal` for the built-in ones)."""
    return _installed()[2][plugin(kind).kind]


def rig_sections(kind: Any, where: str = "rig") -> tuple[str, ...]:
    """Names of the config sections a rig kind owns."""
    return tuple(s.name for s in plugin(kind, where).sections)


def parse_rig(
    table: dict[str, Any], base_dir: Path, where: str, base_hz: float, buses: Mapping[str, Any]
) -> RigSpec:
    """Parse and check one rig's sections (`table["rig"]` plus the sections it owns)."""
    return plugin(table["rig"].get("kind"), where).parse(table, base_dir, where, base_hz, buses)


def build_runtime(spec: RigSpec, ctx: BuildContext) -> RigRuntime:
    """A configured rig built on its opened ports by its plug-in (the spec stays data and checks)."""
    ref = plugin(spec.kind).runtime
    if ref is None:
        raise ConfigError(f"rig {spec.name}: the plug-in of rig kind {spec.kind!r} builds no runtime")
    return ref.load()(spec, ctx)  # type: ignore[no-any-return]
