"""Reading a run's telemetry the way analysis code wants it: named columns, states by name, seconds.

A `.tlm` file (format in `spinal.rt.telemetry` and docs/telemetry.md) stores each tick as one row
whose signals are sub-arrays (`observed[12]`, `command[6]`); the header's signal table names every
element. `read` flattens them into one column each (`observed.FDP.length_m`), adds `t_s` (seconds
from the run's start, as the summary's transition times count them) and `state_name`, and gives
the rows as a numpy structured array or a pandas DataFrame.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinal.rt import strict_json
from spinal.rt.telemetry import MAGIC, parse_telemetry

SIGNAL_FIELDS = {
    "observed": "observed",
    "requested": "actuated",
    "command": "actuated",
    "supervised": "supervised",
}


@dataclass(frozen=True)
class Telemetry:
    """One telemetry file read back: its header, its raw rows and what was cut off its end."""

    path: Path | None
    header: dict[str, Any]
    rows: np.ndarray
    partial_bytes: int = 0

    @property
    def meta(self) -> dict[str, Any]:
        """What the daemon wrote about the run: rig, rates, signal table, policy, limits, seed."""
        return dict(self.header["meta"])

    @property
    def divisor(self) -> int:
        meta = self.meta
        return max(1, round(float(meta.get("base_hz", meta["rate_hz"])) / float(meta["rate_hz"])))

    def seconds(self) -> np.ndarray:
        """Each row's deadline in seconds from the run's start (row k of the base tick is (k + 1) periods
        in, so these match the summary's transition times)."""
        if not len(self.rows):
            return np.zeros(0)
        meta = self.meta
        base_hz = float(meta.get("base_hz", meta["rate_hz"]))
        t_ns = self.rows["t_ns"].astype(np.int64)
        first = (int(self.rows["tick"][0]) * self.divisor + 1) / base_hz
        return (t_ns - t_ns[0]) / 1e9 + first

    def columns(self) -> list[tuple[str, str]]:
        """(column, unit) for every column of `to_array` and `to_dataframe`, in order."""
        meta = self.meta
        out: list[tuple[str, str]] = [("t_s", "s")]
        extras = {name: unit for name, unit in meta.get("extras", [])}
        for name in self.rows.dtype.names or ():
            if name in SIGNAL_FIELDS:
                for signal, unit in meta["signals"][SIGNAL_FIELDS[name]]:
                    out.append((f"{name}.{signal}", unit))
            elif name == "state":
                out += [("state", ""), ("state_name", "")]
            else:
                out.append((name, extras.get(name, "ns" if name.endswith("_ns") else "")))
        return out

    def state_names(self) -> np.ndarray:
        """Each row's safety state by name (IDLE, ARMING, RUNNING, SAFE, ESTOP)."""
        names = np.array(self.meta["states"] + ["?"], dtype=object)
        codes = self.rows["state"].astype(np.intp)
        return names[np.where(codes < len(names) - 1, codes, len(names) - 1)]

    def to_array(self) -> np.ndarray:
        """The rows as a flat structured array: one named field per column of `columns()`."""
        meta = self.meta
        width = max((len(s) for s in self.meta["states"]), default=1)
        fields: list[tuple[str, Any]] = []
        values: list[np.ndarray] = []
        for col, _unit in self.columns():
            if col == "t_s":
                fields.append((col, "<f8"))
                values.append(self.seconds())
            elif col == "state_name":
                fields.append((col, f"<U{width}"))
                values.append(self.state_names().astype(f"<U{width}"))
            elif "." in col and col.split(".", 1)[0] in SIGNAL_FIELDS:
                field, signal = col.split(".", 1)
                index = [s for s, _ in meta["signals"][SIGNAL_FIELDS[field]]].index(signal)
                fields.append((col, "<f8"))
                values.append(self.rows[field][:, index])
            else:
                fields.append((col, self.rows.dtype[col].str))
                values.append(self.rows[col])
        out = np.empty(len(self.rows), dtype=fields)
        for (col, _), v in zip(fields, values, strict=True):
            out[col] = v
        return out

    def to_dataframe(self) -> Any:
        """The rows as a pandas DataFrame (state_name categorical; units in `df.attrs["units"]`)."""
        import pandas as pd

        df = pd.DataFrame(self.to_array())
        df["state_name"] = pd.Categorical(df["state_name"], categories=self.meta["states"])
        df.attrs["units"] = {col: unit for col, unit in self.columns() if unit}
        df.attrs["meta"] = self.meta
        return df

    def info(self) -> dict[str, Any]:
        """What `spinal telemetry info` prints: the run, its signals and how long it lasted."""
        meta = self.meta
        t = self.seconds()
        states = self.state_names()
        return {
            "path": str(self.path) if self.path else None,
            "format": f"{self.header['format']} v{self.header['version']}",
            "rig": meta["rig"],
            "kind": meta.get("kind"),
            "rate_hz": meta["rate_hz"],
            "base_hz": meta.get("base_hz"),
            "lockstep": meta.get("lockstep"),
            "seed": meta.get("seed"),
            "policy": meta.get("policy"),
            "rows": len(self.rows),
            "first_tick": int(self.rows["tick"][0]) if len(self.rows) else None,
            "last_tick": int(self.rows["tick"][-1]) if len(self.rows) else None,
            "span_s": round(float(t[-1] - t[0]), 6) if len(t) else 0.0,
            "rows_by_state": {s: int((states == s).sum()) for s in meta["states"] if (states == s).any()},
            "missed_deadlines": int(self.rows["missed"].sum()) if len(self.rows) else 0,
            "partial_bytes": self.partial_bytes,
            "columns": [{"name": c, "unit": u} for c, u in self.columns()],
        }


def read(path: Path | str) -> Telemetry:
    """Read a `.tlm` file; ValueError (one line) if it is not one."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: a folder, not a telemetry file") from None
    try:
        header, rows = parse_telemetry(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    meta = header.get("meta")
    if not isinstance(meta, dict) or "signals" not in meta or "states" not in meta:
        raise ValueError(f"{path}: a telemetry file without spinal's run header (no signal table)")
    return Telemetry(path, header, rows, _partial_bytes(data, rows))


def _partial_bytes(data: bytes, rows: np.ndarray) -> int:
    """Bytes after the last whole row (a file cut short by a crash)."""
    (hlen,) = struct.unpack_from("<I", data, len(MAGIC))
    return len(data) - len(MAGIC) - 4 - hlen - len(rows) * rows.dtype.itemsize


def export(tlm: Telemetry, out: Path, fmt: str) -> Path:
    """Write the flat columns as CSV or Parquet (Parquet keeps the run's header in its metadata)."""
    df = tlm.to_dataframe()
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "csv":
        df.to_csv(out, index=False)
        return out
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    extra = {
        b"spinal.meta": strict_json.dumps(tlm.meta).encode(),
        b"spinal.units": strict_json.dumps(df.attrs["units"]).encode(),
    }
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), **extra})
    pq.write_table(table, out)
    return out


def format_info(info: dict[str, Any]) -> str:
    """`spinal telemetry info` as text."""
    pol = info["policy"] or {}
    lines = [
        f"{info['path']}: {info['format']}",
        f"  rig       {info['rig']} ({info['kind']}, {info['rate_hz']:g} Hz on a "
        f"{info['base_hz']:g} Hz base tick)",
        f"  run       {'lockstep' if info['lockstep'] else 'real time'}"
        + (f", emulator seed {info['seed']}" if info["seed"] is not None else ""),
        f"  policy    {pol.get('name')} v{pol.get('version')} ({pol.get('kind')}, payload sha256 "
        f"{str(pol.get('sha256'))[:12]}…)",
        f"  rows      {info['rows']} (ticks {info['first_tick']}..{info['last_tick']}, "
        f"{info['span_s']:g} s), {info['missed_deadlines']} missed deadlines",
        "  states    " + ", ".join(f"{k} {v}" for k, v in info["rows_by_state"].items()),
    ]
    if info["partial_bytes"]:
        lines.append(f"  cut off   {info['partial_bytes']} bytes of a partial last row ignored")
    lines.append("  columns")
    for c in info["columns"]:
        lines.append(f"    {c['name']}" + (f" [{c['unit']}]" if c["unit"] else ""))
    return "\n".join(lines)
