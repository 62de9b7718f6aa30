"""One FES run (one seed through sysid, PPO, PID tuning and the testing session) as one small JSON record:
what the results page is made from, committed beside it (`docs/data/fes/`), so that the page can be
regenerated and checked without rerunning anything.

A record holds summaries, not telemetry: per subject the surrogates' validation (every form) and the step
probes' IV models, per task the PID design and the PPO training's outcome, per repetition of the testing
session its measures (and the reward's two terms on the rig), per task and controller the dissimilarity,
and the trajectories of the four tasks the papers' figures show. Floats are rounded to 6 significant
digits, so a record reads the same wherever it was written from the same run.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from spinal.rt import strict_json
from spinal.tools.fes import store
from spinal.tools.fes.session import TaskResult
from spinal.tools.fes.tasks import TASKS, subject_tasks

FORMAT = "spinal-fes-run"
VERSION = 1
FIGURE_TASKS = ("s4-low", "s4-high", "s6-high", "s6-low")
ALPHA = 10.0  # the reward's α (Eq. 2), with φ̈ per sample (dt²), as the environments take it
DT = 0.04
IV_KEYS = ("b1", "a1", "a2", "dc_gain_deg_per_us", "rms_deg", "r2")


def rounded(value: Any, digits: int = 6) -> Any:
    """`value` with every float rounded to `digits` significant digits (NaN and ±inf become None)."""
    if isinstance(value, bool) or value is None or isinstance(value, int | str):
        return value
    if isinstance(value, float | np.floating):
        v = float(value)
        return float(f"{v:.{digits}g}") if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {str(k): rounded(v, digits) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [rounded(v, digits) for v in value]
    raise TypeError(f"{type(value).__name__} is not a record value")


def reward_terms(
    phi: list[float], phidot: list[float], phiddot: list[float], target_deg: float
) -> dict[str, float]:
    """Eq. 2's return over one repetition on the rig, split: Σ −(φᵗ − φ)² and Σ −α·φ̈·dt² over the readings
    after the first (the states the actions produced), and what the second telescopes to when φ̈ is the
    difference of successive velocities, −α·dt·(φ̇_I − φ̇_0)."""
    p, a = np.asarray(phi[1:], dtype=np.float64), np.asarray(phiddot[1:], dtype=np.float64)
    a = np.where(np.isfinite(a), a, 0.0)
    return {
        "reward_tracking": float(-((target_deg - p) ** 2).sum()),
        "reward_acceleration": float(-(ALPHA * a * DT**2).sum()),
        "reward_acceleration_telescoped": float(-ALPHA * DT * (phidot[-1] - phidot[0])),
    }


def evaluation_record(results: list[TaskResult]) -> dict[str, Any]:
    """The testing session's part of a record: the trials' measures, the dissimilarities, the figures'
    trajectories."""
    trials = []
    dissimilarity: dict[str, dict[str, float]] = {}
    trajectories: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in results:
        for t in r.trials:
            trials.append({**t.as_row(), **reward_terms(t.phi, t.phidot, t.phiddot, t.target_deg)})
        if len(r.trials) > 1:
            dissimilarity.setdefault(r.task.name, {})[r.controller] = r.dissimilarity_deg
        if r.task.name in FIGURE_TASKS:
            trajectories.setdefault(r.task.name, {})[r.controller] = [
                {"phi": t.phi, "codes": t.codes, "signed_width_us": t.signed_width_us} for t in r.trials
            ]
    return {"trials": trials, "dissimilarity": dissimilarity, "trajectories": trajectories}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_record(
    seed: int,
    sysid_dir: Path,
    policy_dir: Path,
    results: list[TaskResult],
    protocol: dict[str, Any],
    costs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The whole record of one run: the `spinal sysid fes` directory, the policies directory (PPO and PID
    JSON beside their files) and the testing session's results. Subjects or tasks missing on disk are
    left out (a partial run gives a partial record)."""
    surrogates: dict[str, Any] = {}
    steps: dict[str, Any] = {}
    for n in sorted({t.subject for t in TASKS}):
        d = store.subject_dir(sysid_dir, n)
        if (d / "surrogate.json").is_file():
            doc = store.read_json(d / "surrogate.json")
            acq = doc.get("acquisition", {})
            surrogates[f"s{n}"] = {
                "form": doc.get("form"),
                "forms": doc.get("forms", {}),
                "samples": acq.get("samples"),
                "start_deg": acq.get("start_deg"),
                "config": doc.get("config", {}),
            }
        for ch in sorted({t.agonist for t in subject_tasks(n)}):
            if (d / f"step_{ch}.json").is_file():
                doc = store.read_json(d / f"step_{ch}.json")
                steps.setdefault(f"s{n}", {})[ch] = {
                    "probe": doc["probe"],
                    "iv": {
                        k: doc["iv"][k] for k in ("b1", "a1", "a2", "dc_gain_deg_per_us", "rms_deg", "r2")
                    },
                    "final_deg_mean": doc["final_deg_mean"],
                }
    pid: dict[str, Any] = {}
    ppo: dict[str, Any] = {}
    for t in TASKS:
        pid_json, ppo_json = policy_dir / f"fes_pid_{t.name}.json", policy_dir / f"fes_ppo_{t.name}.json"
        if pid_json.is_file():
            doc = store.read_json(pid_json)
            pid[t.name] = {"model": doc["model"], "tuning": doc["tuning"], "design": doc["design"]}
        if ppo_json.is_file():
            doc = store.read_json(ppo_json)
            history = doc.get("history", [])
            ppo[t.name] = {
                "iterations": len(history),
                "final_mean_return": doc.get("final_mean_return"),
                "first_mean_return": history[0]["mean_return"] if history else None,
                "cpu_s": doc.get("cpu_s"),
                "policy_sha256": _sha256(policy_dir / f"fes_ppo_{t.name}.spol"),
            }
    record = {
        "format": FORMAT,
        "version": VERSION,
        "seed": seed,
        "protocol": protocol,
        "costs": costs or {},
        "surrogates": surrogates,
        "steps": steps,
        "pid": pid,
        "ppo": ppo,
        **evaluation_record(results),
    }
    return rounded(record)


def write(path: Path, record: dict[str, Any]) -> Path:
    """The record as compact JSON, one line (it is data, not a document; the page is the document)."""

    from spinal.policies.bundle import atomic_write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (strict_json.dumps(record, compact=True, sort_keys=True) + "\n").encode())
    return path


def check(record: Any, where: str) -> dict[str, Any]:
    """`record` if it is a run record this version reads; ValueError naming `where` otherwise."""
    if not isinstance(record, dict) or record.get("format") != FORMAT or record.get("version") != VERSION:
        raise ValueError(f"{where}: not a {FORMAT} version {VERSION} record")
    return record
