"""The finger rig's config sections, parsed and checked: tendons, boards, motor, safety, task board.

Seeds 000/001 set the limits (250 mA floor, 1800 mA cap, 200 Hz); the `[boards]` section states the
ODrive settings a lab applies to its boards (heartbeat, encoder and Iq rates, watchdog, overvoltage
trip), which the bus budget, the freshness and plausibility rules and the emulated boards all follow.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spinal.firmware_host.config_schema import Key, Section, read_table
from spinal.firmware_host.envelope import ActionLimits, narrow
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rig import (
    BuildContext,
    BusRef,
    ConfigError,
    EnvelopeError,
    PolicyConfig,
    RigRuntime,
    RigSpec,
    SerialFlow,
    SignalTable,
    check_rate,
)
from spinal.firmware_host.rigs.finger.task_board import KNOB_DLC, SWITCH_DLC, TASK_BOARD_NODE_ID
from spinal.firmware_host.transports.bus_load import FrameFlow

TENDON_NAMES: tuple[str, ...] = ("FDP", "FDS", "EI", "RI", "PI", "LUM")
LEGACY_ENVELOPE = ("floor_ma", "cap_ma", "slew_ma_per_tick")

RIG = Section(
    "rig",
    "Which rig this is.",
    (
        Key("kind", "str", doc='"finger"'),
        Key("name", "str", "finger", doc="the rig's name in telemetry, status and multi-rig configs"),
        Key(
            "rate_hz",
            "float",
            200.0,
            lo=0.0,
            hi=10_000.0,
            lo_open=True,
            unit="Hz",
            doc="the rig's loop rate: [loop] base_hz divided by a whole number",
        ),
    ),
)
TENDON_KEYS = (
    Key("node", "int", lo=0, hi=62, doc="ODrive CAN node id (63 is the task board)"),
    Key("bus", "str", doc="the [[bus]] the board sits on"),
)
TENDONS = Section(
    "tendons",
    'One entry per tendon: NAME = { node = N, bus = "can0" } (the ODrive node id and its bus).',
    (),
    entries=TENDON_KEYS,
)
BOARDS = Section(
    "boards",
    "The ODrive settings the lab applied to every tendon board (odrivetool: axis.config.can.*, config.*).",
    (
        Key(
            "heartbeat_hz",
            "float",
            10.0,
            lo=1.0,
            hi=1000.0,
            unit="Hz",
            doc="heartbeat_msg_rate_ms = 1000 / heartbeat_hz; axis errors are seen at this rate",
        ),
        Key(
            "encoder_hz",
            "float",
            200.0,
            lo=1.0,
            hi=1000.0,
            unit="Hz",
            doc="encoder_msg_rate_ms = 1000 / encoder_hz",
        ),
        Key(
            "iq_hz",
            "float",
            0.0,
            lo=0.0,
            hi=1000.0,
            unit="Hz",
            doc="iq_msg_rate_ms = 1000 / iq_hz; 0: Get_Iq is not broadcast and *.current_mA is not offered",
        ),
        Key(
            "watchdog_timeout_s",
            "float",
            0.05,
            lo=0.0,
            hi=10.0,
            lo_open=True,
            unit="s",
            doc="axis.config.watchdog_timeout: the board disarms without a setpoint for this long",
        ),
        Key(
            "dc_bus_overvoltage_trip_v",
            "float",
            56.0,
            lo=1.0,
            hi=100.0,
            unit="V",
            doc="config.dc_bus_overvoltage_trip_level: the board disarms above it, so no encoder velocity "
            "beyond its back-EMF speed, 8.27·V / (60·Kt) turns/s, is a measurement (a sensor fault)",
        ),
    ),
)
MOTOR = Section(
    "motor",
    "Turns motor current into tendon tension: torque = Kt·I, tension = torque / spool radius.",
    (
        Key(
            "torque_constant_nm_per_a",
            "float",
            0.0276,
            lo=0.0,
            hi=10.0,
            lo_open=True,
            unit="Nm/A",
            doc="motor torque constant",
        ),
        Key(
            "spool_radius_m",
            "float",
            0.005,
            lo=0.0,
            hi=0.5,
            lo_open=True,
            unit="m",
            doc="tendon spool radius",
        ),
    ),
)
SAFETY = Section(
    "safety",
    "The rig's own limits; a policy's envelope may narrow them, never widen them or move the floor.",
    (
        Key(
            "floor_ma",
            "float",
            250.0,
            lo=0.0,
            hi=1000.0,
            lo_open=True,
            unit="mA",
            doc="the safe current (tendons taut and compliant): SAFE, arming and shutdown hold it",
        ),
        Key(
            "cap_ma",
            "float",
            1800.0,
            lo=0.0,
            hi=10_000.0,
            lo_open=True,
            unit="mA",
            doc="largest current while running (seeds: 1800 mA; the board's limit is 10 A)",
        ),
        Key(
            "slew_ma_per_tick",
            "float",
            200.0,
            lo=0.0,
            hi=10_000.0,
            lo_open=True,
            unit="mA",
            doc="largest change of a tendon's current from one rig tick to the next",
        ),
        Key(
            "encoder_max_age_periods",
            "float",
            2.0,
            lo=0.5,
            hi=100.0,
            unit="periods",
            doc="an encoder estimate older than this many rig periods (+ ½ for wake jitter) goes SAFE",
        ),
        Key(
            "heartbeat_timeout_s",
            "float",
            0.35,
            lo=0.001,
            hi=10.0,
            unit="s",
            doc="a heartbeat older than this goes SAFE (at least two heartbeat periods)",
        ),
        Key(
            "excursion_min_m",
            "float",
            -0.030,
            lo=-1.0,
            hi=1.0,
            unit="m",
            doc="tendon excursion window, low end",
        ),
        Key(
            "excursion_max_m",
            "float",
            0.030,
            lo=-1.0,
            hi=1.0,
            unit="m",
            doc="tendon excursion window, high end",
        ),
        Key(
            "arming_timeout_s",
            "float",
            1.0,
            lo=0.01,
            hi=60.0,
            unit="s",
            doc="every axis must be in closed loop with fresh sensors this soon after arming begins",
        ),
        Key(
            "frozen_encoder_frames",
            "int",
            40,
            lo=2,
            hi=100_000,
            unit="frames",
            doc="this many bit-identical encoder estimates while the axis is commanded to move go SAFE",
        ),
        Key(
            "frozen_encoder_min_change_ma",
            "float",
            100.0,
            lo=0.0,
            hi=10_000.0,
            lo_open=True,
            unit="mA",
            doc="'commanded to move': the command spanned at least this much over those frames",
        ),
    ),
)
TASK_BOARD = Section(
    "task_board",
    "The task's potentiometer board (node 63 on a tendon bus); its reading scores a run.",
    (
        Key("enabled", "bool", True, doc="read the task board"),
        Key("bus", "str", "", doc="its bus (default: the first tendon's)"),
        Key(
            "sensor",
            "str",
            "switch",
            choices=("switch", "knob"),
            doc="what it reads: the sliding switch (Switch_Position) or the rotary dimmer (Knob_Angle)",
        ),
    ),
)
# The task board each emulated model carries (an emulator whose board sends other frames than the
# daemon expects would leave the task unscored).
MODEL_SENSOR = {"finger": "switch", "hand": "knob"}
POLICY = Section(
    "policy",
    "The policy the rig starts on, and which signatures it accepts.",
    (
        Key("file", "path", None, doc="the first policy; later ones arrive by `spinal upload`"),
        Key("require_signature", "bool", False, doc="only bundles signed by a trusted key load"),
        Key("trusted_keys", "path_list", (), doc="public key files written by `spinal policy keygen`"),
    ),
)
EMULATOR = Section(
    "emulator",
    "The emulated bench this rig runs against when it is not on real boards (bench settings only: "
    "the emulator's physical constants come from its own model files).",
    (
        Key("enabled", "bool", True, doc="false: real boards (or an emulator you started yourself)"),
        Key("seed", "int", 1, lo=0, hi=2**63 - 1, doc="the emulator's random seed"),
        Key(
            "spring_k_n_per_m",
            "float",
            0.0,
            lo=0.0,
            hi=1e6,
            unit="N/m",
            doc="the switch's virtual spring (seed 000 experiment 3)",
        ),
        Key("encoder_noise_m", "float", 1.0e-6, lo=0.0, hi=1e-3, unit="m", doc="encoder noise (1 σ)"),
        Key(
            "model",
            "str",
            "finger",
            choices=tuple(MODEL_SENSOR),
            doc="the emulated bench: the index finger at the switch, or the hand (index, thumb) at the knob",
        ),
    ),
)
SECTIONS: tuple[Section, ...] = (RIG, TENDONS, BOARDS, MOTOR, SAFETY, TASK_BOARD, POLICY, EMULATOR)


@dataclass(frozen=True)
class TendonConfig:
    """A tendon, the board axis (CAN node) that drives it and the bus that board sits on."""

    name: str
    node_id: int
    bus: str


@dataclass(frozen=True)
class FingerSpec(RigSpec):
    """The finger rig as configured."""

    name: str
    kind: str
    rate_hz: float
    tendons: tuple[TendonConfig, ...]
    boards: Mapping[str, float]
    motor: Mapping[str, float]
    safety: Mapping[str, float]
    task_board_bus: str | None
    policy: PolicyConfig
    emulator: Mapping[str, Any] = field(default_factory=dict)
    task_sensor: str = "switch"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.tendons)

    @property
    def offers_current(self) -> bool:
        return self.boards["iq_hz"] > 0

    @property
    def arming_timeout_s(self) -> float:
        return float(self.safety["arming_timeout_s"])

    def signals(self) -> SignalTable:
        names = self.names
        observed = [(f"{t}.length_m", "m") for t in names] + [(f"{t}.velocity_m_s", "m/s") for t in names]
        if self.offers_current:
            observed += [(f"{t}.current_mA", "mA") for t in names]
        return SignalTable(observed, [(f"{t}.current_mA", "mA") for t in names])

    def buses(self) -> list[BusRef]:
        names = {t.bus for t in self.tendons}
        if self.task_board_bus:
            names.add(self.task_board_bus)
        return [BusRef(n, "can") for n in sorted(names)]

    def bus_usage(self, base_hz: float) -> dict[str, list[FrameFlow | SerialFlow]]:
        """A torque command per tendon per rig tick, and each board's broadcasts at its rates."""
        usage: dict[str, list[FrameFlow | SerialFlow]] = {}
        b = self.boards
        for t in self.tendons:
            flows = usage.setdefault(t.bus, [])
            flows.append(FrameFlow(f"{t.name} torque", cs.DLC[cs.Cmd.SET_INPUT_TORQUE], self.rate_hz))
            flows.append(
                FrameFlow(f"{t.name} encoder", cs.DLC[cs.Cmd.GET_ENCODER_ESTIMATES], b["encoder_hz"])
            )
            flows.append(FrameFlow(f"{t.name} heartbeat", cs.DLC[cs.Cmd.HEARTBEAT], b["heartbeat_hz"]))
            if b["iq_hz"] > 0:
                flows.append(FrameFlow(f"{t.name} Iq", cs.DLC[cs.Cmd.GET_IQ], b["iq_hz"]))
        if self.task_board_bus:
            flow = (
                FrameFlow("switch position", SWITCH_DLC, 200.0)
                if self.task_sensor == "switch"
                else FrameFlow("knob angle", KNOB_DLC, 200.0)
            )
            usage.setdefault(self.task_board_bus, []).append(flow)
        return usage

    def rig_limits(self) -> ActionLimits:
        n = len(self.tendons)
        s = self.safety
        return ActionLimits(
            names=tuple(f"{t}.current_mA" for t in self.names),
            lo=np.full(n, s["floor_ma"]),
            hi=np.full(n, s["cap_ma"]),
            slew=np.full(n, s["slew_ma_per_tick"]),
        )

    def envelope_limits(self, envelope: Mapping[str, Any]) -> ActionLimits:
        """Per-action `{min, max, slew_per_tick}` in mA; the legacy floor_ma/cap_ma/slew_ma_per_tick keys
        narrow every tendon at once. The running minimum may rise, but SAFE always holds the rig's floor."""
        env = dict(envelope)
        legacy = {k: env.pop(k) for k in LEGACY_ENVELOPE if k in env}
        if legacy:
            wildcard = {"min": "floor_ma", "max": "cap_ma", "slew_per_tick": "slew_ma_per_tick"}
            env["*"] = {new: legacy[old] for new, old in wildcard.items() if old in legacy}
        return narrow(self.rig_limits(), env, unit="mA")

    def build(self, ctx: BuildContext) -> RigRuntime:
        from spinal.firmware_host.rigs.finger.runtime import build_finger

        return build_finger(self, ctx)


def _tendons(raw: Any, where: str, bus_names: set[str]) -> tuple[TendonConfig, ...]:
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f'[{where}tendons] must map tendon names to {{ node = N, bus = "NAME" }}')
    tendons = []
    for name, spec in raw.items():
        values = read_table(f"{where}tendons.{name}", spec, TENDON_KEYS, Path("."))
        if values["bus"] not in bus_names:
            raise ConfigError(
                f"[{where}tendons.{name}] bus = {values['bus']!r}: not a [[bus]] ({sorted(bus_names)})"
            )
        tendons.append(TendonConfig(name, values["node"], values["bus"]))
    seen: dict[tuple[str, int], str] = {}
    for t in tendons:
        key = (t.bus, t.node_id)
        if key in seen:
            raise ConfigError(f"[{where}tendons] {t.name} and {seen[key]} share node {t.node_id} on {t.bus}")
        seen[key] = t.name
    return tuple(tendons)


def parse(
    table: dict[str, Any], base_dir: Path, where: str, base_hz: float, buses: Mapping[str, Any]
) -> FingerSpec:
    """Parse the finger's sections (`table` holds `rig` and the sections it owns)."""
    prefix = "" if where == "rig" else f"{where}."
    rig = read_table(where, table["rig"], RIG.keys, base_dir)
    rate = check_rate(where, rig["rate_hz"], base_hz)
    can_buses = {n for n, b in buses.items() if b.kind == "can"}
    tendons = _tendons(table.get("tendons"), prefix, can_buses)
    boards = read_table(f"{prefix}boards", table.get("boards"), BOARDS.keys, base_dir)
    motor = read_table(f"{prefix}motor", table.get("motor"), MOTOR.keys, base_dir)
    safety = read_table(f"{prefix}safety", table.get("safety"), SAFETY.keys, base_dir)
    if not safety["floor_ma"] < safety["cap_ma"]:
        raise ConfigError(
            f"[{prefix}safety] floor_ma = {safety['floor_ma']} and cap_ma = {safety['cap_ma']}: "
            "needs floor_ma < cap_ma"
        )
    if not safety["excursion_min_m"] < safety["excursion_max_m"]:
        raise ConfigError(f"[{prefix}safety] needs excursion_min_m < excursion_max_m")
    if safety["heartbeat_timeout_s"] < 2.0 / boards["heartbeat_hz"]:
        raise ConfigError(
            f"[{prefix}safety] heartbeat_timeout_s = {safety['heartbeat_timeout_s']}: must be at least two "
            f"heartbeat periods ({2.0 / boards['heartbeat_hz']:g} s at [boards] heartbeat_hz = "
            f"{boards['heartbeat_hz']:g})"
        )
    if boards["encoder_hz"] < rate:
        raise ConfigError(
            f"[{prefix}boards] encoder_hz = {boards['encoder_hz']:g}: the boards must send encoder "
            f"estimates at least at the rig's rate ({rate:g} Hz)"
        )
    if boards["watchdog_timeout_s"] <= 1.0 / rate:
        raise ConfigError(
            f"[{prefix}boards] watchdog_timeout_s = {boards['watchdog_timeout_s']}: must be longer than "
            f"one rig period ({1.0 / rate:g} s), or the boards disarm between setpoints"
        )
    tb = read_table(f"{prefix}task_board", table.get("task_board"), TASK_BOARD.keys, base_dir)
    tb_bus: str | None = None
    if tb["enabled"]:
        tb_bus = tb["bus"] or tendons[0].bus
        if tb_bus not in can_buses:
            raise ConfigError(
                f"[{prefix}task_board] bus = {tb_bus!r}: not a CAN [[bus]] ({sorted(can_buses)})"
            )
        if any(t.node_id == TASK_BOARD_NODE_ID and t.bus == tb_bus for t in tendons):
            raise ConfigError(
                f"[{prefix}task_board] node {TASK_BOARD_NODE_ID} on {tb_bus} is taken by a tendon"
            )
    pol = read_table(f"{prefix}policy", table.get("policy"), POLICY.keys, base_dir)
    if pol["require_signature"] and not pol["trusted_keys"]:
        raise ConfigError(f"[{prefix}policy] require_signature needs at least one trusted_keys entry")
    emulator = read_table(f"{prefix}emulator", table.get("emulator"), EMULATOR.keys, base_dir)
    if tb["enabled"] and emulator["enabled"] and MODEL_SENSOR[emulator["model"]] != tb["sensor"]:
        raise ConfigError(
            f"[{prefix}task_board] sensor = {tb['sensor']!r}, but the emulated {emulator['model']!r} bench's "
            f"task board reads the {MODEL_SENSOR[emulator['model']]}"
        )
    spec = FingerSpec(
        name=rig["name"],
        kind="finger",
        rate_hz=rate,
        tendons=tendons,
        boards=boards,
        motor=motor,
        safety=safety,
        task_board_bus=tb_bus,
        policy=PolicyConfig(pol["file"], pol["require_signature"], pol["trusted_keys"]),
        emulator=emulator,
        task_sensor=tb["sensor"],
    )
    _check_scaling(spec, prefix)
    return spec


def _check_scaling(spec: FingerSpec, prefix: str) -> None:
    """The cap must be representable as a finite float32 torque on the wire."""
    torque = spec.safety["cap_ma"] / 1000.0 * spec.motor["torque_constant_nm_per_a"]
    if not math.isfinite(np.float32(torque)):
        raise ConfigError(f"[{prefix}safety] cap_ma: the cap's torque {torque} Nm does not fit a float32")


__all__ = ["SECTIONS", "EnvelopeError", "FingerSpec", "TendonConfig", "parse"]
