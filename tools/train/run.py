"""Run a setup on a backend and write what a training run leaves behind: the policy file with its
provenance, the learning curve, the before/after rollouts and a JSON summary."""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinal.policies import dmp, schedule, synergy
from spinal.policies.bundle import atomic_write, pack_bundle
from spinal.rt import strict_json
from spinal.tools.train import finger_rollout, pi2, pi2_dmp
from spinal.tools.train.backends import make_backend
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
            result = pi2.train(setup.learner, init.gain_ma_per_mm, init.reference_m, rollout, pool, on_trial)
        else:
            result = pi2_dmp.train(setup.learner, setup.initial, rollout, pool, on_trial)
        n = pool.workers
        cpu = _cpu_s() - cpu0  # before the workers go (Ray's are not our children once stopped)
    return RunReport(setup, result, backend, n, time.perf_counter() - start, cpu, os.getloadavg())


def policy_file(report: RunReport) -> bytes:
    """The learned policy as the daemon loads it, with the trainer's provenance."""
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
    manifest = finger_rollout.manifest_for(
        result.kind,
        spec.names,  # type: ignore[attr-defined]
        spec.rate_hz,
        name=setup.name,
        version=str(setup.learner.seed),
        provenance=_plain(provenance),
    )
    return pack_bundle(manifest, ENCODERS[result.kind](result.payload))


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


def summary(report: RunReport) -> dict[str, Any]:
    """The JSON summary: costs, the task's headline before and after, rollouts and what it took."""
    setup, result = report.setup, report.result
    curve = result.curve
    base = curve[0].mean
    headline = "travel_cm" if setup.rig_task.task == finger_rollout.SWITCH else "rotation_deg"

    def heads(record: pi2.TrialRecord) -> list[float]:
        return [round(finger_rollout.travel(setup.rig_task, tr), 3) for tr in record.traces]

    def at_end(record: pi2.TrialRecord) -> float:
        tr = record.traces[0]
        if "switch_m" in tr:
            return round(100.0 * float(tr["switch_m"][0] - tr["switch_m"][-1]), 3)
        return round(float(np.degrees(tr["knob_rad"][-1] - tr["knob_rad"][0])), 3)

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
            f"initial_{headline}": float(np.mean(heads(curve[0]))),
            f"final_{headline}": float(np.mean(heads(curve[-1]))),
            f"final_{headline}_at_end": at_end(curve[-1]),
            "rollouts": result.rollouts,
            "wall_s": round(report.wall_s, 2),
            "cpu_s": round(report.cpu_s, 2),
            "backend": report.backend,
            "workers": report.workers,
            "load_avg": [round(x, 2) for x in report.load_avg],
            "curve": [
                {
                    "trial": r.trial,
                    "mean": r.mean,
                    "std": r.std,
                    "normalised_mean": r.mean / base,
                    "normalised_std": r.std / base,
                    headline: heads(r),
                }
                for r in curve
            ],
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
        "curve": out / "learning_curve.png",
        "rollouts": out / "rollouts.png",
        "summary": out / "summary.json",
    }
    atomic_write(paths["policy"], policy_file(report))
    doc = summary(report)
    plot_learning(paths["curve"], {setup.name: [(f"seed {setup.learner.seed}", doc["curve"])]})
    spec = finger_rollout.task_config(setup.rig_task).rig()
    first, last = result.curve[0], result.curve[-1]
    plot_rollouts(
        paths["rollouts"],
        {
            f"before learning (trial {first.trial})": first.traces[0],
            f"after learning (trial {last.trial})": last.traces[0],
        },
        spec.names,  # type: ignore[attr-defined]
        spec.rate_hz,
    )
    np.savez_compressed(out / "rollouts.npz", **_traces(first, "before"), **_traces(last, "after"))
    paths["traces"] = out / "rollouts.npz"
    doc["files"] = {k: str(v.name) for k, v in paths.items()}
    strict_json.write(paths["summary"], doc)
    return paths


def _traces(record: pi2.TrialRecord, tag: str) -> dict[str, np.ndarray]:
    return {f"{tag}_{k}": np.asarray(v) for k, v in record.traces[0].items()}
