"""The pendulum's tool-side parts: its doctor check, its `spinal status` line, its default policy."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.text import Text

from spinal.firmware_host.plugin import PolicyMaker
from spinal.firmware_host.protocols import cansimple as cs
from spinal.policies.bundle import atomic_write, unpack_bundle
from spinal.policies.setpoints import setpoints_bundle
from spinal.tools.doctor import BusCheck, Expected, OdriveAxes
from spinal.tools.status_view import MISSING, field_of, number
from spinal_pendulum.spec import ACTUATED, KIND, PendulumSpec

RATE_HZ = 100.0


def bus_checks(spec: PendulumSpec, bus: str) -> list[BusCheck]:
    """The joint's ODrive, at the rates `[axis]` sets, when it sits on this bus."""
    a = spec.axis
    if a["bus"] != bus:
        return []
    rates = {cs.Cmd.HEARTBEAT: a["heartbeat_hz"], cs.Cmd.GET_ENCODER_ESTIMATES: a["encoder_hz"]}
    return [OdriveAxes([Expected("joint", int(a["node"]), rates)])]


def status_line(view: dict[str, Any]) -> Text:
    """The widest swing so far and where the joint is."""
    peak = number(field_of(view, "task", "peak_swing_deg"), ".1f")
    angle = number(field_of(view, "task", "angle_deg"), ".1f")
    return Text.assemble(
        ("peak swing ", "dim"), f"{peak} deg" if peak != MISSING else MISSING, ("  angle ", "dim"), angle
    )


def steps_policy(torque_nm: float = 0.3, name: str = "pendulum-steps") -> bytes:
    """Held torques: still, +torque, −torque, then still again (the same bytes every time)."""
    steps = [(0.0, (0.0,)), (0.5, (torque_nm,)), (1.5, (-torque_nm,)), (2.5, (0.0,))]
    return setpoints_bundle(
        name=name,
        rig=KIND,
        rate_hz=RATE_HZ,
        actions=ACTUATED,
        steps=steps,
        provenance={
            "trainer": "none: torque steps by hand",
            "hyperparameters": {"torque_nm": torque_nm},
            "seed": None,
        },
    )


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="policy file to write")
    p.add_argument("--torque", type=float, default=0.3, help="the held torque, Nm (the limiter caps it)")
    p.add_argument("--name", default="pendulum-steps", help="the policy's name in its manifest")


def _make(args: argparse.Namespace) -> str:
    data = steps_policy(args.torque, args.name)
    sha = unpack_bundle(data).payload_sha256
    atomic_write(Path(args.out), data)
    return f"wrote {args.out} (payload sha256 {sha})"


STEPS = PolicyMaker(help="write the pendulum's torque-step policy", add_arguments=_arguments, make=_make)
