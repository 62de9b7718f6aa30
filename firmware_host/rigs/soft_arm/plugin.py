"""The soft arm's plug-in: its config, its emulated bench and its verbs (identify, train sarsa, evaluate)."""

from __future__ import annotations

from spinal.firmware_host.plugin import Ref, RigPlugin
from spinal.firmware_host.rigs.soft_arm.spec import SECTIONS, parse

PLUGIN = RigPlugin(
    kind="soft_arm",
    aliases=("soft",),
    summary="the soft manipulator module: servos, valves, tracker and probe on one Dynamixel bus (50 Hz)",
    sections=SECTIONS,
    parse=parse,
    runtime=Ref("spinal.firmware_host.rigs.soft_arm.runtime:build_soft_arm"),
    emulator=Ref("spinal.device_sim.rigs.soft_arm:build_emulator"),
    bench=Ref("spinal.device_sim.rigs.soft_arm:BENCH"),
    cli=Ref("spinal.tools.soft_cli:add_soft_parsers"),
)
