"""The FES rig's verbs: `spinal sysid fes`, `spinal train fes`, `spinal tune fes`, `spinal evaluate fes`."""

from __future__ import annotations

from typing import Any


def add_parsers(sub: Any) -> None:
    from spinal.tools.fes.cli_evaluate import add_evaluate_parser
    from spinal.tools.fes.cli_sysid import add_sysid_parser
    from spinal.tools.fes.cli_train import add_train_parser
    from spinal.tools.fes.cli_tune import add_tune_parser

    add_sysid_parser(sub)
    add_train_parser(sub)
    add_tune_parser(sub)
    add_evaluate_parser(sub)
