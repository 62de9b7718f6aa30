"""Figures of the soft arm's evaluation in the layout of seed 002 Fig. 9, drawn from evaluation records
(`soft.record`): (a) the stiffness map with the targets and the solutions the rig reached, (b) accumulated
reward per episode (mean and the spread over seeds and builds), (c) the solutions on the 2-D reward
matrix, (d) the position-only variant against both objectives; and two of ours: plan length against the
shortest path, and the same policies on their own build and on builds the memory was not measured on."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from spinal.tools.identify.soft_memory import Memory
from spinal.tools.train.sarsa_reward import reward_matrix

BOTH, POSITION = "position+stiffness", "position only"
CONFIG_COLOURS = {"I": "magenta", "II": "cyan"}
Runs = list[dict[str, Any]]


def learning_figure(curves: dict[str, list[np.ndarray]], out: Path) -> Path:
    """Accumulated reward per episode: each label's mean, and its runs' range shaded."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, runs in curves.items():
        r = np.array(runs, dtype=float)
        x = np.arange(1, r.shape[1] + 1)
        (line,) = ax.plot(x, r.mean(axis=0), lw=2, label=f"{label}, {len(r)} runs")
        if len(r) > 1:
            ax.fill_between(x, r.min(axis=0), r.max(axis=0), color=line.get_color(), alpha=0.15, lw=0)
    ax.set(xlabel="episode", ylabel="accumulated reward (20 trials)", title="Learning on the memory")
    ax.set_yscale("symlog", linthresh=10.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _runs(runs: Runs, group: str | None = None, variant: str | None = None) -> Runs:
    return [
        r
        for r in runs
        if (group is None or r["group"] == group) and (variant is None or r["variant"] == variant)
    ]


def figure9(runs: Runs, memory: Memory, out: Path) -> list[Path]:
    """Fig. 9 (a)-(d) and our two figures, from record runs; (a) draws `memory` and its own runs."""
    out.mkdir(parents=True, exist_ok=True)
    own = [r for r in runs if r.get("memory_seed", memory.seed) == memory.seed]
    return [
        _stiffness_map(own, memory, out / "soft_fig9a_stiffness_map.png"),
        _returns(runs, out / "soft_fig9b_returns.png"),
        _matrix(runs, out / "soft_fig9c_reward_matrix.png"),
        _position_only(runs, out / "soft_fig9d_position_only.png"),
        _plans(runs, out / "soft_plans.png"),
        _builds(runs, out / "soft_builds.png"),
    ]


def _stiffness_map(runs: Runs, memory: Memory, out: Path) -> Path:
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    tip = memory.flat_tip() / 10.0
    sc = ax.scatter(
        tip[:, 0], tip[:, 1], tip[:, 2], c=memory.flat_stiffness(), cmap="viridis", s=8, alpha=0.6
    )
    fig.colorbar(sc, ax=ax, shrink=0.6, label="axial stiffness (N/cm)")
    seen: set[str] = set()
    for r in _runs(runs, "main", BOTH):
        colour = CONFIG_COLOURS.get(r["config"], "red")
        if r["name"] not in seen:
            seen.add(r["name"])
            t = np.array(r["target_tip_mm"]) / 10.0
            ax.scatter(*t, s=120, facecolors="none", edgecolors=colour, linewidths=2)
            ax.text(*t, f" {r['name']} {r['target_stiffness_n_per_cm']:.2f}", color="k", fontsize=8)
        if r["rig"]["tip_mm"] is not None:
            ax.scatter(*(np.array(r["rig"]["tip_mm"]) / 10.0), marker="x", c="k", s=25)
    main = _runs(runs, "main")
    if main:
        ax.scatter(*(memory.flat_tip()[main[0]["start"]] / 10.0), s=50, c="red")
    ax.set(xlabel="x (cm)", ylabel="y (cm)", zlabel="z (cm)")
    ax.set_title(
        f"(a) stiffness map (build {memory.seed}); targets: magenta (I), cyan (II); rig solutions x; "
        "start red",
        fontsize=9,
    )
    ax.invert_zaxis()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _returns(runs: Runs, out: Path) -> Path:
    curves: dict[str, list[np.ndarray]] = {}
    for r in _runs(runs, "main", BOTH):
        curves.setdefault(f"{r['name']} ({r['config']})", []).append(np.array(r["returns"]))
    return learning_figure(dict(sorted(curves.items())), out)


def _regions(runs: Runs) -> tuple[np.ndarray, np.ndarray]:
    m = reward_matrix()
    rig = [r["rig"] for r in runs if r["rig"]["stiffness_error_n_per_cm"] is not None]
    pos = np.array([x["reach_error_mm"] for x in rig])
    stiff = np.array([x["stiffness_error_n_per_cm"] for x in rig])
    return m.regions(pos, stiff)


def _matrix(runs: Runs, out: Path) -> Path:
    m = reward_matrix()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    rng = np.random.default_rng(0)
    for ax, variant in zip(axes, (BOTH, POSITION), strict=True):
        values = reward_matrix(position_only=variant == POSITION).values
        ax.imshow(np.log10(1.0 - values), cmap="Greys", origin="lower")
        for i in range(values.shape[0]):
            for j in range(values.shape[1]):
                ax.text(j, i, f"{values[i, j]:g}", ha="center", va="center", fontsize=7, color="tab:red")
        mine = _runs(runs, variant=variant)
        i, j = _regions(mine)
        jitter = rng.uniform(-0.3, 0.3, (2, len(i)))
        ax.scatter(j + jitter[1], i + jitter[0], s=14, c="tab:blue", edgecolors="k", linewidths=0.3)
        ax.set(
            xlabel=f"stiffness region (edges {list(m.stiffness_edges_n_per_cm)} N/cm)",
            ylabel=f"position region (edges {list(m.position_edges_mm)} mm)",
            title=f"(c) {len(i)} rig solutions, own build: {variant}",
        )
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _position_only(runs: Runs, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 5))
    for variant, marker, colour in ((BOTH, "o", "tab:blue"), (POSITION, "^", "tab:orange")):
        mine = [
            r["rig"] for r in _runs(runs, "main", variant) if r["rig"]["stiffness_error_n_per_cm"] is not None
        ]
        ax.scatter(
            [x["reach_error_mm"] for x in mine],
            [x["stiffness_error_n_per_cm"] for x in mine],
            marker=marker,
            c=colour,
            alpha=0.7,
            label=f"{variant} ({len(mine)} runs)",
        )
    ax.axvline(1.5, color="k", ls=":", lw=1)
    ax.axhline(0.2, color="k", ls=":", lw=1)
    ax.set(
        xlabel="reaching error on the rig (mm)",
        ylabel="|stiffness error| on the rig (N/cm)",
        title="(d) main targets, own build: both objectives against position only",
    )
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _plans(runs: Runs, out: Path) -> Path:
    """Plan length over the shortest path on the memory: ours against the paper's literal schedule."""
    mine = [r for r in _runs(runs, variant=BOTH) if r["learning"]["shortest_path"]]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    top = 1
    for k, (key, label) in enumerate(
        (("learning", "ours"), ("literal", "literal ε schedule, plan replayed"))
    ):
        ratios = [r[key]["plan_length"] / r[key]["shortest_path"] for r in mine if key in r]
        if not ratios:
            continue
        top = max(top, int(np.ceil(max(ratios))))
        edges = np.arange(0.5, top + 1.5, 0.5)
        ax.hist(ratios, bins=edges, alpha=0.6, label=f"{label} ({len(ratios)} runs)", color=f"C{k}")
    ax.axvline(2.0, color="k", ls=":", lw=1, label="twice the shortest path")
    ax.set(xlabel="plan length / shortest path", ylabel="runs", title="Plans learned on the memory")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _builds(runs: Runs, out: Path) -> Path:
    """The same policy files on the build their memory was measured on and on other builds."""
    mine = _runs(runs, variant=BOTH)
    own = [r["rig"] for r in mine]
    other = [x for r in mine for x in r.get("other_builds", {}).values()]
    alone = [r["critics_alone_rig"] for r in mine if "critics_alone_rig" in r]
    fig, ax = plt.subplots(figsize=(7, 5))
    for rig, marker, colour, label in (
        (own, "o", "tab:blue", "own build"),
        (other, "s", "tab:red", "other builds"),
        (alone, "x", "0.4", "critics alone, own build"),
    ):
        rig = [x for x in rig if x["stiffness_error_n_per_cm"] is not None]
        ax.scatter(
            [x["reach_error_mm"] for x in rig],
            [x["stiffness_error_n_per_cm"] for x in rig],
            marker=marker,
            c=colour,
            alpha=0.6,
            label=f"{label}: {sum(x['solved'] for x in rig)} of {len(rig)} solved",
        )
    ax.axvline(1.5, color="k", ls=":", lw=1)
    ax.axhline(0.2, color="k", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set(
        xlabel="reaching error (mm)", ylabel="|stiffness error| (N/cm)", title="Position and stiffness runs"
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
