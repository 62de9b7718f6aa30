"""The channels a run's telemetry takes in Foxglove and PlotJuggler, the same live and recorded.

Each rig gets one channel per signal group under `/RIG/`: `observed`, `requested`, `command`,
`supervised` (rigs with supervisor-owned signals), `loop` (tick timing), `safety` (state, policy swaps),
`task` (the rig's extras) and `events` (safety transitions and policy activations as `foxglove.Log`).
Messages are JSON described by JSON Schema, which both tools read without plugins. A signal named
`FDP.length_m` is nested as `{"FDP": {"length_m": ...}}`, so its Foxglove message path is the
telemetry column's own name: `/finger/observed.FDP.length_m`. A value that is not finite is `null`.
Every message's log time is the t_ns of the tick it belongs to (docs/live-view.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from spinal.firmware_host.supervisor import SafetyState
from spinal.rt import strict_json

SIGNAL_GROUPS = ("observed", "requested", "command", "supervised")
TABLE_OF = {
    "observed": "observed",
    "requested": "actuated",
    "command": "actuated",
    "supervised": "supervised",
}
LOOP_FIELDS = (("t_ns", "ns"), ("lateness_ns", "ns"), ("exec_ns", "ns"), ("missed", ""))
ROW_FIELDS = frozenset(
    {"tick", "t_ns", "lateness_ns", "exec_ns", "state", "missed", "policy_seq", *SIGNAL_GROUPS}
)
STATES = [s.name for s in SafetyState]

# foxglove.Log levels (Foxglove's own schema, so its Log panel shows spinal's events).
INFO, WARNING, ERROR = 2, 3, 4
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
        },
        "level": {
            "title": "foxglove.LogLevel",
            "oneOf": [
                {"title": name, "const": value}
                for value, name in enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))
            ],
        },
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}
_TICK = {"type": "integer", "minimum": 0, "description": "the rig's tick (0 at the start of the run)"}


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: its topic, and the JSON Schema its messages follow (its title is the schema's name)."""

    topic: str
    schema: dict[str, Any]

    @property
    def schema_name(self) -> str:
        return str(self.schema["title"])

    def schema_bytes(self) -> bytes:
        return strict_json.dumps(self.schema, compact=True, sort_keys=True).encode()


def encode(message: Mapping[str, Any]) -> bytes:
    """A message as compact strict JSON (non-finite floats were made null before)."""
    return strict_json.dumps_clean(message, compact=True, ensure_ascii=False).encode()


def _finite(value: Any) -> Any:
    return value if not isinstance(value, float) or math.isfinite(value) else None


def _nested_schema(signals: Sequence[tuple[str, str]]) -> dict[str, Any]:
    """Properties for dotted signal names, nested at each dot; each leaf a number (or null) with its unit."""
    properties: dict[str, Any] = {"tick": _TICK}
    for name, unit in signals:
        *parents, leaf = name.split(".")
        level = properties
        for part in parents:
            node = level.setdefault(part, {"type": "object", "properties": {}})
            if "properties" not in node:
                raise ValueError(f"signal {name!r} nests under {part!r}, which is itself a signal")
            level = node["properties"]
        if leaf in level:
            raise ValueError(f"signal {name!r} collides with another signal of the same path")
        level[leaf] = {"type": ["number", "null"], "description": f"{name} [{unit}]" if unit else name}
    return properties


def _object(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object", "properties": properties}


@dataclass(frozen=True)
class RigLayout:
    """One rig's channels and how a telemetry row (a mapping of the row's fields) becomes their messages."""

    rig: str
    kind: str
    signals: Mapping[str, Sequence[tuple[str, str]]]  # group -> [(name, unit)], groups the rig has
    extras: Sequence[tuple[str, str]]
    _paths: dict[str, list[list[str]]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        paths = {g: [name.split(".") for name, _ in sig] for g, sig in self.signals.items()}
        object.__setattr__(self, "_paths", paths)
        for group in self.signals:
            _nested_schema(self.signals[group])  # refuses names that cannot nest, before any message

    @staticmethod
    def from_meta(meta: Mapping[str, Any]) -> RigLayout:
        """From a telemetry file's header (`Telemetry.meta`)."""
        table = meta["signals"]
        signals = {g: [tuple(s) for s in table[TABLE_OF[g]]] for g in SIGNAL_GROUPS if table.get(TABLE_OF[g])}
        return RigLayout(str(meta["rig"]), str(meta.get("kind")), signals, [tuple(e) for e in meta["extras"]])  # type: ignore[misc]

    @staticmethod
    def from_row(
        rig: str, kind: str, row: Mapping[str, Any], table: Mapping[str, Sequence[Sequence[str]]] | None
    ) -> RigLayout:
        """From a live telemetry row and the rig's signal table (`SignalTable.as_meta()`), or, without a
        table, with each signal named by its index (`observed.3`)."""
        signals: dict[str, list[tuple[str, str]]] = {}
        for group in SIGNAL_GROUPS:
            values = row.get(group)
            if not isinstance(values, list) or not values:
                continue
            named = list(table[TABLE_OF[group]]) if table is not None else []
            if table is not None and len(named) != len(values):
                raise ValueError(
                    f"rig {rig}: the daemon sends {len(values)} {group} signals, the config names "
                    f"{len(named)}: is --config the daemon's own config?"
                )
            signals[group] = [(str(n), str(u)) for n, u in named] or [
                (str(i), "") for i in range(len(values))
            ]
        extras = [(k, "") for k in row if k not in ROW_FIELDS]
        return RigLayout(rig, kind, signals, extras)

    # -- channels ---------------------------------------------------------------------------------

    def topic(self, group: str) -> str:
        return f"/{self.rig}/{group}"

    def channels(self) -> list[ChannelSpec]:
        """Every channel of this rig, in a fixed order."""
        prefix = f"spinal.{self.rig}"
        out = [
            ChannelSpec(
                self.topic(group),
                _object(f"{prefix}.{group}", f"{self.rig}: {group} signals", _nested_schema(signals)),
            )
            for group, signals in self.signals.items()
        ]
        loop: dict[str, Any] = {"tick": _TICK}
        for name, unit in LOOP_FIELDS:
            loop[name] = {"type": "integer", "description": f"{name} [{unit}]" if unit else name}
        loop["missed"]["description"] = "1 when this tick missed its deadline"
        loop["t_ns"]["description"] = "the tick's deadline on the run's clock [ns]"
        out.append(
            ChannelSpec(self.topic("loop"), _object(f"{prefix}.loop", f"{self.rig}: loop timing", loop))
        )
        safety = {
            "tick": _TICK,
            "state": {"type": "integer", "description": "0 IDLE, 1 ARMING, 2 RUNNING, 3 SAFE, 4 ESTOP"},
            "state_name": {"type": "string", "enum": STATES},
            "policy_seq": {"type": "integer", "description": "policy swaps before this tick"},
        }
        out.append(
            ChannelSpec(
                self.topic("safety"), _object(f"{prefix}.safety", f"{self.rig}: safety state", safety)
            )
        )
        if self.extras:
            task: dict[str, Any] = {"tick": _TICK}
            for name, unit in self.extras:
                task[name] = {"type": ["number", "null"], "description": f"{name} [{unit}]" if unit else name}
            out.append(
                ChannelSpec(self.topic("task"), _object(f"{prefix}.task", f"{self.rig}: task extras", task))
            )
        out.append(ChannelSpec(self.topic("events"), LOG_SCHEMA))
        return out

    # -- messages ---------------------------------------------------------------------------------

    def messages(self, row: Mapping[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
        """(topic, message) for every signal channel of one telemetry row (plain Python values: lists for
        the signal groups, as `Daemon.latest_telemetry` and `numpy.ndarray.tolist` give them)."""
        tick = int(row["tick"])
        for group, paths in self._paths.items():
            message: dict[str, Any] = {"tick": tick}
            for path, value in zip(paths, row[group], strict=True):
                level = message
                for part in path[:-1]:
                    level = level.setdefault(part, {})
                level[path[-1]] = _finite(value)
            yield self.topic(group), message
        loop = {"tick": tick, **{name: int(row[name]) for name, _ in LOOP_FIELDS}}
        yield self.topic("loop"), loop
        state = int(row["state"])
        yield (
            self.topic("safety"),
            {
                "tick": tick,
                "state": state,
                "state_name": STATES[state] if state < len(STATES) else "?",
                "policy_seq": int(row["policy_seq"]),
            },
        )
        if self.extras:
            yield self.topic("task"), {"tick": tick, **{n: _finite(row[n]) for n, _ in self.extras}}

    def log(self, t_ns: int, level: int, message: str) -> tuple[str, dict[str, Any]]:
        """An event on this rig's `events` channel, stamped `t_ns`."""
        sec, nsec = divmod(max(0, t_ns), 1_000_000_000)
        return self.topic("events"), {
            "timestamp": {"sec": sec, "nsec": nsec},
            "level": level,
            "message": message,
            "name": self.rig,
            "file": "",
            "line": 0,
        }


def transition_text(t: Mapping[str, Any]) -> tuple[int, str]:
    """A safety transition as a log level and one line: SAFE is a warning, ESTOP an error."""
    to = str(t.get("to"))
    level = ERROR if to == "ESTOP" else WARNING if to == "SAFE" else INFO
    return level, f"{t.get('from')} → {to}: {t.get('cause')}"


def activation_text(a: Mapping[str, Any]) -> str:
    """A policy activation as one line: name, version, kind and the start of its SHA-256."""
    sha = str(a.get("sha256") or "")[:12]
    return f"policy {a.get('name')} v{a.get('version')} ({a.get('kind')}, {sha}) active"


def rows_as_dicts(rows: Any, chunk: int = 4096) -> Iterator[dict[str, Any]]:
    """A numpy structured array of telemetry rows as plain-valued mappings, converted a chunk at a time."""
    names = rows.dtype.names or ()
    for start in range(0, len(rows), chunk):
        part = rows[start : start + chunk]
        columns = {name: part[name].tolist() for name in names}
        for i in range(len(part)):
            yield {name: columns[name][i] for name in names}
