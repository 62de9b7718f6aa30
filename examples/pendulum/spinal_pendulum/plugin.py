"""The pendulum's plug-in: the one object spinal finds by the `spinal.rigs` entry point."""

from __future__ import annotations

from spinal.firmware_host.plugin import Ref, RigPlugin
from spinal_pendulum.spec import KIND, SECTIONS, parse

PLUGIN = RigPlugin(
    kind=KIND,
    aliases=(),
    summary="a one-joint pendulum on one ODrive axis over CANSimple (100 Hz), from spinal-pendulum",
    sections=SECTIONS,
    parse=parse,
    runtime=Ref("spinal_pendulum.runtime:build_pendulum"),
    emulator=Ref("spinal_pendulum.emulator:build_emulator"),
    bench=Ref("spinal_pendulum.emulator:BENCH"),
    default_policies={"pendulum-steps": Ref("spinal_pendulum.tools:STEPS")},
    doctor=Ref("spinal_pendulum.tools:bus_checks"),
    status_panel=Ref("spinal_pendulum.tools:status_line"),
)
