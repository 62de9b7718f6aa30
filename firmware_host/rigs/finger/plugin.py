"""The finger rig's plug-in: its config, its emulated bench, its default policy, doctor, DBC and panel."""

from __future__ import annotations

from spinal.firmware_host.plugin import Ref, RigPlugin
from spinal.firmware_host.rigs.finger.spec import SECTIONS, parse

PLUGIN = RigPlugin(
    kind="finger",
    aliases=(),
    summary="the ACT index finger: six ODrive tendon axes and the switch's task board on CAN (200 Hz)",
    sections=SECTIONS,
    parse=parse,
    runtime=Ref("spinal.firmware_host.rigs.finger.runtime:build_finger"),
    emulator=Ref("spinal.device_sim.rigs.finger:build_emulator"),
    bench=Ref("spinal.device_sim.rigs.finger:BENCH"),
    default_policies={"demo-playback": Ref("spinal.tools.rigs.finger.policies:DEMO_PLAYBACK")},
    doctor=Ref("spinal.tools.rigs.finger.doctor:bus_checks"),
    device_tables={"dbc": Ref("spinal.tools.rigs.finger.dbc:dbc_boards")},
    status_panel=Ref("spinal.tools.rigs.finger.status:task_line"),
    cli=Ref("spinal.tools.train_cli:add_train_parser"),
)
