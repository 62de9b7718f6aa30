"""The emulated soft manipulator module (seed 002): the MuJoCo plant behind its RS-485 Dynamixel bus.

Wiring (ids, the line's baud rate) comes from the rig's config, as a lab sets its devices up; the
module's physics and the devices' control tables come from their own model and device files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from spinal.device_sim.rigs.soft_arm.rig import SoftArmRig, SoftArmRigConfig

BENCH = Path(__file__).with_name("bench.toml")  # the emulated bench's own default wiring


def rig_config(spec: Any, seed: int | None = None) -> SoftArmRigConfig:
    """The bench a soft arm config describes (a bench without a probe still has one on its line)."""
    d = spec.dynamixel
    emu = spec.emulator
    return SoftArmRigConfig(
        ids=(*d["servo_ids"], *d["valve_ids"], d["tracker_id"], d["probe_id"]),
        baud=spec.baud,
        seed=emu["seed"] if seed is None else seed,
        tracker_noise_mm=emu["tracker_noise_mm"],
    )


def build_emulator(spec: Any, endpoints: Any, seed: int | None = None) -> SoftArmRig:
    return SoftArmRig(endpoints.serial(spec.dynamixel["bus"]), rig_config(spec, seed))
