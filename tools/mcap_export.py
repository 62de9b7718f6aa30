"""Telemetry as MCAP, the file Foxglove and PlotJuggler open: one channel per signal group of each rig.

Written with the `mcap` library (pure Python, what the tests read it back with, writes exactly the
records given, so the same telemetry gives the same bytes), after the run from the `.tlm` files: the
loop never pays for it. The channel layout is `signal_channels`'; the run's header goes in a metadata
record per rig (`spinal.rig.NAME`), and the safety transitions and policy activations the run's summary
recorded become `foxglove.Log` messages on `/RIG/events`.
"""

from __future__ import annotations

import heapq
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spinal import __version__
from spinal.rt import strict_json
from spinal.tools.signal_channels import (
    INFO,
    RigLayout,
    activation_text,
    encode,
    rows_as_dicts,
    transition_text,
)
from spinal.tools.telemetry import Telemetry

MISSING_EXTRA = "MCAP export needs the mcap package: pip install 'spinal[view]'"


def _writer_module() -> Any:
    try:
        import mcap.writer
    except ImportError:
        raise ValueError(MISSING_EXTRA) from None
    return mcap.writer


def check_writer(out: Path) -> None:
    """Refuse before a run what would refuse its MCAP after it: no mcap package, or OUT a folder."""
    _writer_module()
    if out.is_dir():
        raise ValueError(f"{out} is a folder; give the MCAP file's path, e.g. {out / 'run.mcap'}")


def summary_beside(path: Path) -> dict[str, Any] | None:
    """The run summary from the `.stats.json` written beside a telemetry file (`run.tlm.stats.json`;
    for a rig of a several-rig run `run.finger.tlm` the run's `run.tlm.stats.json`), or None."""
    candidates = [path.with_name(path.name + ".stats.json")]
    stem, _, rig = path.stem.rpartition(".")
    if stem and rig:
        candidates.append(path.with_name(f"{stem}{path.suffix}.stats.json"))
    for candidate in candidates:
        try:
            return dict(json.loads(candidate.read_text())["summary"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return None


def _tick_times(tlm: Telemetry) -> tuple[np.ndarray, np.ndarray]:
    return tlm.rows["tick"].astype(np.int64), tlm.rows["t_ns"].astype(np.int64)


def _event_time(tlm: Telemetry, tick: int, t_s: Any) -> int | None:
    """The t_ns of the row of `tick`; for a tick with no row (dropped), the first row's t_ns moved by the
    event's seconds from the run's start."""
    ticks, t_ns = _tick_times(tlm)
    if not len(ticks):
        return None
    i = int(np.searchsorted(ticks, tick))
    if i < len(ticks) and ticks[i] == tick:
        return int(t_ns[i])
    if not isinstance(t_s, int | float):
        return None
    return int(t_ns[0] + round((float(t_s) - float(tlm.seconds()[0])) * 1e9))


def events(tlm: Telemetry, rig_summary: Mapping[str, Any] | None) -> list[tuple[int, int, str]]:
    """(t_ns, level, text) of the rig's policy activations and safety transitions, in time order (at one
    tick, the activation first)."""
    if not rig_summary:
        return []
    out: list[tuple[int, int, int, int, str]] = []
    for order, a in enumerate(rig_summary.get("activations") or []):
        t = _event_time(tlm, int(a.get("tick", 0)), None)
        if t is not None:
            out.append((t, 0, order, INFO, activation_text(a)))
    for order, tr in enumerate(rig_summary.get("safety_transitions") or []):
        t = _event_time(tlm, int(tr["tick"]), tr.get("t_s"))
        if t is not None:
            out.append((t, 1, order, *transition_text(tr)))
    return [(t, level, text) for t, _, _, level, text in sorted(out)]


def _strict(value: Any) -> Any:
    """A header value with every non-finite float as None, so its JSON is strict."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    return value


def _meta_record(tlm: Telemetry) -> dict[str, str]:
    """The run's header as an MCAP metadata record (string values; nested ones as strict JSON)."""
    return {k: v if isinstance(v, str) else strict_json.dumps_clean(_strict(v)) for k, v in tlm.meta.items()}


def _rig_stream(
    order: int, tlm: Telemetry, ids: Mapping[str, int], rig_summary: Mapping[str, Any] | None
) -> Iterator[tuple[int, int, int, int, int, bytes]]:
    """One rig's records in time order: (t_ns, rig order, 0 row / 1 event, index, channel id, data)."""
    layout = RigLayout.from_meta(tlm.meta)
    rows = (
        (int(row["t_ns"]), order, 0, i, ids[topic], encode(message))
        for i, row in enumerate(rows_as_dicts(tlm.rows))
        for topic, message in layout.messages(row)
    )
    logged = (
        (t_ns, order, 1, j, ids[topic], encode(message))
        for j, (t_ns, level, text) in enumerate(events(tlm, rig_summary))
        for topic, message in [layout.log(t_ns, level, text)]
    )
    return heapq.merge(rows, logged)


def write_mcap(
    tlms: Sequence[Telemetry], out: Path, summary: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Write every rig's telemetry into one MCAP file, in time order; `summary` (the run's, as `spinal run
    --json` prints it) gives the events. Returns the path and the messages written per channel."""
    mcap_writer = _writer_module()
    names = [str(t.meta["rig"]) for t in tlms]
    if len(set(names)) != len(names):
        raise ValueError(f"two telemetry files of the same rig {names}: give each rig once")
    out.parent.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    topics: dict[int, str] = {}
    with out.open("wb") as f:
        writer = mcap_writer.Writer(f, compression=mcap_writer.CompressionType.ZSTD)
        writer.start(profile="", library=f"spinal {__version__}")
        streams = []
        for order, tlm in enumerate(tlms):
            layout = RigLayout.from_meta(tlm.meta)
            ids: dict[str, int] = {}
            for spec in layout.channels():
                schema_id = writer.register_schema(spec.schema_name, "jsonschema", spec.schema_bytes())
                ids[spec.topic] = writer.register_channel(
                    spec.topic, "json", schema_id, {"rig": layout.rig, "kind": layout.kind}
                )
                topics[ids[spec.topic]] = spec.topic
                counts[spec.topic] = 0
            writer.add_metadata(f"spinal.rig.{layout.rig}", _meta_record(tlm))
            streams.append(_rig_stream(order, tlm, ids, (summary or {}).get("rigs", {}).get(layout.rig)))
        for t_ns, _, _, _, channel_id, data in heapq.merge(*streams):
            counts[topics[channel_id]] += 1
            writer.add_message(
                channel_id, log_time=t_ns, data=data, publish_time=t_ns, sequence=counts[topics[channel_id]]
            )
        writer.finish()
    return {"path": str(out), "messages": sum(counts.values()), "channels": counts}
