"""Figures in the layout of seed 003's Fig. 2/3 and seed 004's Fig. 2/3: the ten repetitions of a task
overlaid with the target dashed and a star at each setting time (no star: not settled in 2 s), one
trajectory highlighted, and the stimulation train that drove it (RL: one pulse per tick on a channel;
PID: the pulse width)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from spinal.tools.fes.session import TaskResult

DT = 0.04
_CHANNEL_COLOURS = {1: "tab:red", 2: "tab:blue"}


def _highlight(result: TaskResult) -> int:
    """The repetition closest to the mean trajectory (seed 004's "representative of the mean behaviour")."""
    phi = np.array([t.phi for t in result.trials])
    return int(np.argmin(((phi - phi.mean(axis=0)) ** 2).sum(axis=1)))


def _trajectories(ax: Any, result: TaskResult, highlight: int) -> None:
    t = (np.arange(len(result.trials[0].phi)) + 1) * DT
    for k, trial in enumerate(result.trials):
        colour, width = ("black", 1.8) if k == highlight else ("0.65", 0.9)
        ax.plot(t, trial.phi, color=colour, lw=width, zorder=3 if k == highlight else 2)
        if trial.i_set_s is not None:
            i = min(max(round(trial.i_set_s / DT) - 1, 0), len(trial.phi) - 1)  # i_set 0 s: the first reading
            ax.plot(t[i], trial.phi[i] + (1.5 if trial.phi[-1] >= trial.phi[0] else -1.5), "k*", ms=7)
    ax.axhline(result.task.target_deg, color="k", ls="--", lw=1)
    ax.set_ylabel("elbow angle (°)")
    ax.set_xlim(0, t[-1])
    ax.set_title(
        f"{result.controller}: S{result.task.subject} {result.task.level} target "
        f"{result.task.target_deg:g}° (d = {result.dissimilarity_deg:.2f}°)",
        fontsize=9,
    )


def _stimulation(ax: Any, result: TaskResult, highlight: int) -> None:
    trial = result.trials[highlight]
    t = (np.arange(len(trial.codes)) + 1) * DT
    if result.controller == "PID":
        ax.step(t, np.abs(trial.signed_width_us), where="post", color="k")
        ax.set_ylabel("pulse width (µs)")
    else:
        codes = np.array(trial.codes)
        for code, name in ((1, "biceps"), (2, "triceps")):
            at = t[codes == code]
            if at.size:
                ax.vlines(at, 0, 1, color=_CHANNEL_COLOURS[code], label=f"{name} pulse")
        ax.set_ylim(0, 1.2)
        ax.set_yticks([])
        ax.set_ylabel("pulses")
        if codes.any():
            ax.legend(loc="upper right", fontsize=7, frameon=False)
    ax.set_xlim(0, t[-1])


def task_figure(results: list[TaskResult], out: Path) -> Path:
    """One column per controller (RL first): trajectories above, the highlighted train below."""
    fig, axes = plt.subplots(
        2,
        len(results),
        figsize=(5.2 * len(results), 5.2),
        sharex=True,
        gridspec_kw={"height_ratios": [3, 1]},
        squeeze=False,
    )
    for col, result in enumerate(results):
        k = _highlight(result)
        _trajectories(axes[0, col], result, k)
        _stimulation(axes[1, col], result, k)
        axes[1, col].set_xlabel("time (s)")
        for row in (0, 1):  # (a)–(b) the first controller, (c)–(d) the second, as the papers letter them
            tag = chr(ord("a") + 2 * col + row)
            axes[row, col].text(0.01, 0.95, f"({tag})", transform=axes[row, col].transAxes, va="top")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
