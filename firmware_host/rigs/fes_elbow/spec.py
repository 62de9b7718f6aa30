"""The FES elbow rig's config sections, parsed and checked: subject, stimulator, exoskeleton, safety.

The rig of "Does Reinforcement Learning outperform PID in the control of FES-induced elbow
flex-extension?" and "An upper limb Functional Electrical Stimulation controller based on
Reinforcement Learning: A feasibility case study": a ScienceMode 4 stimulator (biceps and triceps
channels) on a serial port and a CANopen exoskeleton board (elbow goniometer, three brakes) on CAN,
I/O at 25 Hz, elbow range 50°–180°, a 2 s repetition, and the brake that locks the elbow once it is
within 2° of the target with no velocity. The subject's currents are the caps a lab calibrated.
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
from spinal.firmware_host.protocols import sciencemode4 as sm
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
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex
from spinal.firmware_host.transports.bus_load import SERIAL_BITS_PER_BYTE, FrameFlow

CHANNELS: tuple[str, ...] = ("biceps", "triceps")
BRAKES: tuple[str, ...] = ex.BRAKES
# A P24-class stimulator's own ceiling (its sheet: 0–130 mA); no subject cap may lie above it.
DEVICE_MAX_CURRENT_MA = 130.0

OBSERVED: tuple[tuple[str, str], ...] = (
    ("elbow.angle_deg", "deg"),
    ("elbow.velocity_deg_s", "deg/s"),
    ("elbow.acceleration_deg_s2", "deg/s^2"),
    *((f"{b}.brake_engaged", "bool") for b in BRAKES),
)
ACTUATED: tuple[tuple[str, str], ...] = tuple(
    s for ch in CHANNELS for s in ((f"{ch}.current_mA", "mA"), (f"{ch}.pulse_width_us", "us"))
)
SUPERVISED: tuple[tuple[str, str], ...] = tuple((f"{b}.brake", "bool") for b in BRAKES)
ENVELOPE_FLAGS = ("co_stimulation",)

RIG = Section(
    "rig",
    "Which rig this is.",
    (
        Key("kind", "str", doc='"fes_elbow"'),
        Key("name", "str", "fes", doc="the rig's name in telemetry, status and multi-rig configs"),
        Key("rate_hz", "float", 25.0, unit="Hz", doc="the rig's I/O rate (the papers: 25 Hz)"),
    ),
)
SUBJECT = Section(
    "subject",
    "The subject on the rig: the task and the stimulation the lab calibrated (seed tables' cur1, cur2).",
    (
        Key("number", "int", 1, lo=1, hi=99, doc="the subject's number (the emulator's subject by default)"),
        Key("target_deg", "float", lo=50.0, hi=180.0, unit="deg", doc="the target elbow angle φᵗ"),
        Key("rest_deg", "float", lo=50.0, hi=180.0, unit="deg", doc="the relaxed elbow angle φs"),
        Key(
            "biceps_current_max_ma",
            "float",
            lo=0.0,
            hi=DEVICE_MAX_CURRENT_MA,
            lo_open=True,
            unit="mA",
            doc="the largest biceps current (the subject's calibrated cur1; the device's limit is 130 mA)",
        ),
        Key(
            "triceps_current_max_ma",
            "float",
            lo=0.0,
            hi=DEVICE_MAX_CURRENT_MA,
            lo_open=True,
            unit="mA",
            doc="the largest triceps current (cur2)",
        ),
        Key(
            "pulse_width_max_us",
            "float",
            500.0,
            lo=0.0,
            hi=float(sm.MAX_POINT_DURATION_US),
            lo_open=True,
            unit="µs",
            doc="the largest pulse width on either channel",
        ),
    ),
)
STIMULATOR = Section(
    "stimulator",
    "The ScienceMode 4 stimulator on a serial [[bus]]: which channel drives which muscle.",
    (
        Key("bus", "str", doc="its serial [[bus]]"),
        Key(
            "biceps_channel", "int", 0, lo=0, hi=3, doc="channel of the biceps electrodes (0 red, 1 blue, …)"
        ),
        Key("triceps_channel", "int", 1, lo=0, hi=3, doc="channel of the triceps electrodes"),
        Key("connector", "int", 0, lo=0, hi=1, doc="connector of both channels (0 yellow, 1 green)"),
        Key(
            "interphase_gap_us",
            "int",
            sm.DEFAULT_INTERPHASE_GAP_US,
            lo=0,
            hi=sm.MAX_POINT_DURATION_US,
            unit="µs",
            doc="pause between the two phases of each biphasic pulse",
        ),
        Key(
            "ack_timeout_s",
            "float",
            0.04,
            lo=0.001,
            hi=1.0,
            unit="s",
            doc="every packet's acknowledgement must arrive this soon (else SAFE)",
        ),
    ),
)
EXOSKELETON = Section(
    "exoskeleton",
    "The CANopen exoskeleton board (goniometer, brakes) on a CAN [[bus]], and the host's own node.",
    (
        Key("bus", "str", doc="its CAN [[bus]]"),
        Key("node_id", "int", ex.DEFAULT_NODE_ID, lo=1, hi=127, doc="the board's CANopen node id"),
        Key("host_node_id", "int", ex.HOST_NODE_ID, lo=1, hi=127, doc="the daemon's node id (its heartbeat)"),
        Key(
            "heartbeat_ms",
            "int",
            ex.PRODUCER_HEARTBEAT_MS,
            lo=10,
            hi=10_000,
            unit="ms",
            doc="the board's heartbeat period (written to 0x1017 at start-up)",
        ),
        Key(
            "host_heartbeat_ms",
            "int",
            40,
            lo=10,
            hi=10_000,
            unit="ms",
            doc="the daemon's heartbeat period (a whole number of rig periods)",
        ),
        Key(
            "consumer_heartbeat_ms",
            "int",
            ex.CONSUMER_HEARTBEAT_MS,
            lo=10,
            hi=0xFFFF,
            unit="ms",
            doc="the board engages its brakes when the daemon's heartbeat is silent this long (0x1016)",
        ),
        Key(
            "sdo_timeout_s",
            "float",
            0.1,
            lo=0.001,
            hi=5.0,
            unit="s",
            doc="start-up: each SDO answer and the boot-up must arrive this soon",
        ),
    ),
)
SAFETY = Section(
    "safety",
    "The rig's own limits: each one reached means stimulation off and every brake on, on that tick.",
    (
        Key("angle_min_deg", "float", 50.0, lo=0.0, hi=180.0, unit="deg", doc="elbow range, flexed end"),
        Key("angle_max_deg", "float", 180.0, lo=0.0, hi=200.0, unit="deg", doc="elbow range, straight end"),
        Key(
            "goniometer_max_age_periods",
            "float",
            0.0,
            lo=0.0,
            hi=100.0,
            unit="periods",
            doc="an angle older than this many rig periods (+ ½ for wake jitter) goes SAFE; 0: every tick "
            "must bring the reading that answers the last tick's SYNC",
        ),
        Key(
            "goniometer_still_pulses",
            "int",
            10,
            lo=1,
            hi=100_000,
            unit="pulses",
            doc="this many pulses that should move the elbow, with the angle not changing, go SAFE (stuck)",
        ),
        Key(
            "moving_pulse_charge",
            "float",
            0.5,
            lo=0.0,
            hi=1.0,
            lo_open=True,
            doc="a pulse on one channel alone with at least this share of the subject's largest charge "
            "(current cap × pulse_width_max_us) should move the elbow",
        ),
        Key(
            "episode_timeout_s",
            "float",
            2.0,
            lo=0.04,
            hi=3600.0,
            unit="s",
            doc="a repetition not settled this long after running began goes SAFE (the papers: 2 s)",
        ),
        Key(
            "min_pulse_interval_s",
            "float",
            0.04,
            lo=0.0,
            hi=10.0,
            lo_open=True,
            unit="s",
            doc="at most one pulse per channel per this long (one per 40 ms step)",
        ),
        Key(
            "max_pulses_per_minute",
            "int",
            750,
            lo=1,
            hi=100_000,
            doc="per channel, over any 60 s (our choice: half of continuous 25 Hz)",
        ),
        Key(
            "allow_co_stimulation",
            "bool",
            True,
            doc="biceps and triceps may pulse on one tick, if the policy's envelope also says so",
        ),
        Key(
            "brake_tolerance_deg",
            "float",
            2.0,
            lo=0.0,
            hi=90.0,
            lo_open=True,
            unit="deg",
            doc="brake trigger: |φ − φᵗ| below this …",
        ),
        Key(
            "brake_velocity_deg_s",
            "float",
            5.0,
            lo=0.0,
            hi=1000.0,
            lo_open=True,
            unit="deg/s",
            doc="… with |φ̇| below this: brake on, stimulation off; that tick is the setting time",
        ),
        Key(
            "arming_timeout_s",
            "float",
            1.0,
            lo=0.04,
            hi=60.0,
            unit="s",
            doc="both devices must be started, the board operational and the angle fresh this soon",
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
    "The emulated bench this rig runs against when it is not on real devices (the emulator's arm, "
    "muscles and subjects come from its own model files, never from this config).",
    (
        Key("enabled", "bool", True, doc="false: real devices (or an emulator you started yourself)"),
        Key("seed", "int", 1, lo=0, hi=2**63 - 1, doc="the emulator's random seed"),
        Key("subject", "int", None, lo=1, hi=99, doc="the emulated subject (default: [subject] number)"),
    ),
)
SECTIONS: tuple[Section, ...] = (RIG, SUBJECT, STIMULATOR, EXOSKELETON, SAFETY, POLICY, EMULATOR)


@dataclass(frozen=True)
class FesLimits:
    """What a policy may ask: per-action [0, max] in the action's unit, and whether it may co-stimulate."""

    actions: ActionLimits
    co_stimulation: bool

    @property
    def lo(self) -> np.ndarray:
        """Per-action lowest values, in the actuated signals' order (what a shadow comparison clamps to)."""
        return self.actions.lo

    @property
    def hi(self) -> np.ndarray:
        return self.actions.hi

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            n: {"min": float(lo), "max": float(hi)}
            for n, lo, hi in zip(self.actions.names, self.actions.lo, self.actions.hi, strict=True)
        }
        out["co_stimulation"] = self.co_stimulation
        return out


@dataclass(frozen=True)
class FesSpec(RigSpec):
    """The FES elbow rig as configured."""

    name: str
    kind: str
    rate_hz: float
    subject: Mapping[str, Any]
    stimulator: Mapping[str, Any]
    exoskeleton: Mapping[str, Any]
    safety: Mapping[str, Any]
    policy: PolicyConfig
    emulator: Mapping[str, Any] = field(default_factory=dict)
    stimulator_baud: int = sm.DEFAULT_BAUD  # the stimulator bus's, for its 8N2 bus budget

    @property
    def arming_timeout_s(self) -> float:
        return float(self.safety["arming_timeout_s"])

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)

    @property
    def channel_numbers(self) -> dict[str, int]:
        """Stimulator channel of each muscle."""
        return {ch: int(self.stimulator[f"{ch}_channel"]) for ch in CHANNELS}

    @property
    def emulated_subject(self) -> int:
        chosen = self.emulator.get("subject")
        return int(chosen if chosen is not None else self.subject["number"])

    def signals(self) -> SignalTable:
        return SignalTable(OBSERVED, ACTUATED, SUPERVISED)

    def buses(self) -> list[BusRef]:
        return [BusRef(self.stimulator["bus"], "serial"), BusRef(self.exoskeleton["bus"], "can")]

    def serial_flow(self) -> SerialFlow:
        """Worst case per tick: a pulse on each channel and both acknowledgements, every byte stuffed.
        ScienceMode 4 runs 8N2 (11 bits a byte); the bus budget counts 8N1, the extra bit is added."""
        n = sm.serial_bytes_per_tick(len(CHANNELS))
        extra = n * (sm.BITS_PER_CHAR - SERIAL_BITS_PER_BYTE) / self.stimulator_baud
        return SerialFlow("channel configs and acks", float(n), extra)

    def bus_usage(self, base_hz: float) -> dict[str, list[FrameFlow | SerialFlow]]:
        e = self.exoskeleton
        can: list[FrameFlow | SerialFlow] = [
            FrameFlow("SYNC", 0, self.rate_hz),
            FrameFlow("TPDO1 angle, velocity, brakes (one per SYNC)", ex.TPDO1.size, self.rate_hz),
            FrameFlow("RPDO1 brake commands", ex.RPDO1.size, self.rate_hz),
            FrameFlow("board heartbeat", 1, 1000.0 / e["heartbeat_ms"]),
            FrameFlow("host heartbeat", 1, 1000.0 / e["host_heartbeat_ms"]),
        ]
        return {self.stimulator["bus"]: [self.serial_flow()], e["bus"]: can}

    def rig_limits(self) -> FesLimits:
        s = self.subject
        hi = []
        for ch in CHANNELS:
            hi += [s[f"{ch}_current_max_ma"], s["pulse_width_max_us"]]
        names = tuple(name for name, _ in ACTUATED)
        return FesLimits(
            ActionLimits(
                names, np.zeros(len(names)), np.array(hi, dtype=float), np.full(len(names), math.inf)
            ),
            bool(self.safety["allow_co_stimulation"]),
        )

    def envelope_limits(self, envelope: Mapping[str, Any]) -> FesLimits:
        """Per-action `{max}` in mA or µs, and `co_stimulation = true` where the rig allows it.

        A pulse is on or off, so there is no slew to narrow, and no minimum: a minimum would force pulses.
        """
        rig = self.rig_limits()
        env = dict(envelope)
        co = env.pop("co_stimulation", False)
        if not isinstance(co, bool):
            raise EnvelopeError(f"envelope co_stimulation = {co!r}: must be true or false")
        if co and not rig.co_stimulation:
            raise EnvelopeError(
                "envelope allows co-stimulation; this rig's [safety] allow_co_stimulation = false"
            )
        for key, entry in env.items():
            if isinstance(entry, Mapping):
                if "slew_per_tick" in entry:
                    raise EnvelopeError(
                        f"envelope {key}: the FES rig has no slew limit (a pulse is on or off)"
                    )
                if entry.get("min", 0) != 0:
                    raise EnvelopeError(f"envelope {key}: min must be 0 (a minimum would force pulses)")
        return FesLimits(narrow(rig.actions, env), bool(co))

    def build(self, ctx: BuildContext) -> RigRuntime:
        from spinal.firmware_host.rigs.fes_elbow.runtime import build_fes

        return build_fes(self, ctx)


def parse(
    table: dict[str, Any], base_dir: Path, where: str, base_hz: float, buses: Mapping[str, Any]
) -> FesSpec:
    """Parse the FES rig's sections (`table` holds `rig` and the sections it owns)."""
    prefix = "" if where == "rig" else f"{where}."
    rig = read_table(where, table["rig"], RIG.keys, base_dir)
    rate = check_rate(where, rig["rate_hz"], base_hz)
    subject = read_table(f"{prefix}subject", table.get("subject"), SUBJECT.keys, base_dir)
    stim = read_table(f"{prefix}stimulator", table.get("stimulator"), STIMULATOR.keys, base_dir)
    exo = read_table(f"{prefix}exoskeleton", table.get("exoskeleton"), EXOSKELETON.keys, base_dir)
    safety = read_table(f"{prefix}safety", table.get("safety"), SAFETY.keys, base_dir)
    _check_bus(f"{prefix}stimulator", stim["bus"], "serial", buses)
    _check_bus(f"{prefix}exoskeleton", exo["bus"], "can", buses)
    if stim["biceps_channel"] == stim["triceps_channel"]:
        raise ConfigError(f"[{prefix}stimulator] biceps_channel and triceps_channel must differ")
    if exo["node_id"] == exo["host_node_id"]:
        raise ConfigError(f"[{prefix}exoskeleton] node_id and host_node_id must differ")
    period_ms = 1000.0 / rate
    ratio = exo["host_heartbeat_ms"] / period_ms
    if abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"[{prefix}exoskeleton] host_heartbeat_ms = {exo['host_heartbeat_ms']}: must be a whole number "
            f"of rig periods ({period_ms:g} ms)"
        )
    if exo["consumer_heartbeat_ms"] < 2 * exo["host_heartbeat_ms"]:
        raise ConfigError(
            f"[{prefix}exoskeleton] consumer_heartbeat_ms = {exo['consumer_heartbeat_ms']}: must be at least "
            f"two host heartbeats ({2 * exo['host_heartbeat_ms']} ms)"
        )
    if not safety["angle_min_deg"] < safety["angle_max_deg"]:
        raise ConfigError(f"[{prefix}safety] needs angle_min_deg < angle_max_deg")
    for key in ("target_deg", "rest_deg"):
        if not safety["angle_min_deg"] <= subject[key] <= safety["angle_max_deg"]:
            raise ConfigError(
                f"[{prefix}subject] {key} = {subject[key]}: outside the elbow range "
                f"[{safety['angle_min_deg']}, {safety['angle_max_deg']}]"
            )
    reading_due_s = (safety["goniometer_max_age_periods"] + 1.0) / rate
    if stim["ack_timeout_s"] > reading_due_s + 1e-12:
        raise ConfigError(
            f"[{prefix}stimulator] ack_timeout_s = {stim['ack_timeout_s']}: must not exceed the time the "
            f"goniometer's reading may take ({reading_due_s:g} s: goniometer_max_age_periods + 1 periods)"
        )
    pol = read_table(f"{prefix}policy", table.get("policy"), POLICY.keys, base_dir)
    if pol["require_signature"] and not pol["trusted_keys"]:
        raise ConfigError(f"[{prefix}policy] require_signature needs at least one trusted_keys entry")
    emulator = read_table(f"{prefix}emulator", table.get("emulator"), EMULATOR.keys, base_dir)
    return FesSpec(
        name=rig["name"],
        kind="fes_elbow",
        rate_hz=rate,
        subject=subject,
        stimulator=stim,
        exoskeleton=exo,
        safety=safety,
        policy=PolicyConfig(pol["file"], pol["require_signature"], pol["trusted_keys"]),
        emulator=emulator,
        stimulator_baud=int(buses[stim["bus"]].baud),
    )


def _check_bus(where: str, name: str, kind: str, buses: Mapping[str, Any]) -> None:
    if name not in buses or buses[name].kind != kind:
        names = sorted(n for n, b in buses.items() if b.kind == kind)
        raise ConfigError(f"[{where}] bus = {name!r}: not a {kind} [[bus]] ({names})")


__all__ = ["ACTUATED", "CHANNELS", "OBSERVED", "SECTIONS", "SUPERVISED", "FesLimits", "FesSpec", "parse"]
