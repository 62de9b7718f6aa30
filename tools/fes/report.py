"""One run's testing session as the tables of `spinal evaluate fes`'s summary.json: seed 003's Table II
(mean ± s.e. per controller and target, the mixed model's p), seed 004's Table II (mean ± s.d. per
task), the overshoot share and dissimilarity. The results page is `spinal.tools.fes.page`'s, from the
runs' records."""

from __future__ import annotations

from typing import Any

import numpy as np

from spinal.tools.evaluate import fes_metrics
from spinal.tools.fes import stats
from spinal.tools.fes.session import CONTROLLERS, TaskResult
from spinal.tools.fes.tasks import SEED_003, SEED_004


def rows_of(results: list[TaskResult]) -> list[dict[str, Any]]:
    return [t.as_row() for r in results for t in r.trials]


def _by(results: list[TaskResult], controller: str, *, level: str | None = None, subjects=None) -> list:
    return [
        t
        for r in results
        if r.controller == controller
        and (level is None or r.task.level == level)
        and (subjects is None or r.task.subject in subjects)
        for t in r.trials
    ]


def table_003(results: list[TaskResult]) -> dict[str, Any] | None:
    """Seed 003's Table II on S1–S5: cells per metric, the mixed model's p, and the paper's row (None
    when no S1–S5 trial was run)."""
    rows = [r for r in rows_of(results) if r["subject"] in SEED_003]
    if not rows:
        return None
    out: dict[str, Any] = {"metrics": {}, "n": {}}
    for metric, _label in stats.METRICS:
        cells = {}
        for c in CONTROLLERS:
            for level in ("low", "high"):
                vals = [getattr(t, metric) for t in _by(results, c, level=level, subjects=SEED_003)]
                cells[f"{c} {level}"] = stats.mean_se(vals)
        out["metrics"][metric] = {"cells": cells, "p": stats.mixed_model(rows, metric)}
    for c in CONTROLLERS:
        trials = _by(results, c, subjects=SEED_003)
        out.setdefault("overshoot_share", {})[c] = fes_metrics.overshoot_share(
            [fes_metrics.Repetition(t.e_abs_deg, t.smoothness, t.i_set_s, t.overshoot) for t in trials]
        )
        out.setdefault("settled", {})[c] = [sum(t.i_set_s is not None for t in trials), len(trials)]
        d = [r.dissimilarity_deg for r in results if r.controller == c and r.task.subject in SEED_003]
        out.setdefault("dissimilarity", {})[c] = [
            float(np.median(d)),
            *map(float, np.percentile(d, [25, 75])),
        ]
    return out


def table_004(results: list[TaskResult]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for r in results:
        if r.task.subject not in SEED_004:
            continue
        cell = {m: stats.mean_sd([getattr(t, m) for t in r.trials]) for m, _ in stats.METRICS}
        cell["d"] = r.dissimilarity_deg
        cell["settled"] = sum(t.i_set_s is not None for t in r.trials)
        cell["overshoot_share"] = float(np.mean([t.overshoot for t in r.trials]))
        out.setdefault(r.task.name, {})[r.controller] = cell
    return out


def per_subject(results: list[TaskResult]) -> list[dict[str, Any]]:
    out = []
    for r in results:
        i_set = [t.i_set_s for t in r.trials if t.i_set_s is not None]
        out.append(
            {
                "task": r.task.name,
                "controller": r.controller,
                "target_deg": r.task.target_deg,
                "e_abs_deg": float(np.mean([t.e_abs_deg for t in r.trials])),
                "smoothness": float(np.mean([t.smoothness for t in r.trials])),
                "i_set_s": float(np.mean(i_set)) if i_set else None,
                "settled": len(i_set),
                "overshoot_share": float(np.mean([t.overshoot for t in r.trials])),
                "d_deg": r.dissimilarity_deg,
                "pulses": float(np.mean([sum(t.pulses.values()) for t in r.trials])),
            }
        )
    return out
