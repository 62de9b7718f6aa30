"""The soft arm's config sections, parsed and checked: the Dynamixel bus wiring, safety, probe, task.

Seed 002 sets the limits: winches 0°-90° (10° ≈ 0.3 cm of tendon), chambers 0.9-1.7 bar while active,
proportional valves rated 0-3 bar, 50 Hz. The bus is RS-485 Dynamixel Protocol 2.0: each tick is one
Sync Write and one Sync Read, and a config whose tick does not fit its period at the configured baud
rate is refused at load time with the figure (`tick_bus_time`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spinal.firmware_host.config_schema import Key, Section, read_table
from spinal.firmware_host.envelope import ActionLimits, narrow
from spinal.firmware_host.protocols import dynamixel as dxl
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
from spinal.firmware_host.rigs.soft_arm import devices as dv
from spinal.firmware_host.transports.bus_load import FrameFlow

TENDONS: tuple[str, ...] = ("T1", "T2", "T3")
CHAMBERS: tuple[str, ...] = ("P1", "P2", "P3")
ACTIONS: tuple[tuple[str, str], ...] = (
    *((f"{t}.angle_deg", "deg") for t in TENDONS),
    *((f"{c}.pressure_bar", "bar") for c in CHAMBERS),
)
# Baud Rate (8) values of the X series: a bus runs at one of these.
DYNAMIXEL_BAUDS = (9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)

RIG = Section(
    "rig",
    "Which rig this is.",
    (
        Key("kind", "str", doc='"soft_arm"'),
        Key("name", "str", "soft_arm", doc="the rig's name in telemetry, status and multi-rig configs"),
        Key("rate_hz", "float", 50.0, unit="Hz", doc="the rig's loop rate (a divisor of [loop] base_hz)"),
    ),
)
DYNAMIXEL = Section(
    "dynamixel",
    "The RS-485 bus (Dynamixel Protocol 2.0): which serial [[bus]] and which ids; its baud rate is that "
    "[[bus]]'s baud. At arming the daemon pings every device, reads model numbers, and writes the return "
    "delay and status return level below where a device differs.",
    (
        Key("bus", "str", doc="the serial [[bus]] the devices share"),
        Key("servo_ids", "int_list", (1, 2, 3), doc="winch servos of T1, T2, T3"),
        Key("valve_ids", "int_list", (11, 12, 13), doc="valve controllers of P1, P2, P3"),
        Key("tracker_id", "int", 20, lo=0, hi=dxl.MAX_ID, doc="tip position tracker"),
        Key("probe_id", "int", 21, lo=0, hi=dxl.MAX_ID, doc="force probe"),
        Key("probe", "bool", True, doc="the force probe is on the bus (read each tick)"),
        Key(
            "return_delay_us",
            "int",
            500,
            lo=0,
            hi=508,
            unit="µs",
            doc="Return Delay Time (9) the devices must have, in 2 µs steps (factory 500 µs)",
        ),
        Key(
            "status_return_level",
            "int",
            1,
            choices=(1, 2),
            doc="Status Return Level (68): 1 answers reads only (the daemon's writes are broadcast), 2 all",
        ),
        Key(
            "servo_models",
            "int_list",
            (dv.XM430_W350_MODEL,),
            doc="model numbers a winch servo may report (XM430-W350: 1020)",
        ),
    ),
)
SAFETY = Section(
    "safety",
    "The rig's own limits; a policy's envelope may narrow them, never widen them. Any fault vents every "
    "chamber (Goal Pressure 0, Vent 1) and holds the winches where they were last commanded.",
    (
        Key("min_bar", "float", 0.9, lo=0.0, hi=3.0, unit="bar", doc="lowest chamber pressure while active"),
        Key("max_bar", "float", 1.7, lo=0.0, hi=3.0, unit="bar", doc="highest chamber pressure while active"),
        Key(
            "valve_cap_bar",
            "float",
            3.0,
            lo=0.0,
            hi=3.0,
            lo_open=True,
            unit="bar",
            doc="the valves' rated output: nothing above it is ever encoded (K8P valves: 0-3 bar)",
        ),
        Key(
            "pressure_slew_bar_per_tick",
            "float",
            0.1,
            lo=0.0,
            hi=3.0,
            lo_open=True,
            unit="bar",
            doc="largest change of a chamber's pressure command from one rig tick to the next",
        ),
        Key("min_deg", "float", 0.0, lo=0.0, hi=90.0, unit="deg", doc="lowest winch angle"),
        Key("max_deg", "float", 90.0, lo=0.0, hi=90.0, unit="deg", doc="highest winch angle (the winch's)"),
        Key(
            "servo_slew_deg_per_tick",
            "float",
            15.0,
            lo=0.0,
            hi=90.0,
            lo_open=True,
            unit="deg",
            doc="largest change of a winch's angle command from one rig tick to the next",
        ),
        Key(
            "over_pressure_bar",
            "float",
            2.0,
            lo=0.0,
            hi=6.0,
            lo_open=True,
            unit="bar",
            doc="a chamber reading above this vents every chamber",
        ),
        Key(
            "max_missed_ticks",
            "int",
            2,
            lo=1,
            hi=50,
            unit="ticks",
            doc="a device that has not answered this many Sync Reads in a row vents and holds",
        ),
        Key(
            "arming_timeout_s",
            "float",
            1.0,
            lo=0.1,
            hi=60.0,
            unit="s",
            doc="start-up done and every device answering this soon after arming begins",
        ),
    ),
)
PROBE = Section(
    "probe",
    "The stiffness measurement (seed 002 V-B, V-C): the probe pushes the tip and the force at the depth "
    "over the depth is the stiffness.",
    (
        Key(
            "push_at_s",
            "float",
            0.0,
            lo=0.0,
            hi=3600.0,
            unit="s",
            doc="push this long after running begins (0: never; the probe's goal stays at 0)",
        ),
        Key("axis", "str", "axial", choices=dv.PROBE_AXES, doc="push along the tip's axis or across it"),
        Key("depth_mm", "float", 10.0, lo=0.0, hi=30.0, lo_open=True, unit="mm", doc="push depth (1 cm)"),
    ),
)
TASK = Section(
    "task",
    "What a run is scored against (seed 002 V-D): a tip target and a stiffness target, each optional.",
    (
        Key("target_x_mm", "float", None, lo=-1000.0, hi=1000.0, unit="mm", doc="tip target, x"),
        Key("target_y_mm", "float", None, lo=-1000.0, hi=1000.0, unit="mm", doc="tip target, y"),
        Key("target_z_mm", "float", None, lo=-1000.0, hi=1000.0, unit="mm", doc="tip target, z"),
        Key(
            "target_stiffness_n_per_cm",
            "float",
            None,
            lo=0.0,
            hi=100.0,
            unit="N/cm",
            doc="stiffness target (needs [probe] push_at_s)",
        ),
        Key("position_tolerance_mm", "float", 1.5, lo=0.0, hi=100.0, lo_open=True, unit="mm", doc="reached"),
        Key(
            "stiffness_tolerance_n_per_cm",
            "float",
            0.2,
            lo=0.0,
            hi=10.0,
            lo_open=True,
            unit="N/cm",
            doc="reached",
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
    "The emulated bench this rig runs against when it is not on real devices (bench settings only: "
    "the module's physics come from its own model file).",
    (
        Key("enabled", "bool", True, doc="false: real devices (or an emulator you started yourself)"),
        Key("seed", "int", 1, lo=0, hi=2**63 - 1, doc="the emulator's random seed (tendon build spread)"),
        Key("tracker_noise_mm", "float", 0.05, lo=0.0, hi=10.0, unit="mm", doc="tracker noise (1 σ)"),
    ),
)
SECTIONS: tuple[Section, ...] = (RIG, DYNAMIXEL, SAFETY, PROBE, TASK, POLICY, EMULATOR)


@dataclass(frozen=True)
class SoftArmSpec(RigSpec):
    """The soft arm as configured."""

    name: str
    kind: str
    rate_hz: float
    dynamixel: Mapping[str, Any]
    baud: int
    safety: Mapping[str, float]
    probe: Mapping[str, Any]
    task: Mapping[str, Any]
    policy: PolicyConfig
    emulator: Mapping[str, Any] = field(default_factory=dict)

    # -- the devices ---------------------------------------------------------------------------

    @property
    def devices(self) -> tuple[dv.Device, ...]:
        """Servos, valves, tracker, then the probe if there is one: the Sync Read's order."""
        d = self.dynamixel
        out = [dv.Device(t, i, dv.SERVO) for t, i in zip(TENDONS, d["servo_ids"], strict=True)]
        out += [dv.Device(c, i, dv.VALVE) for c, i in zip(CHAMBERS, d["valve_ids"], strict=True)]
        out.append(dv.Device("tracker", d["tracker_id"], dv.TRACKER))
        if d["probe"]:
            out.append(dv.Device("probe", d["probe_id"], dv.PROBE))
        return tuple(out)

    @property
    def pushes(self) -> bool:
        """Whether the probe is driven (its goal joins the tick's Sync Write)."""
        return bool(self.dynamixel["probe"] and self.probe["push_at_s"] > 0)

    @property
    def write_devices(self) -> tuple[dv.Device, ...]:
        """The tick's Sync Write: the six actuators, and the probe when it pushes."""
        return tuple(
            d for d in self.devices if d.role in (dv.SERVO, dv.VALVE) or (d.role == dv.PROBE and self.pushes)
        )

    @property
    def arming_timeout_s(self) -> float:
        return float(self.safety["arming_timeout_s"])

    # -- signals and limits ------------------------------------------------------------------------

    def signals(self) -> SignalTable:
        observed = [
            *((f"{t}.angle_deg", "deg") for t in TENDONS),
            *((f"{c}.pressure_bar", "bar") for c in CHAMBERS),
            ("tip.x_mm", "mm"),
            ("tip.y_mm", "mm"),
            ("tip.z_mm", "mm"),
        ]
        if self.dynamixel["probe"]:
            observed += [("probe.force_N", "N"), ("probe.displacement_mm", "mm")]
        supervised = [(f"{c}.vent", "bool") for c in CHAMBERS]
        if self.pushes:
            supervised.append(("probe.goal_mm", "mm"))
        return SignalTable(observed, ACTIONS, supervised)

    def buses(self) -> list[BusRef]:
        return [BusRef(self.dynamixel["bus"], "serial")]

    def tick_bus_time(self) -> dxl.TickBusTime:
        """One Sync Write and one Sync Read with every reply and return delay, worst-case stuffing."""
        return dxl.tick_bus_time(
            baud=self.baud,
            period_s=1.0 / self.rate_hz,
            write_ids=len(self.write_devices),
            write_size=dv.GOAL_SIZE,
            read_ids=len(self.devices),
            read_size=dv.PRESENT_SIZE,
            return_delays_s=self.dynamixel["return_delay_us"] * 1e-6,
        )

    def one_shot_bytes(self) -> int:
        """The most a tick's one-shot packets add (entering SAFE, e-stop or disarm), worst-case stuffed."""
        actuators = sum(1 for d in self.devices if d.role != dv.TRACKER)
        valves = len(CHAMBERS)

        def sync_write(n: int, size: int) -> int:
            return dxl.PREFIX_BYTES + dxl.worst_case_stuffed(1 + 4 + n * (1 + size)) + dxl.CRC_BYTES

        return sync_write(actuators, 1) + sync_write(valves, 1)

    def bus_usage(self, base_hz: float) -> dict[str, list[FrameFlow | SerialFlow]]:
        t = self.tick_bus_time()
        return {
            self.dynamixel["bus"]: [
                SerialFlow("Sync Write + Sync Read and replies", t.tx_bytes + t.rx_bytes, t.return_delay_s),
                SerialFlow("one-shot safe / e-stop / disarm packets", self.one_shot_bytes()),
            ]
        }

    def rig_limits(self) -> ActionLimits:
        s = self.safety
        n = len(TENDONS)
        return ActionLimits(
            names=tuple(name for name, _ in ACTIONS),
            lo=np.array([s["min_deg"]] * n + [s["min_bar"]] * n),
            hi=np.array([s["max_deg"]] * n + [s["max_bar"]] * n),
            slew=np.array([s["servo_slew_deg_per_tick"]] * n + [s["pressure_slew_bar_per_tick"]] * n),
        )

    def envelope_limits(self, envelope: Mapping[str, Any]) -> ActionLimits:
        """Per-action `{min, max, slew_per_tick}` in the action's unit (deg or bar)."""
        return narrow(self.rig_limits(), envelope)

    def build(self, ctx: BuildContext) -> RigRuntime:
        from spinal.firmware_host.rigs import build_runtime

        return build_runtime(self, ctx)


def _ids(where: str, d: Mapping[str, Any]) -> None:
    for key, n in (("servo_ids", len(TENDONS)), ("valve_ids", len(CHAMBERS))):
        ids = d[key]
        if len(ids) != n or any(not 0 <= i <= dxl.MAX_ID for i in ids):
            raise ConfigError(f"[{where}] {key} = {list(ids)}: must be {n} ids in 0..{dxl.MAX_ID}")
    used = [*d["servo_ids"], *d["valve_ids"], d["tracker_id"], d["probe_id"]]  # an unread probe is there too
    if len(set(used)) != len(used):
        raise ConfigError(f"[{where}] ids {used}: every device needs its own id")
    if d["return_delay_us"] % dv.RETURN_DELAY_UNIT_US:
        raise ConfigError(
            f"[{where}] return_delay_us = {d['return_delay_us']}: Return Delay Time counts 2 µs steps"
        )
    if not d["servo_models"]:
        raise ConfigError(f"[{where}] servo_models must name at least one model number")


def _safety(where: str, s: Mapping[str, float]) -> None:
    if not s["min_bar"] < s["max_bar"] <= s["valve_cap_bar"]:
        raise ConfigError(
            f"[{where}] min_bar = {s['min_bar']}, max_bar = {s['max_bar']}, valve_cap_bar = "
            f"{s['valve_cap_bar']}: needs min_bar < max_bar <= valve_cap_bar"
        )
    if not s["max_bar"] < s["over_pressure_bar"]:
        raise ConfigError(
            f"[{where}] over_pressure_bar = {s['over_pressure_bar']}: must be above max_bar = {s['max_bar']}"
        )
    if not s["min_deg"] < s["max_deg"]:
        raise ConfigError(f"[{where}] needs min_deg < max_deg")


def parse(
    table: dict[str, Any], base_dir: Path, where: str, base_hz: float, buses: Mapping[str, Any]
) -> SoftArmSpec:
    """Parse the soft arm's sections (`table` holds `rig` and the sections it owns)."""
    prefix = "" if where == "rig" else f"{where}."
    rig = read_table(where, table["rig"], RIG.keys, base_dir)
    rate = check_rate(where, rig["rate_hz"], base_hz)
    d = read_table(f"{prefix}dynamixel", table.get("dynamixel"), DYNAMIXEL.keys, base_dir)
    bus = buses.get(d["bus"])
    serial = sorted(n for n, b in buses.items() if b.kind == "serial")
    if bus is None or bus.kind != "serial":
        raise ConfigError(f"[{prefix}dynamixel] bus = {d['bus']!r}: not a serial [[bus]] ({serial})")
    if bus.baud not in DYNAMIXEL_BAUDS:
        raise ConfigError(
            f"[[bus]] {d['bus']!r} baud = {bus.baud}: Dynamixel devices run at one of {list(DYNAMIXEL_BAUDS)}"
        )
    _ids(f"{prefix}dynamixel", d)
    safety = read_table(f"{prefix}safety", table.get("safety"), SAFETY.keys, base_dir)
    _safety(f"{prefix}safety", safety)
    probe = read_table(f"{prefix}probe", table.get("probe"), PROBE.keys, base_dir)
    if probe["push_at_s"] > 0 and not d["probe"]:
        raise ConfigError(f"[{prefix}probe] push_at_s = {probe['push_at_s']}: [dynamixel] probe is false")
    task = read_table(f"{prefix}task", table.get("task"), TASK.keys, base_dir)
    given = [task[f"target_{a}_mm"] is not None for a in "xyz"]
    if any(given) and not all(given):
        raise ConfigError(f"[{prefix}task] give all of target_x_mm, target_y_mm, target_z_mm or none")
    if task["target_stiffness_n_per_cm"] is not None and probe["push_at_s"] <= 0:
        raise ConfigError(f"[{prefix}task] target_stiffness_n_per_cm needs [probe] push_at_s > 0")
    pol = read_table(f"{prefix}policy", table.get("policy"), POLICY.keys, base_dir)
    if pol["require_signature"] and not pol["trusted_keys"]:
        raise ConfigError(f"[{prefix}policy] require_signature needs at least one trusted_keys entry")
    emulator = read_table(f"{prefix}emulator", table.get("emulator"), EMULATOR.keys, base_dir)
    spec = SoftArmSpec(
        name=rig["name"],
        kind="soft_arm",
        rate_hz=rate,
        dynamixel=d,
        baud=bus.baud,
        safety=safety,
        probe=probe,
        task=task,
        policy=PolicyConfig(pol["file"], pol["require_signature"], pol["trusted_keys"]),
        emulator=emulator,
    )
    t = spec.tick_bus_time()
    one_shot_s = dxl.wire_time_s(spec.one_shot_bytes(), bus.baud)
    if t.total_s + one_shot_s > t.period_s:
        raise ConfigError(
            f"[{prefix}dynamixel] the tick does not fit the bus: {t.describe()}, plus "
            f"{one_shot_s * 1e3:.3f} ms on a tick that goes safe; raise the [[bus]] {d['bus']!r} baud, "
            "lower return_delay_us, or lower [rig] rate_hz"
        )
    return spec


__all__ = ["ACTIONS", "CHAMBERS", "SECTIONS", "TENDONS", "SoftArmSpec", "parse"]
