"""Plot a run from its telemetry: the panels the rig put in the header (the finger's are seed 000
Fig. 5: torques, tendon lengths, switch position), one line per named signal, each safety state shaded
its own way, and a line at every policy activation (named from the run summary beside the file).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.patches

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from spinal.rt.telemetry import read_telemetry
from spinal.tools.mcap_export import summary_beside

# Telemetry's state codes (the supervisor's SafetyState) and how each is shaded; RUNNING is left clear.
STATE_SHADES = {
    0: ("IDLE", "0.88"),
    1: ("ARMING", "#c6dbef"),
    3: ("SAFE", "#fdd49e"),
    4: ("ESTOP", "#f4a6a6"),
}

_SIGNAL_FIELDS = {
    "observed": "observed",
    "command": "actuated",
    "requested": "actuated",
    "supervised": "supervised",
}


def _panel_series(
    meta: dict[str, Any], rows: np.ndarray, panel: dict[str, Any]
) -> list[tuple[str, np.ndarray]]:
    """(label, values) for each line of a panel."""
    field = panel["field"]
    scale = float(panel.get("scale", 1.0))
    if field in _SIGNAL_FIELDS:
        spec = meta["signals"][_SIGNAL_FIELDS[field]]
        if "signals" in panel:  # named signals, whatever their group (tip.x_mm with tip.y_mm)
            names = [name for name, _unit in spec]
            return [(n, rows[field][:, names.index(n)] * scale) for n in panel["signals"] if n in names]
        group = panel.get("group")
        out = []
        for i, (name, _unit) in enumerate(spec):
            prefix, _, suffix = name.partition(".")
            if group is None or suffix == group:
                out.append((prefix if group else name, rows[field][:, i] * scale))
        return out
    values = rows[field].astype(float) * scale
    if panel.get("relative"):
        finite = values[np.isfinite(values)]
        if len(finite):
            values = values - finite[0]
    return [(field, values)]


def default_panels(meta: dict[str, Any]) -> list[dict[str, Any]]:
    """Without a rig's layout: commands, then each observed group, then the extras."""
    panels: list[dict[str, Any]] = [{"field": "command", "label": "command"}]
    groups = sorted({n.partition(".")[2] for n, _ in meta["signals"]["observed"]})
    panels += [{"field": "observed", "group": g, "label": g} for g in groups]
    panels += [{"field": name, "label": f"{name} ({unit})"} for name, unit in meta.get("extras", [])]
    return panels


def state_spans(t: np.ndarray, state: np.ndarray) -> list[tuple[int, float, float]]:
    """(state code, start, end) for each stretch of one state, end being the next stretch's start."""
    if not len(state):
        return []
    edges = np.flatnonzero(np.diff(state.astype(np.int16))) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [len(state) - 1]))
    return [(int(state[a]), float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]


def activation_marks(
    t: np.ndarray, seq: np.ndarray, activations: list[dict[str, Any]] | None
) -> list[tuple[float, str]]:
    """(time, label) of every policy swap the rows show (policy_seq steps up), named from the summary's
    activations where it is known: the telemetry itself counts swaps but cannot hold names."""
    marks = []
    for i in np.flatnonzero(np.diff(seq.astype(np.int64)) != 0) + 1:
        n = int(seq[i])
        a = activations[n] if activations and n < len(activations) else None
        marks.append((float(t[i]), f"{a['name']} v{a['version']}" if a else f"policy #{n}"))
    return marks


def _title(meta: dict[str, Any], marks: list[tuple[float, str]]) -> str:
    pol = meta["policy"]
    head = f"{meta['rig']} ({meta.get('kind', '')}): {pol['name']} v{pol['version']} ({pol['kind']})"
    return head + "".join(f" → {label} at {at:.2f} s" for at, label in marks)


def plot_run(telemetry: Path, out: Path, activations: list[dict[str, Any]] | None = None) -> Path:
    """`activations`: the run summary's for this rig; by default read from the `.stats.json` beside."""
    header, rows = read_telemetry(telemetry)
    meta = header["meta"]
    if "signals" not in meta:
        raise ValueError(
            f"{telemetry}: a telemetry file from an older spinal (no signal table); re-run to plot it"
        )
    panels = meta.get("plot") or default_panels(meta)
    t = (rows["t_ns"] - rows["t_ns"][0]) / 1e9 if len(rows) else np.zeros(0)
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(8, 2.6 * len(panels)), squeeze=False)
    if activations is None:
        summary = summary_beside(Path(telemetry)) or {}
        activations = ((summary.get("rigs") or {}).get(meta["rig"]) or {}).get("activations")
    spans = state_spans(t, rows["state"]) if len(rows) else []
    marks = activation_marks(t, rows["policy_seq"], activations) if len(rows) else []
    for ax, panel in zip(axes[:, 0], panels, strict=True):
        series = _panel_series(meta, rows, panel)
        for label, values in series:
            ax.plot(t, values, label=label, lw=1)
        for y in panel.get("lines", []):
            ax.axhline(y, color="k", ls=":", lw=0.8)
        if len(series) > 1:
            ax.legend(ncol=min(len(series), 8), fontsize=8, loc="upper right")
        ax.set_ylabel(panel.get("label", panel["field"]))
        for code, a, b in spans:
            if code in STATE_SHADES:
                ax.axvspan(a, b, color=STATE_SHADES[code][1], lw=0, zorder=0)
        for at, _label in marks:
            ax.axvline(at, color="k", ls="--", lw=0.9)
    top = axes[0, 0]
    for at, label in marks:
        top.annotate(label, (at, 1.0), xycoords=("data", "axes fraction"), rotation=90, va="top", fontsize=7)
    shown = sorted({code for code, _a, _b in spans if code in STATE_SHADES})
    if shown:
        patches = [
            matplotlib.patches.Patch(color=STATE_SHADES[c][1], label=STATE_SHADES[c][0]) for c in shown
        ]
        fig.legend(handles=patches, loc="lower center", ncol=len(patches), fontsize=8, frameon=False)
    axes[-1, 0].set_xlabel("time (s); shaded: the safety state where not RUNNING; dashed: an activation")
    fig.suptitle(_title(meta, marks), fontsize=10)
    fig.tight_layout(rect=(0, 0.04 if shown else 0, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
