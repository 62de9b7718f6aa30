"""A pytest plugin for `make mutation`: each mutant's tests run fastest first (by mutmut's own timing of
them), so with `-x` a mutant dies on the cheapest test that catches it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    stats = Path("mutmut-stats.json")  # mutmut runs the tests from mutants/, where it keeps them
    if not stats.exists():
        return
    durations = json.loads(stats.read_text()).get("duration_by_test", {})
    items.sort(key=lambda item: durations.get(item.nodeid, float("inf")))
