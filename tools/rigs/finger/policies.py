"""`spinal policy demo-playback`: the finger's default policy (the demonstration played back)."""

from __future__ import annotations

import argparse
from pathlib import Path

from spinal.firmware_host.plugin import PolicyMaker


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="policy file to write")
    p.add_argument("--gain", type=float, default=180.0, help="constant gain, mA per mm")
    p.add_argument("--duration", type=float, default=2.0, help="demonstration length (s)")
    p.add_argument("--name", default="finger-demo-playback", help="the policy's name in its manifest")
    p.add_argument(
        "--version", dest="policy_version", default="1", help="the policy's version in its manifest"
    )


def _make(args: argparse.Namespace) -> str:
    from spinal.tools.default_policy import make_demo_playback

    if not 0 < args.duration <= 60:
        raise ValueError(f"--duration {args.duration}: must be above 0 and at most 60 s")
    sha = make_demo_playback(
        Path(args.out),
        gain_ma_per_mm=args.gain,
        duration_s=args.duration,
        name=args.name,
        version=args.policy_version,
    )
    return f"wrote {args.out} (payload sha256 {sha})"


DEMO_PLAYBACK = PolicyMaker(
    help="record the demonstration on the emulator and write the constant-gain playback policy",
    add_arguments=_arguments,
    make=_make,
)
