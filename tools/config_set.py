"""The `--set SECTION.KEY=VALUE` option of every command that reads a daemon config (run, doctor,
sim serve, the FES tools): written into the config's TOML before it is checked, by the same key tables
(firmware_host/config_overrides.py)."""

from __future__ import annotations

import argparse

SET_HELP = (
    "change one config key as if the file said so, e.g. --set loop.base_hz=100 --set 'emulator.seed=3' "
    "(repeatable; the value is TOML: 2.5, true, [1, 2], or text; checked as the file is)"
)


def add_set_argument(p: argparse.ArgumentParser) -> None:
    """`--set`, repeatable, into `args.set` (None when not given)."""
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=SET_HELP)
