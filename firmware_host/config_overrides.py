"""`--set section.key=value`: command-line edits of a config's TOML, applied before it is validated.

An override is written into the parsed TOML document exactly where the same line in the file would put
it, and the document is then checked by the same key tables, so a typo or a value out of range is
refused as it would be in the file; the refusal names the `--set` that caused it. The value is a TOML
value (`2.5`, `true`, `"text"`, `[1, 2]`); text that is not one is taken as a bare string, unless it
starts as a TOML string, array or inline table does (then it is refused as malformed TOML). Dotted
paths reach any depth (`rigs.fes.subject.target_deg`); in an array of tables (`[[bus]]`) a segment is
an element's `name` or its index (`bus.can0.address`, `bus.0.address`). Relative paths are relative to
the config file, as in the file.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from spinal.firmware_host.rig import ConfigError

__all__ = ["Override", "apply_overrides", "parse_override", "parse_with_overrides"]

T = TypeVar("T")


@dataclass(frozen=True)
class Override:
    """One `--set PATH=VALUE`: the text as given, the dotted path split, and the TOML value."""

    text: str
    path: tuple[str, ...]
    value: Any


def _value(text: str, where: str) -> Any:
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError as exc:
        if text[:1] in ('"', "'", "[", "{"):
            raise ConfigError(f"{where}: not a TOML value ({exc})") from None
        return text  # a bare word: `--set control.listen=127.0.0.1:7500`
    if set(doc) != {"v"}:  # "1\nx = 2" would smuggle in a second key
        raise ConfigError(f"{where}: the value must be one TOML value, not several lines")
    return doc["v"]


def parse_override(text: str) -> Override:
    """`section.key=value` as an Override; ConfigError naming `--set` if it is not written so."""
    where = f"--set {text}"
    dotted, sep, value = text.partition("=")
    path = tuple(p.strip() for p in dotted.split("."))
    if not sep or len(path) < 2 or not all(path):
        raise ConfigError(f"{where}: write SECTION.KEY=VALUE, e.g. --set loop.base_hz=100")
    return Override(text, path, _value(value.strip(), where))


def _child(node: Any, segment: str, seen: tuple[str, ...], where: str) -> Any:
    """The table `segment` of a table (made empty where missing) or the element of an array of tables."""
    if isinstance(node, list):
        for k, item in enumerate(node):
            if isinstance(item, dict) and (item.get("name") == segment or str(k) == segment):
                return item
        names = [item.get("name", k) for k, item in enumerate(node) if isinstance(item, dict)]
        raise ConfigError(f"{where}: no [[{'.'.join(seen)}]] named {segment!r}; there are {names}")
    return node.setdefault(segment, {})


def apply_overrides(raw: dict[str, Any], overrides: Sequence[Override]) -> dict[str, Any]:
    """A copy of the TOML document `raw` with each override written in, in order (later ones win)."""
    doc = copy.deepcopy(raw)
    for ov in overrides:
        where = f"--set {ov.text}"
        node: Any = doc
        for depth, segment in enumerate(ov.path[:-1]):
            node = _child(node, segment, ov.path[:depth], where)
            if not isinstance(node, dict | list):
                raise ConfigError(f"{where}: {'.'.join(ov.path[: depth + 1])} is a value, not a table")
        if not isinstance(node, dict):
            raise ConfigError(f"{where}: {'.'.join(ov.path[:-1])} is an array of tables: name an element")
        node[ov.path[-1]] = ov.value
    return doc


def parse_with_overrides(
    raw: dict[str, Any], texts: Sequence[str], parse: Callable[[dict[str, Any]], T]
) -> T:
    """`parse` of `raw` with the overrides written in. Where that is refused, the error is the one the
    first override that makes it fail gets, prefixed with that `--set`; a file refused on its own
    keeps its own error."""
    overrides = [parse_override(t) for t in texts]
    doc = apply_overrides(raw, overrides)  # a path that cannot be written is refused here, once
    try:
        return parse(doc)
    except ConfigError as exc:
        error = exc
    blamed = len(overrides) - 1
    for k in range(len(overrides)):  # the shortest prefix that is refused says whose fault it is
        try:
            parse(apply_overrides(raw, overrides[:k]))
        except ConfigError as exc:
            if k == 0:
                raise
            blamed, error = k - 1, exc
            break
    raise ConfigError(f"--set {overrides[blamed].text}: {error}") from None
