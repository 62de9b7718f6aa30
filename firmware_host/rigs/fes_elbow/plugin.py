"""The FES elbow rig's plug-in: its config, its emulated bench, its default PID policy and doctor."""

from __future__ import annotations

from spinal.firmware_host.plugin import Ref, RigPlugin
from spinal.firmware_host.rigs.fes_elbow.spec import SECTIONS, parse

PLUGIN = RigPlugin(
    kind="fes_elbow",
    aliases=("fes",),
    summary="the FES elbow: a ScienceMode 4 stimulator on serial and a CANopen exoskeleton board (25 Hz)",
    sections=SECTIONS,
    parse=parse,
    runtime=Ref("spinal.firmware_host.rigs.fes_elbow.runtime:build_fes"),
    emulator=Ref("spinal.device_sim.rigs.fes_elbow:build_emulator"),
    bench=Ref("spinal.device_sim.rigs.fes_elbow:BENCH"),
    default_policies={"fes-pid": Ref("spinal.tools.rigs.fes_elbow.policies:FES_PID")},
    doctor=Ref("spinal.tools.rigs.fes_elbow.doctor:bus_checks"),
    cli=Ref("spinal.tools.rigs.fes_elbow.cli:add_parsers"),
)
