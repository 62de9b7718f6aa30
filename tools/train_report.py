"""Side-by-side figures and table of finished training runs (the folders `spinal train` writes): learning
curves laid out as seed 000 Fig. 6 (experiments 1–3) and seed 001 Fig. 7–8 (tasks 1–4, tendon and synergy
space), the learned rollouts as seed 000 Fig. 5, and one Markdown table row per run.

    .venv/bin/python -m spinal.tools.train_report RUNS_DIR --img docs/img
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from spinal.tools.paths import DOCS
from spinal.tools.train_plots import plot_learning, plot_rollouts

EXPERIMENTS = {"pi2-exp1": "1: gains", "pi2-exp2": "2: gains + references", "pi2-exp3": "3: + spring"}


def load_runs(root: Path) -> list[dict[str, Any]]:
    runs = []
    for summary in sorted(root.glob("*/summary.json")):
        doc = json.loads(summary.read_text())
        doc["dir"] = summary.parent
        runs.append(doc)
    return runs


def _panels(runs: list[dict[str, Any]], names: dict[str, str]) -> dict[str, list[tuple[str, Any]]]:
    panels: dict[str, list[tuple[str, Any]]] = defaultdict(list)
    for name, title in names.items():
        for run in sorted((r for r in runs if r["setup"] == name), key=lambda r: r["seed"]):
            panels[title].append((f"seed {run['seed']}", run["curve"]))
    return {k: v for k, v in panels.items() if v}


def figures(runs: list[dict[str, Any]], img: Path) -> list[Path]:
    out = []
    vi = _panels(runs, EXPERIMENTS)
    if vi:
        out.append(plot_learning(img / "pi2_learning_vi.png", vi))
    for space in ("tendon", "synergy"):
        names = {f"pi2-dmp-task{t}-{space}": f"task {t} ({space})" for t in (1, 2, 3, 4)}
        panels = _panels(runs, names)
        if panels:
            out.append(plot_learning(img / f"pi2_learning_dmp_{space}.png", panels))
    first = [r for r in runs if r["seed"] == min(q["seed"] for q in runs if q["setup"] == r["setup"])]
    learned = {
        f"experiment {EXPERIMENTS[r['setup']]}, seed {r['seed']}": _traces(r, "after")
        for name in EXPERIMENTS
        for r in first
        if r["setup"] == name
    }
    if len(learned) > 1:  # seed 000 Fig. 5: the learned rollouts of experiments 1–3 side by side
        vi = next(r for r in first if r["setup"] in EXPERIMENTS)
        out.append(plot_rollouts(img / "pi2_fig5_vi.png", learned, vi["tendons"], vi["rate_hz"]))
    for run in first:
        cols = {"before learning": _traces(run, "before"), "after learning": _traces(run, "after")}
        out.append(
            plot_rollouts(img / f"pi2_rollouts_{run['setup']}.png", cols, run["tendons"], run["rate_hz"])
        )
    return out


def _traces(run: dict[str, Any], tag: str) -> dict[str, np.ndarray]:
    """One noise-free rollout of a run, before or after learning, from its rollouts.npz."""
    traces = np.load(run["dir"] / "rollouts.npz")
    return {k[len(tag) + 1 :]: traces[k] for k in traces.files if k.startswith(tag + "_")}


def table(runs: list[dict[str, Any]]) -> str:
    head = ["run", "seed", "initial", "learned", "learned, at the end", "cost after / before", "rollouts"]
    rows = ["| " + " | ".join([*head, "wall (s)", "CPU (s)"]) + " |", "|" + " --- |" * (len(head) + 2)]
    for r in sorted(runs, key=lambda r: (r["setup"], r["seed"])):
        unit = "cm" if "initial_travel_cm" in r else "°"
        key = "travel_cm" if unit == "cm" else "rotation_deg"
        cells = [
            r["setup"],
            str(r["seed"]),
            f"{r[f'initial_{key}']:.2f} {unit}",
            f"{r[f'final_{key}']:.2f} {unit}",
            f"{r[f'final_{key}_at_end']:.2f} {unit}",
            f"{r['final_cost_normalised']:.3f}",
            str(r["rollouts"]),
            f"{r['wall_s']:.0f}",
            f"{r['cpu_s']:.0f}",
        ]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path, help="folder holding one folder per training run")
    ap.add_argument("--img", type=Path, default=DOCS / "img")
    args = ap.parse_args()
    runs = load_runs(args.runs)
    for path in figures(runs, args.img):
        print(f"wrote {path}")
    print(table(runs))


if __name__ == "__main__":
    main()
