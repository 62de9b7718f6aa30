"""The pendulum's config sections, parsed and checked: its ODrive axis, its limits, policy and bench."""

from __future__ import annotations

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
    PolicyConfig,
    RigRuntime,
    RigSpec,
    SerialFlow,
    SignalTable,
    check_rate,
)
from spinal.firmware_host.transports.bus_load import FrameFlow

KIND = "pendulum"
ANGLE, VELOCITY, TORQUE = "joint.angle_rad", "joint.velocity_rad_s", "joint.torque_nm"
OBSERVED = ((ANGLE, "rad"), (VELOCITY, "rad/s"))
ACTUATED = ((TORQUE, "Nm"),)

RIG = Section(
    "rig",
    "Which rig this is.",
    (
        Key("kind", "str", doc='"pendulum"'),
        Key("name", "str", "pendulum", doc="the rig's name in telemetry and status"),
        Key("rate_hz", "float", 100.0, lo=0.0, hi=1000.0, lo_open=True, unit="Hz", doc="the rig's loop rate"),
    ),
)
AXIS = Section(
    "axis",
    "The ODrive axis that drives the joint, and the CAN settings the lab applied to it (odrivetool).",
    (
        Key("bus", "str", doc="the CAN [[bus]] the board sits on"),
        Key("node", "int", 1, lo=0, hi=62, doc="its CAN node id"),
        Key(
            "heartbeat_hz",
            "float",
            20.0,
            lo=1.0,
            hi=1000.0,
            unit="Hz",
            doc="heartbeat_msg_rate_ms = 1000 / this",
        ),
        Key(
            "encoder_hz",
            "float",
            100.0,
            lo=1.0,
            hi=1000.0,
            unit="Hz",
            doc="encoder_msg_rate_ms = 1000 / this",
        ),
        Key(
            "watchdog_timeout_s",
            "float",
            0.1,
            lo=0.0,
            hi=10.0,
            lo_open=True,
            unit="s",
            doc="axis.config.watchdog_timeout: the board disarms without a setpoint for this long",
        ),
    ),
)
SAFETY = Section(
    "safety",
    "The pendulum's own limits; a policy's envelope may narrow them, never widen them.",
    (
        Key("torque_cap_nm", "float", 0.5, lo=0.0, hi=10.0, lo_open=True, unit="Nm", doc="largest |torque|"),
        Key(
            "slew_nm_per_tick",
            "float",
            0.05,
            lo=0.0,
            hi=10.0,
            lo_open=True,
            unit="Nm",
            doc="largest change of the torque from one rig tick to the next",
        ),
        Key("angle_min_rad", "float", -1.5, lo=-3.2, hi=3.2, unit="rad", doc="angle window, low end"),
        Key("angle_max_rad", "float", 1.5, lo=-3.2, hi=3.2, unit="rad", doc="angle window, high end"),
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
            0.25,
            lo=0.001,
            hi=10.0,
            unit="s",
            doc="an older heartbeat goes SAFE",
        ),
        Key(
            "arming_timeout_s",
            "float",
            1.0,
            lo=0.01,
            hi=60.0,
            unit="s",
            doc="closed loop this soon after arming",
        ),
    ),
)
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
    "The emulated bench (the MuJoCo pendulum behind an emulated ODrive): bench settings only.",
    (
        Key("enabled", "bool", True, doc="false: a real board (or an emulator you started yourself)"),
        Key("seed", "int", 1, lo=0, hi=2**63 - 1, doc="the emulator's random seed"),
        Key("encoder_noise_rad", "float", 2.0e-4, lo=0.0, hi=0.1, unit="rad", doc="encoder noise (1 σ)"),
        Key("start_angle_rad", "float", 0.0, lo=-1.0, hi=1.0, unit="rad", doc="where the bench starts"),
    ),
)
SECTIONS: tuple[Section, ...] = (RIG, AXIS, SAFETY, POLICY, EMULATOR)


@dataclass(frozen=True)
class PendulumSpec(RigSpec):
    """The pendulum as configured."""

    name: str
    kind: str
    rate_hz: float
    axis: Mapping[str, Any]
    safety: Mapping[str, float]
    policy: PolicyConfig
    emulator: Mapping[str, Any] = field(default_factory=dict)

    @property
    def arming_timeout_s(self) -> float:
        return float(self.safety["arming_timeout_s"])

    def signals(self) -> SignalTable:
        return SignalTable(OBSERVED, ACTUATED)

    def buses(self) -> list[BusRef]:
        return [BusRef(self.axis["bus"], "can")]

    def bus_usage(self, base_hz: float) -> dict[str, list[FrameFlow | SerialFlow]]:
        a = self.axis
        return {
            a["bus"]: [
                FrameFlow("torque", cs.DLC[cs.Cmd.SET_INPUT_TORQUE], self.rate_hz),
                FrameFlow("encoder", cs.DLC[cs.Cmd.GET_ENCODER_ESTIMATES], a["encoder_hz"]),
                FrameFlow("heartbeat", cs.DLC[cs.Cmd.HEARTBEAT], a["heartbeat_hz"]),
            ]
        }

    def rig_limits(self) -> ActionLimits:
        cap = self.safety["torque_cap_nm"]
        return ActionLimits(
            (TORQUE,), np.array([-cap]), np.array([cap]), np.array([self.safety["slew_nm_per_tick"]])
        )

    def envelope_limits(self, envelope: Mapping[str, Any]) -> ActionLimits:
        return narrow(self.rig_limits(), envelope, unit="Nm")

    def build(self, ctx: BuildContext) -> RigRuntime:
        from spinal.firmware_host.rigs import build_runtime

        return build_runtime(self, ctx)


def parse(
    table: dict[str, Any], base_dir: Path, where: str, base_hz: float, buses: Mapping[str, Any]
) -> PendulumSpec:
    """Parse the pendulum's sections (`table` holds `rig` and the sections it owns)."""
    prefix = "" if where == "rig" else f"{where}."
    rig = read_table(where, table["rig"], RIG.keys, base_dir)
    rate = check_rate(where, rig["rate_hz"], base_hz)
    axis = read_table(f"{prefix}axis", table.get("axis"), AXIS.keys, base_dir)
    can_buses = sorted(n for n, b in buses.items() if b.kind == "can")
    if axis["bus"] not in can_buses:
        raise ConfigError(f"[{prefix}axis] bus = {axis['bus']!r}: not a CAN [[bus]] ({can_buses})")
    if axis["encoder_hz"] < rate:
        raise ConfigError(
            f"[{prefix}axis] encoder_hz = {axis['encoder_hz']:g}: below the rig's rate ({rate:g} Hz)"
        )
    if axis["watchdog_timeout_s"] <= 1.0 / rate:
        raise ConfigError(
            f"[{prefix}axis] watchdog_timeout_s = {axis['watchdog_timeout_s']}: not above one rig period"
        )
    safety = read_table(f"{prefix}safety", table.get("safety"), SAFETY.keys, base_dir)
    if not safety["angle_min_rad"] < 0.0 < safety["angle_max_rad"]:
        raise ConfigError(
            f"[{prefix}safety] needs angle_min_rad < 0 < angle_max_rad (the pendulum hangs at 0)"
        )
    if safety["heartbeat_timeout_s"] < 2.0 / axis["heartbeat_hz"]:
        raise ConfigError(f"[{prefix}safety] heartbeat_timeout_s: must be at least two heartbeat periods")
    pol = read_table(f"{prefix}policy", table.get("policy"), POLICY.keys, base_dir)
    if pol["require_signature"] and not pol["trusted_keys"]:
        raise ConfigError(f"[{prefix}policy] require_signature needs at least one trusted_keys entry")
    emulator = read_table(f"{prefix}emulator", table.get("emulator"), EMULATOR.keys, base_dir)
    return PendulumSpec(
        name=rig["name"],
        kind=KIND,
        rate_hz=rate,
        axis=axis,
        safety=safety,
        policy=PolicyConfig(pol["file"], pol["require_signature"], pol["trusted_keys"]),
        emulator=emulator,
    )
