"""The emulated ACT finger: the MuJoCo plant, one ODrive per tendon and the switch's task board.

Wiring (node ids, buses) and the boards' firmware settings come from the rig's config, as a lab sets
them on its boards; the motor constants and everything physical come from the model file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from spinal.device_sim.boards.odrive_board import BoardConfig
from spinal.device_sim.rigs.finger.rig import FingerRig, FingerRigConfig

BENCH = Path(__file__).with_name("bench.toml")  # the emulated bench's own default wiring


def rig_config(spec: Any, seed: int | None = None) -> FingerRigConfig:
    """The bench a finger config describes."""
    b = spec.boards
    emu = spec.emulator
    return FingerRigConfig(
        nodes=tuple((t.name, t.node_id) for t in spec.tendons),
        node_buses=tuple(t.bus for t in spec.tendons),
        board=BoardConfig(
            heartbeat_period_s=1.0 / b["heartbeat_hz"],
            encoder_period_s=1.0 / b["encoder_hz"],
            iq_period_s=1.0 / b["iq_hz"] if b["iq_hz"] > 0 else 0.0,
            watchdog_timeout_s=b["watchdog_timeout_s"],
        ),
        task_board=spec.task_board_bus is not None,
        task_board_bus=spec.task_board_bus or spec.tendons[0].bus,
        spring_k_n_per_m=emu["spring_k_n_per_m"],
        encoder_noise_m=emu["encoder_noise_m"],
        model=emu.get("model", "finger"),
        seed=emu["seed"] if seed is None else seed,
    )


def build_emulator(spec: Any, endpoints: Any, seed: int | None = None) -> FingerRig:
    buses = {ref.name: endpoints.can(ref.name) for ref in spec.buses()}
    return FingerRig(buses, rig_config(spec, seed))
