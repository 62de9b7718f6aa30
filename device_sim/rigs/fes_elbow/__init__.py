"""The emulated FES elbow rig: the subject's arm in MuJoCo, a ScienceMode 4 stimulator on a serial
port and the CANopen exoskeleton board on CAN.

Wiring (which channel drives which muscle, the board's node id, the buses) comes from the rig's
config, as a lab wires its bench; the subject is chosen by number and everything physical (arm,
muscles, the subject's table entry) comes from the plant's own model and subject files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from spinal.device_sim.rigs.fes_elbow.rig import FesRig, FesRigConfig

BENCH = Path(__file__).with_name("bench.toml")  # the emulated bench's own default wiring


def rig_config(spec: Any, seed: int | None = None) -> FesRigConfig:
    """The bench a FES config describes."""
    stim = spec.stimulator
    emu = spec.emulator
    return FesRigConfig(
        subject=spec.emulated_subject,
        seed=emu["seed"] if seed is None else seed,
        channels=tuple((number, muscle) for muscle, number in spec.channel_numbers.items()),
        connector=int(stim["connector"]),
        node_id=int(spec.exoskeleton["node_id"]),
    )


def build_emulator(spec: Any, endpoints: Any, seed: int | None = None) -> FesRig:
    serial_end = endpoints.serial(spec.stimulator["bus"])
    try:
        bus = endpoints.can(spec.exoskeleton["bus"])
    except BaseException:
        serial_end.close()
        raise
    return FesRig(serial_end, bus, rig_config(spec, seed))
