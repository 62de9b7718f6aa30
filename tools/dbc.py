"""`spinal dbc CONFIG`: the DBC for the boards a config puts on a CAN bus, for cantools and CAN tools.

Each rig's plug-in writes the messages of its boards on the bus (its `device_tables["dbc"]`); this joins
them and refuses ids two boards share. ODrive's DBC describes node 0; node n's messages are the same with
n << 5 added to each id: `odrive_node` writes one such set (named after the axis, `FDP_Heartbeat`) with
the Get_Version answer the shipped subset lacks, for any rig on ODrive boards. `cantools decode` and
SavvyCAN-style viewers then read a `--can-log` of that bus by name.
"""

from __future__ import annotations

import copy
from functools import cache
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Node, Signal

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rig import ConfigError
from spinal.firmware_host.rigs import plugin

ODRIVE_DBC = Path(cs.__file__).parent / "dbc" / "odrive_cansimple.dbc"
HOST = "Master"

# Get_Version as ODrive's 0.6 documentation lays it out: eight u8 fields, ODrive → host.
_VERSION_FIELDS = (
    "Protocol_Version",
    "Hw_Version_Major",
    "Hw_Version_Minor",
    "Hw_Version_Variant",
    "Fw_Version_Major",
    "Fw_Version_Minor",
    "Fw_Version_Revision",
    "Fw_Version_Unreleased",
)


def load_dbc(path: Path) -> Database:
    """A DBC file as a cantools Database."""
    db = cantools.database.load_file(path)
    assert isinstance(db, Database)
    return db


def _version_message(sender: str) -> Message:
    signals = [Signal(name, 8 * i, 8, receivers=[HOST]) for i, name in enumerate(_VERSION_FIELDS)]
    return Message(cs.GET_VERSION, "Axis0_Get_Version", 8, signals, senders=[sender])


@cache
def _odrive_axis0() -> tuple[Message, ...]:
    """ODrive's node-0 messages and Get_Version (copied, never changed, by `odrive_node`)."""
    return (*load_dbc(ODRIVE_DBC).messages, _version_message("ODrive_Axis0"))


def odrive_node(axis: str, node: int, what: str) -> tuple[Node, list[Message]]:
    """One ODrive axis's CANSimple messages at its node id, named after the axis (`what` is its comment)."""
    board = f"ODrive_{axis}"
    out = []
    for m in _odrive_axis0():
        msg = copy.deepcopy(m)
        msg.frame_id = m.frame_id + (node << 5)
        msg.name = m.name.replace("Axis0", axis, 1)
        msg.senders[:] = [board if s == "ODrive_Axis0" else s for s in m.senders]
        for sig in msg.signals:
            sig.receivers[:] = [board if r == "ODrive_Axis0" else r for r in sig.receivers]
        out.append(msg)
    return Node(board, comment=f"{what}, CAN node {node}"), out


def can_buses(config: DaemonConfig) -> list[str]:
    return [b.name for b in config.buses if b.kind == "can"]


def build_dbc(config: DaemonConfig, bus: str | None = None) -> Database:
    """Every board a config puts on one CAN bus (the only one, or `bus`), as a cantools Database."""
    names = can_buses(config)
    if bus is None:
        if len(names) != 1:
            raise ConfigError(f"this config has CAN buses {names}: name one with --bus")
        bus = names[0]
    elif bus not in names:
        raise ConfigError(f"--bus {bus!r}: not a CAN bus of this config ({names})")
    messages: list[Message] = []
    nodes = [Node(HOST, comment="the spinal daemon")]
    for rig in config.rigs:
        ref = plugin(rig.kind).device_tables.get("dbc")
        if ref is not None:
            rig_nodes, rig_messages = ref.load()(rig, bus)
            nodes += rig_nodes
            messages += rig_messages
        elif any(b.name == bus for b in rig.buses()):
            raise ConfigError(f"rig {rig.name}: no DBC for rig kind {rig.kind!r} (its plug-in writes none)")
    ids = [m.frame_id for m in messages]
    clash = sorted({i for i in ids if ids.count(i) > 1})
    if clash:
        raise ConfigError(f"bus {bus}: boards share CAN ids {[hex(i) for i in clash]}")
    version = f"spinal {config.source.name if config.source else 'config'} bus {bus}"
    return Database(messages=sorted(messages, key=lambda m: m.frame_id), nodes=nodes, version=version)


def dbc_text(config: DaemonConfig, bus: str | None = None) -> str:
    return build_dbc(config, bus).as_dbc_string()
