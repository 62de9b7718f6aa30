"""`spinal policy fes-pid`: the FES rig's default PID policy for a config (seed 003 Eq. 5, hand gains)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from spinal.firmware_host.plugin import PolicyMaker


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="config with the fes_elbow rig (subject, caps)")
    p.add_argument("--out", required=True)
    for gain, what in (("kp", "Δe"), ("ki", "e"), ("kd", "Δ²e")):
        p.add_argument(
            f"--{gain}", type=float, help=f"µs per degree of {what}, per step (default: the hand-picked one)"
        )


def _make(args: argparse.Namespace) -> str:
    from spinal.firmware_host.config import ConfigError, load_config
    from spinal.tools.fes_default_policy import HandGains, write_fes_pid

    spec = load_config(args.config).rig_for_kind("fes_elbow")
    if spec is None:
        raise ConfigError(f"{args.config} has no fes_elbow rig")
    chosen = {g: getattr(args, g) for g in ("kp", "ki", "kd") if getattr(args, g) is not None}
    sha = write_fes_pid(spec, Path(args.out), replace(HandGains(), **chosen))  # type: ignore[arg-type]
    return f"wrote {args.out} (payload sha256 {sha})"


FES_PID = PolicyMaker(
    help="write the FES rig's default PID policy (seed 003 Eq. 5, gains picked by hand) for a config",
    add_arguments=_arguments,
    make=_make,
)
