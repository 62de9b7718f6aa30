"""Run a setup on a backend and write what a training run leaves behind: the policy file with its
provenance, the learning curve, the before/after rollouts and a JSON summary."""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spinal.policies import dmp, schedule, synergy
from spinal.policies.bundle import atomic_write, pack_bundle
from spinal.rt import strict_json
from spinal.tools.learn.backends import make_backend
from spinal.tools.train import finger_rollout, pi2, pi2_dmp
from spinal.tools.train.experiments import Setup
from spinal.tools.train.pi2 import TrainingResult, TrialProgress

ENCODERS: dict[str, Callable[[Any], bytes]] = {
    schedule.KIND: schedule.encode_payload,
    dmp.KIND: dmp.encode_payload,
    synergy.KIND: synergy.encode_payload,
}


@dataclass
class RunReport:
    """A finished training run and what it cost."""

    setup: Setup
    result: TrainingResult
    backend: str
    workers: int
    wall_s: float
    cpu_s: float  # this process and every process below it (pool workers, Ray's processes)
    load_avg: tuple[float, float, float]
    explored: list[float] = field(default_factory=list)  # each trial's largest exploring headline


def _descendants_cpu_s() -> float:
    """CPU seconds of every live process below this one (pool workers; Ray's raylet and workers), from
    /proc: hand-read because psutil is not a dependency; 0 where /proc is missing."""
    tick = os.sysconf("SC_CLK_TCK")
    parent: dict[int, int] = {}
    cpu: dict[int, float] = {}
    for entry in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = entry.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended while we looked
            continue
        pid = int(entry.parent.name)
        parent[pid] = int(fields[1])
        cpu[pid] = (int(fields[11]) + int(fields[12])) / tick
    me, total = os.getpid(), 0.0
    for pid, seconds in cpu.items():
        p = parent.get(pid)
        while p is not None and p > 1 and p != me:
            p = parent.get(p)
        if p == me:
            total += seconds
    return total


def _cpu_s() -> float:
    """This process, its reaped children, and its live descendants."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime + _descendants_cpu_s()


def train(
    setup: Setup,
    backend: str = "process",
    workers: int | None = None,
    address: str | None = None,
    on_trial: Callable[[TrialProgress], None] | None = None,
) -> RunReport:
    """PI² on the setup, its rollouts wherever `backend` runs them (each worker with its own emulator)."""
    start, cpu0 = time.perf_counter(), _cpu_s()
    explored: list[float] = []

    def progress(p: TrialProgress) -> None:
        explored.append(max(finger_rollout.travel(setup.rig_task, r.trace) for r in p.rollouts))
        if on_trial is not None:
            on_trial(p)

    with make_backend(
        backend,
        workers=workers,
        address=address,
        initializer=finger_rollout.init_worker,
        initargs=(setup.rig_task,),
    ) as pool:
        rollout = finger_rollout.run_in_worker
        if isinstance(setup.learner, pi2.VariableImpedanceConfig):
            init = setup.initial
            result = pi2.train(setup.learner, init.gain_ma_per_mm, init.reference_m, rollout, pool, progress)
        else:
            result = pi2_dmp.train(setup.learner, setup.initial, rollout, pool, progress)
        n = pool.workers
        cpu = _cpu_s() - cpu0  # before the workers go (Ray's are not our children once stopped)
    wall = time.perf_counter() - start
    return RunReport(setup, result, backend, n, wall, cpu, os.getloadavg(), [round(x, 3) for x in explored])


def policy_file(report: RunReport, final: bool = False) -> bytes:
    """The learned policy as the daemon loads it, with the trainer's provenance: the best noise-free
    evaluation that did not trip (or, `final`, the controls after the last trial)."""
    setup, result = report.setup, report.result
    cfg = finger_rollout.task_config(setup.rig_task)
    spec = cfg.rig()
    provenance = {
        **result.provenance,
        "demonstration_sha256": setup.demonstration_sha256,
        "setup": setup.name,
        "task": asdict(setup.rig_task),
        "notes": setup.notes,
        "rollouts": result.rollouts,
        "trainer": "spinal train",
    }
    if final:
        provenance["policy"] = f"final controls, after trial {setup.learner.trials}"
    manifest = finger_rollout.manifest_for(
        result.kind,
        spec.names,  # type: ignore[attr-defined]
        spec.rate_hz,
        name=setup.name,
        version=str(setup.learner.seed),
        provenance=_plain(provenance),
    )
    payload = result.final_payload if final else result.payload
    return pack_bundle(manifest, ENCODERS[result.kind](payload))


def _plain(x: Any) -> Any:
    """JSON/msgpack-ready values (tuples to lists, numpy scalars to floats)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def evaluation_doc(task: finger_rollout.RigTask, record: pi2.TrialRecord, base: float) -> dict[str, Any]:
    """One noise-free evaluation in the summary: costs, headline per rollout, trips, largest excursion."""
    headline = "travel_cm" if task.task == finger_rollout.SWITCH else "rotation_deg"
    return {
        "trial": record.trial,
        "mean": record.mean,
        "std": record.std,
        "normalised_mean": record.mean / base,
        "normalised_std": record.std / base,
        headline: [round(finger_rollout.travel(task, tr), 3) for tr in record.traces],
        "at_end": [round(finger_rollout.at_end(task, tr), 3) for tr in record.traces],
        "tripped": [bool(t) for t in record.tripped],
        "max_excursion_mm": [round(1000.0 * float(np.abs(tr["length_m"]).max()), 2) for tr in record.traces],
    }


def summary(report: RunReport) -> dict[str, Any]:
    """The JSON summary: costs, the task's headline before, at the best evaluation and after the last
    trial, the rollouts, the trips, and what it took."""
    setup, result = report.setup, report.result
    curve = result.curve
    base = curve[0].mean
    headline = "travel_cm" if setup.rig_task.task == finger_rollout.SWITCH else "rotation_deg"
    docs = [evaluation_doc(setup.rig_task, r, base) for r in curve]
    best = next(d for d in docs if d["trial"] == result.best_trial)

    def mean(doc: dict[str, Any], key: str) -> float:
        return float(np.mean(doc[key]))

    spec = finger_rollout.task_config(setup.rig_task).rig()
    return _plain(
        {
            "setup": setup.name,
            "kind": result.kind,
            "tendons": list(spec.names),  # type: ignore[attr-defined]
            "rate_hz": spec.rate_hz,
            "notes": setup.notes,
            "seed": setup.learner.seed,
            "trials": setup.learner.trials,
            "initial_cost": base,
            "final_cost": curve[-1].mean,
            "final_cost_normalised": curve[-1].mean / base,
            "best_trial": result.best_trial,
            "best_cost_normalised": best["normalised_mean"],
            f"initial_{headline}": mean(docs[0], headline),
            f"best_{headline}": mean(best, headline),
            f"best_{headline}_at_end": mean(best, "at_end"),
            f"final_{headline}": mean(docs[-1], headline),
            f"final_{headline}_at_end": mean(docs[-1], "at_end"),
            "policy_file_holds": "best",
            "rollouts": result.rollouts,
            "tripped_rollouts": result.tripped,
            "faulted_rollouts": result.faulted,
            "diagnostics": result.diagnostics,
            "wall_s": round(report.wall_s, 2),
            "cpu_s": round(report.cpu_s, 2),
            "backend": report.backend,
            "workers": report.workers,
            "load_avg": [round(x, 2) for x in report.load_avg],
            "curve": docs,
            f"explored_{headline}_max": report.explored,
            "provenance": result.provenance,
        }
    )


def write_outputs(report: RunReport, out: Path) -> dict[str, Path]:
    """Policy file, learning curve, before/after rollouts and summary.json in `out`."""
    from spinal.tools.train_plots import plot_learning, plot_rollouts

    out.mkdir(parents=True, exist_ok=True)
    setup, result = report.setup, report.result
    paths = {
        "policy": out / f"{setup.name}.spol",
        "final_policy": out / f"{setup.name}-final.spol",
        "curve": out / "learning_curve.png",
        "rollouts": out / "rollouts.png",
        "summary": out / "summary.json",
    }
    atomic_write(paths["policy"], policy_file(report))
    atomic_write(paths["final_policy"], policy_file(report, final=True))
    doc = summary(report)
    plot_learning(paths["curve"], {setup.name: [(f"seed {setup.learner.seed}", doc["curve"])]})
    spec = finger_rollout.task_config(setup.rig_task).rig()
    first, last = result.curve[0], result.curve[-1]
    best = next(r for r in result.curve if r.trial == result.best_trial)
    plot_rollouts(
        paths["rollouts"],
        {
            f"before learning (trial {first.trial})": first.traces[0],
            f"best evaluation (trial {best.trial})": best.traces[0],
            f"after learning (trial {last.trial})": last.traces[0],
        },
        spec.names,  # type: ignore[attr-defined]
        spec.rate_hz,
    )
    np.savez_compressed(
        out / "rollouts.npz", **_traces(first, "before"), **_traces(best, "best"), **_traces(last, "after")
    )
    paths["traces"] = out / "rollouts.npz"
    doc["files"] = {k: str(v.name) for k, v in paths.items()}
    strict_json.write(paths["summary"], doc)
    return paths


def _traces(record: pi2.TrialRecord, tag: str) -> dict[str, np.ndarray]:
    return {f"{tag}_{k}": np.asarray(v) for k, v in record.traces[0].items()}
