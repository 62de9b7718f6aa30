"""Strict JSON for every file and line spinal writes: NaN and ±Inf become `null` (bare `NaN` is not
JSON, and strict readers such as `jq`, JavaScript or `json.loads(..., parse_constant=...)` reject it).

numpy scalars and arrays, paths and bytes (as hex) are written as their plain JSON values."""

from __future__ import annotations

import json
import math
from pathlib import Path, PurePath
from typing import Any


def clean(value: Any) -> Any:
    """`value` with every non-finite float replaced by None and numpy values made plain."""
    if isinstance(value, float):  # numpy's float64 is a float too
        return float(value) if math.isfinite(value) else None
    if isinstance(value, str | int | bool) or value is None:
        return value
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, bytes):
        return value.hex()
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars, without importing numpy
    if tolist is not None:
        return clean(tolist())
    return value  # json.dumps refuses it with its own TypeError


def dumps(value: Any, indent: int | None = None, compact: bool = False, **options: Any) -> str:
    """One strict JSON document (raises ValueError only if `clean` missed a non-finite float);
    `compact`: no spaces after the separators (large point clouds); `options` go to `json.dumps`."""
    return dumps_clean(clean(value), indent, compact, **options)


def dumps_clean(value: Any, indent: int | None = None, compact: bool = False, **options: Any) -> str:
    """`dumps` of a value already made plain (a hot path, e.g. the live view's messages): a non-finite
    float left in it raises ValueError instead of being written as bare NaN."""
    separators = (",", ":") if compact else None
    return json.dumps(value, indent=indent, allow_nan=False, separators=separators, **options)


def write(
    path: Path | str, value: Any, indent: int | None = 1, compact: bool = False, **options: Any
) -> Path:
    """`dumps` to a file (with a final newline), its folder made if missing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(value, indent, compact, **options) + "\n")
    return path
