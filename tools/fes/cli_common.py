"""What the FES commands share: their common options, progress on stderr and in a log, and `--upload`.

Only argparse at import: the commands import the training stack when they run, so `spinal run` and
`spinal --help` never load torch."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.tools.config_set import add_set_argument
from spinal.tools.paths import CONFIGS
from spinal.tools.progress import Progress

SUBJECTS = tuple(range(1, 8))


def add_common(p: argparse.ArgumentParser, out_default: str, subjects_help: str) -> None:
    p.add_argument(
        "--subject",
        type=int,
        action="append",
        choices=SUBJECTS,
        metavar="N",
        help=f"{subjects_help} (repeatable; default all: 1–5 seed 003's S1–S5, 6–7 seed 004's subject)",
    )
    p.add_argument("--seed", type=int, default=0, help="the run's seed: the same seed gives the same files")
    p.add_argument("--out", default=out_default, metavar="DIR", help="directory the results are written to")
    p.add_argument("--config", default=str(CONFIGS / "fes.toml"), help="the FES rig's daemon config")
    add_set_argument(p)


def fes_config(args: argparse.Namespace, command: str) -> Any:
    """--config with its --set overrides for the episode API, or None once the refusal is printed."""
    from spinal.firmware_host.config import ConfigError
    from spinal.tools.fes.tasks import base_config

    try:
        return base_config(args.config, args.set)
    except ConfigError as exc:
        print(f"spinal {command}: {exc}", file=sys.stderr)
        return None


def add_upload(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--upload",
        metavar="ADDR",
        help="send each policy file written to the daemon at ADDR (HOST:PORT or unix:PATH)",
    )
    p.add_argument("--token-file", metavar="PATH", help="with --upload: file whose first line is the token")
    p.add_argument("--activate", action="store_true", help="with --upload: activate the (last) policy sent")


def subjects(args: argparse.Namespace) -> list[int]:
    return sorted(set(args.subject)) if args.subject else list(SUBJECTS)


def progress_bar(log: Path | None = None) -> Progress:
    """Progress on stderr (stdout stays for what a script reads): a bar on a terminal, plain lines
    elsewhere, and the same lines in `log` (appended), e.g. DIR/progress.log."""
    return Progress(log, unit="")


def upload(paths: list[Path], args: argparse.Namespace) -> list[dict[str, Any]]:
    """Upload each file to the daemon at `--upload` (stored; the last one activated with --activate)."""
    from spinal.firmware_host.control.protocol import Address, ControlClient, read_token
    from spinal.tools.upload import upload_file

    address = Address.parse(args.upload)
    token = read_token(Path(args.token_file)) if args.token_file else None
    replies = []
    for k, path in enumerate(paths):
        activate = bool(args.activate) and k == len(paths) - 1
        reply = upload_file(path, lambda: ControlClient(address, token=token), activate=activate)
        print(
            f"uploaded {path.name} to {args.upload}: sha256 {str(reply.get('sha256'))[:12]}", file=sys.stderr
        )
        replies.append(reply)
    return replies
