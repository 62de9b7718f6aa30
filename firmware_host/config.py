"""The daemon's TOML configuration, parsed once into frozen dataclasses.

Generic sections (`[loop]`, `[process]`, `[[bus]]`, `[telemetry]`, `[shutdown]`, `[store]`,
`[control]`) are read here; each rig's sections are read by its plug-in. One rig is written as
`[rig] kind = "finger"` with its sections at top level; several as `[rigs.NAME]` tables, each holding
its sections or `include`-ing another config's rig. Every error names the key, the value and what is
allowed, and a misspelt section or key is refused, never ignored.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from spinal.firmware_host.config_schema import Key, Section, read_table, refuse_unknown_sections
from spinal.firmware_host.rig import ConfigError, RigSpec
from spinal.firmware_host.rigs import parse_rig, rig_sections
from spinal.rt.process import ProcessConfig
from spinal.rt.scheduler import LoopConfig

__all__ = ["BusConfig", "ConfigError", "ControlConfig", "DaemonConfig", "load_config", "parse_config"]

LOOP = Section(
    "loop",
    "The base tick every rig's rate divides.",
    (
        Key("base_hz", "float", 200.0, lo=1.0, hi=10_000.0, unit="Hz", doc="base tick rate"),
        Key(
            "miss_threshold_us",
            "float",
            1000.0,
            lo=0.0,
            hi=1e6,
            unit="µs",
            doc="a tick waking later than this is a missed deadline",
        ),
        Key(
            "max_consecutive_misses",
            "int",
            3,
            lo=1,
            hi=1000,
            doc="this many missed ticks in a row and every rig goes to its safe state",
        ),
        Key(
            "spin_margin_us",
            "float",
            200.0,
            lo=0.0,
            hi=1e5,
            unit="µs",
            doc="sleep until this long before a deadline, then spin",
        ),
        Key(
            "warmup_s",
            "float",
            0.2,
            lo=0.0,
            hi=10.0,
            unit="s",
            doc="run this long with nothing armed before arming (start-up stalls are not faults)",
        ),
    ),
)
PROCESS = Section(
    "process",
    "What the loop's process asks the OS for; each item is reported granted or refused.",
    (
        Key("cpu_affinity", "int_list", None, doc="CPUs the loop thread may run on (keep them for it alone)"),
        Key("sched_fifo_priority", "int", None, lo=1, hi=99, doc="SCHED_FIFO priority of the loop thread"),
        Key("mlockall", "bool", False, doc="lock the process's memory (no page faults in the loop)"),
        Key("gc_freeze", "bool", True, doc="freeze and pause the garbage collector while running"),
        Key(
            "gil_switch_interval_us",
            "float",
            None,
            lo=10.0,
            hi=1e5,
            unit="µs",
            doc="CPython's GIL switch interval",
        ),
        Key(
            "emulator_cpu_affinity",
            "int_list",
            None,
            doc="CPUs of the emulator process a real-time run starts (none of cpu_affinity's)",
        ),
        Key(
            "control_cpu_affinity",
            "int_list",
            None,
            doc="CPUs of the control channel's process (none of cpu_affinity's)",
        ),
    ),
)
BUS = Section(
    "bus",
    "One bus: CAN through python-can, or a serial port through pyserial (one [[bus]] table each).",
    (
        Key("name", "str", doc="the name rigs refer to"),
        Key("kind", "str", "can", choices=("can", "serial"), doc="the bus kind"),
        Key(
            "address",
            "str",
            doc="CAN: INTERFACE:CHANNEL (inproc:x, virtual:x, socketcan:can0, slcan:/dev/ttyACM0); "
            "serial: a device path, a pty, socket://host:port, loop:// or inproc://NAME",
        ),
        Key("bitrate", "int", 1_000_000, lo=10_000, hi=8_000_000, unit="bit/s", doc="CAN bit rate"),
        Key("baud", "int", 115_200, lo=1200, hi=12_000_000, unit="baud", doc="serial baud rate"),
        Key(
            "max_load",
            "float",
            0.70,
            lo=0.0,
            hi=1.0,
            lo_open=True,
            doc="largest share of the bus time a config may plan to use",
        ),
    ),
    array=True,
)
TELEMETRY = Section(
    "telemetry",
    "The telemetry ring between the loop and its writer thread.",
    (Key("capacity", "int", 8192, lo=16, hi=10_000_000, unit="rows", doc="rows the ring holds"),),
)
SHUTDOWN = Section(
    "shutdown",
    "How a run ends.",
    (
        Key(
            "hold_safe_s",
            "float",
            0.1,
            lo=0.0,
            hi=60.0,
            unit="s",
            doc="hold every rig's safe command this long before disarming",
        ),
    ),
)
STORE = Section(
    "store",
    "Where verified policies, the active one and the rollback history are kept.",
    (Key("dir", "path", None, doc="the policy store's folder"),),
)
CONTROL = Section(
    "control",
    "The control channel (upload, activate, arm, stop, status).",
    (
        Key("enabled", "bool", True, doc="serve the control channel in real-time runs"),
        Key("listen", "str", "127.0.0.1:7400", doc="TCP address; loopback unless you mean otherwise"),
        Key("unix_socket", "path", None, doc="a Unix socket path (mode 0600)"),
        Key("token", "str", "", doc="the token itself (prefer token_file)"),
        Key("token_file", "path", None, doc="file holding the token; created on first start"),
    ),
)
GENERIC_SECTIONS: tuple[Section, ...] = (LOOP, PROCESS, BUS, TELEMETRY, SHUTDOWN, STORE, CONTROL)


@dataclass(frozen=True)
class BusConfig:
    """One bus: a python-can address (`inproc:finger0`, `slcan:/dev/pts/3`) or a serial port URL."""

    name: str
    address: str
    kind: str = "can"
    bitrate: int = 1_000_000
    baud: int = 115_200
    max_load: float = 0.70


@dataclass(frozen=True)
class ControlConfig:
    """The control channel: a TCP address (loopback by default) and/or a Unix socket, and its token."""

    listen: str = "127.0.0.1:7400"
    unix_socket: Path | None = None
    token: str = ""
    token_file: Path | None = None
    enabled: bool = True


@dataclass(frozen=True)
class DaemonConfig:
    """Everything `spinal run` needs, resolved relative to the config file."""

    loop: LoopConfig
    spin_margin_us: float
    warmup_s: float
    process: ProcessConfig
    buses: tuple[BusConfig, ...]
    rigs: tuple[RigSpec, ...]
    telemetry_capacity: int = 8192
    hold_safe_s: float = 0.1
    source: Path | None = None
    store_dir: Path | None = None
    control: ControlConfig = ControlConfig(enabled=False)

    @property
    def period_ns(self) -> int:
        return self.loop.period_ns

    def bus(self, name: str) -> BusConfig:
        for b in self.buses:
            if b.name == name:
                return b
        raise ConfigError(f"no bus named {name!r}; buses are {[b.name for b in self.buses]}")

    def rig(self, name: str | None = None) -> RigSpec:
        """The rig of that name, or the only one."""
        if name is None:
            if len(self.rigs) != 1:
                raise ConfigError(f"this config has rigs {[r.name for r in self.rigs]}: name one")
            return self.rigs[0]
        for r in self.rigs:
            if r.name == name:
                return r
        raise ConfigError(f"no rig named {name!r}; rigs are {[r.name for r in self.rigs]}")

    def rig_for_kind(self, kind: str) -> RigSpec | None:
        """The rig a policy for `kind` runs on (at most one rig per kind in a daemon)."""
        for r in self.rigs:
            if r.kind == kind:
                return r
        return None

    def with_bus_addresses(self, overrides: dict[str, str]) -> DaemonConfig:
        """A copy with some bus addresses replaced (the CLI's `--can`, the emulator's ptys)."""
        unknown = set(overrides) - {b.name for b in self.buses}
        if unknown:
            raise ConfigError(f"unknown buses {sorted(unknown)}; buses are {[b.name for b in self.buses]}")
        return replace(
            self, buses=tuple(replace(b, address=overrides.get(b.name, b.address)) for b in self.buses)
        )

    def with_rig(self, rig: RigSpec) -> DaemonConfig:
        """A copy with one rig replaced (same name)."""
        return replace(self, rigs=tuple(rig if r.name == rig.name else r for r in self.rigs))


def _buses(raw: Any, base_dir: Path) -> list[BusConfig]:
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise ConfigError("[[bus]] must be an array of tables: write each bus as [[bus]]")
    out = []
    for i, table in enumerate(raw):
        where = f"bus.{i}" if not isinstance(table, dict) or "name" not in table else f"bus {table['name']!r}"
        values = read_table(where, table, BUS.keys, base_dir)
        if values["kind"] == "can":
            from spinal.firmware_host.transports.can_transport import TransportError, parse_address

            try:
                parse_address(values["address"])
            except TransportError as exc:
                raise ConfigError(f"[{where}] address: {exc}") from None
        out.append(BusConfig(**values))
    return out


def _rig_tables(
    raw: dict[str, Any], base_dir: Path
) -> tuple[list[tuple[dict[str, Any], Path, str]], list[Any]]:
    """(rig table with its sections, base dir, where) for every rig, and the buses included files bring."""
    if "rig" in raw and "rigs" in raw:
        raise ConfigError("write either one [rig] table or [rigs.NAME] tables, not both")
    if "rig" in raw:
        rig = raw["rig"]
        if not isinstance(rig, dict):
            raise ConfigError("[rig] must be a table with kind = ...")
        kind = rig.get("kind")
        owned = rig_sections(kind, "rig")
        table = {"rig": rig, **{s: raw[s] for s in owned if s in raw}}
        return [(table, base_dir, "rig")], []
    rigs = raw.get("rigs")
    if not isinstance(rigs, dict) or not rigs:
        raise ConfigError(
            'a config needs a [rig] table (kind = "finger" or another rig) or [rigs.NAME] tables'
        )
    out: list[tuple[dict[str, Any], Path, str]] = []
    extra_buses: list[Any] = []
    for name, table in rigs.items():
        where = f"rigs.{name}"
        if not isinstance(table, dict):
            raise ConfigError(f"[{where}] must be a table")
        if "include" in table:
            if set(table) - {"include", "name"}:
                raise ConfigError(
                    f"[{where}] with include takes only include (and name); got {sorted(table)}"
                )
            path = (base_dir / str(table["include"])).resolve()
            inc = _read_toml(path)
            if "rig" not in inc:
                raise ConfigError(f"[{where}] include {path}: that file has no [rig] table")
            tables, _ = _rig_tables({k: v for k, v in inc.items() if k != "rigs"}, path.parent)
            inc_table, inc_dir, _ = tables[0]
            inc_table["rig"] = {**inc_table["rig"], "name": table.get("name", name)}
            out.append((inc_table, inc_dir, where))
            extra_buses.extend((b, path.parent) for b in inc.get("bus", []))
            continue
        rig = {k: v for k, v in table.items() if not isinstance(v, dict) or k == "rig"}
        rig.setdefault("name", name)
        owned = rig_sections(rig.get("kind"), where)
        refuse_unknown_sections({k: v for k, v in table.items() if isinstance(v, dict)}, owned, where)
        out.append(({"rig": rig, **{s: table[s] for s in owned if s in table}}, base_dir, where))
    return out, extra_buses


def parse_config(raw: dict[str, Any], base_dir: Path, source: Path | None = None) -> DaemonConfig:
    """Validate a parsed TOML document and resolve paths against `base_dir`."""
    rig_tables, extra_buses = _rig_tables(raw, base_dir)
    single_owned = rig_sections(raw["rig"].get("kind"), "rig") if "rig" in raw else ()
    refuse_unknown_sections(raw, [s.name for s in GENERIC_SECTIONS] + ["rig", "rigs", *single_owned])
    loop_raw = read_table("loop", raw.get("loop"), LOOP.keys, base_dir)
    spin_margin_us = loop_raw.pop("spin_margin_us")
    warmup_s = loop_raw.pop("warmup_s")
    try:
        loop = LoopConfig(**loop_raw)
    except ValueError as exc:
        raise ConfigError(f"[loop] {exc}") from None
    process_raw = read_table("process", raw.get("process"), PROCESS.keys, base_dir)
    try:
        process = ProcessConfig(**process_raw)
    except ValueError as exc:
        raise ConfigError(f"[process] {exc}") from None

    buses = _buses(raw.get("bus"), base_dir)
    for table, inc_dir in extra_buses:
        buses.extend(_buses([table], inc_dir))
    names = [b.name for b in buses]
    if len(set(names)) != len(names):
        raise ConfigError(f"[[bus]] names must be unique, got {names}")
    if not buses:
        raise ConfigError("at least one [[bus]] table is required")
    by_name = {b.name: b for b in buses}

    rigs: list[RigSpec] = []
    for table, rig_dir, where in rig_tables:
        rigs.append(parse_rig(table, rig_dir, where, loop.base_hz, by_name))
    rig_names = [r.name for r in rigs]
    if len(set(rig_names)) != len(rig_names):
        raise ConfigError(f"rig names must be unique, got {rig_names}")
    kinds = [r.kind for r in rigs]
    if len(set(kinds)) != len(kinds):
        raise ConfigError(f"one rig of each kind per daemon (policies are routed by kind), got {kinds}")
    used = {ref.name for r in rigs for ref in r.buses()}
    unused = sorted(set(names) - used)
    if unused:
        raise ConfigError(f"[[bus]] {unused} not used by any rig")

    telemetry = read_table("telemetry", raw.get("telemetry"), TELEMETRY.keys, base_dir)
    shutdown = read_table("shutdown", raw.get("shutdown"), SHUTDOWN.keys, base_dir)
    store = read_table("store", raw.get("store"), STORE.keys, base_dir)
    control = _control(raw.get("control"), base_dir)
    return DaemonConfig(
        loop=loop,
        spin_margin_us=spin_margin_us,
        warmup_s=warmup_s,
        process=process,
        buses=tuple(buses),
        rigs=tuple(rigs),
        telemetry_capacity=telemetry["capacity"],
        hold_safe_s=shutdown["hold_safe_s"],
        source=source,
        store_dir=store["dir"],
        control=control,
    )


def _control(raw: Any, base_dir: Path) -> ControlConfig:
    if raw is None:
        return ControlConfig(enabled=False)
    values = read_table("control", raw, CONTROL.keys, base_dir)
    cfg = ControlConfig(**values)
    if cfg.enabled and not (cfg.token or cfg.token_file):
        raise ConfigError("[control] needs token or token_file: state-changing requests require it")
    return cfg


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"config path is a folder, not a file: {path}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_config(path: Path | str, overrides: Sequence[str] | None = None) -> DaemonConfig:
    """Read a TOML config file; relative paths inside it are relative to the file. `overrides` are
    `--set section.key=value` texts, written into the TOML before it is checked (config_overrides.py)."""
    path = Path(path)
    raw = _read_toml(path)
    if overrides:
        from spinal.firmware_host.config_overrides import parse_with_overrides

        return parse_with_overrides(raw, overrides, lambda d: parse_config(d, path.parent, path.resolve()))
    return parse_config(raw, path.parent, source=path.resolve())
