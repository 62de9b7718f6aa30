"""The finger's line in `spinal status`: the switch's travel (seed 000's task outcome)."""

from __future__ import annotations

from typing import Any

from rich.text import Text

from spinal.tools.status_view import MISSING, field_of, number


def task_line(view: dict[str, Any]) -> Text:
    """Switch travel in cm, or why there is none."""
    travel = number(field_of(view, "task", "switch_travel_cm"), ".2f")
    return Text.assemble(
        ("switch travel ", "dim"), "n/a (no switch readings)" if travel == MISSING else f"{travel} cm"
    )
