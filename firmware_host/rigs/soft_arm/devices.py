"""What the daemon knows of the soft arm's bus devices: roles, model numbers, the items it uses, units.

From docs/soft-arm-bus.md (the valve controllers, tracker and probe are ours) and ROBOTIS' XM430-W350
e-manual (the winch servos). The daemon never imports the emulated devices; it knows them as a
driver knows real ones, from their documents.
"""

from __future__ import annotations

from dataclasses import dataclass

SERVO = "servo"
VALVE = "valve"
TRACKER = "tracker"
PROBE = "probe"

VALVE_MODEL = 0xF101
TRACKER_MODEL = 0xF102
PROBE_MODEL = 0xF103
XM430_W350_MODEL = 1020

# Control table items (the same address on every device that has the item).
MODEL_NUMBER = 0
IDENTITY_BYTES = 10  # model number 0 (2), model information 2 (4), firmware 6, ID 7, baud 8, return delay 9
RETURN_DELAY = 9
PROBE_AXIS = 11
TORQUE_ENABLE = 64
VENT = 66
STATUS_RETURN_LEVEL = 68
STATUS_BYTES = 3  # status return level 68, registered instruction 69, hardware error status 70
GOAL = 116  # Goal Position (servo), Goal Pressure (valve), Goal Displacement (probe): 4 bytes
PRESENT = 132  # the 12 bytes every device answers the tick's Sync Read with
GOAL_SIZE = 4
PRESENT_SIZE = 12

POSITION_PER_TURN = 4096  # X series: 0.088° a unit

# What each reading can physically be (docs/soft-arm-bus.md, "Readings the daemon believes"): a value
# outside is no measurement but a broken sensor, and latches SAFE with that cause.
VACUUM_BAR = -1.01325  # a gauge pressure below this is below absolute vacuum
TURN_DEG = 360.0  # a winch more than a turn outside its travel has wound or paid out >10 cm of tendon
TRACKER_RANGE_MM = 1000.0  # the tracker's measuring volume: ±1 m on each axis (the task's target range)
PROBE_FORCE_RANGE_N = 100.0  # the probe's load cell: ±100 N
PROBE_STROKE_MM = (-1.0, 31.0)  # the 30 mm stroke, with 1 mm either side for the end stops
RETURN_DELAY_UNIT_US = 2
PROBE_AXES = ("axial", "lateral")  # Probe Axis (11): 0, 1

# Hardware Error Status (70) bits by role, for the causes a person reads.
HARDWARE_ERROR_BITS: dict[str, dict[int, str]] = {
    SERVO: {
        0x01: "input voltage",
        0x04: "overheating",
        0x08: "motor encoder",
        0x10: "electrical shock",
        0x20: "overload",
    },
    VALVE: {0x01: "supply", 0x08: "sensor", 0x40: "over-pressure"},
    TRACKER: {0x08: "sensor"},
    PROBE: {0x08: "sensor"},
}
ROLE_MODELS: dict[str, tuple[int, ...]] = {
    VALVE: (VALVE_MODEL,),
    TRACKER: (TRACKER_MODEL,),
    PROBE: (PROBE_MODEL,),
}


@dataclass(frozen=True)
class Device:
    """One device on the bus: the name signals use (T1, P2, tracker, probe), its id and role."""

    name: str
    id: int
    role: str

    @property
    def label(self) -> str:
        return f"{self.name} (id {self.id})"


def hardware_error_names(role: str, bits: int) -> str:
    """Hardware Error Status bits in words, e.g. "0x20 overload"."""
    known = HARDWARE_ERROR_BITS.get(role, {})
    names = [name for bit, name in known.items() if bits & bit]
    other = bits & ~sum(known)
    if other:
        names.append(f"bits {other:#04x}")
    return f"{bits:#04x} " + ", ".join(names)


def deg_to_position(deg: float) -> int:
    """Goal Position units (4096 a turn) for a winch angle."""
    return round(deg * POSITION_PER_TURN / 360.0)


def position_to_deg(position: int) -> float:
    return position * 360.0 / POSITION_PER_TURN
