"""The evaluation protocol of seed 002 V-F on the emulated soft arm, through the daemon.

Targets come from the memory (the stiffness map of Fig. 6a): in each bending configuration two
stiffness values (the entries at the 25th and 75th percentile of that configuration's stiffness), each
learned from the start the paper fixes (configuration I at the lowest pressures) and repeated five
times (five learning seeds); then ten further start/target pairs drawn from the memory (V-E (ii)).
Every learned policy file runs on the rig in lockstep (episode API: daemon, Dynamixel wire, emulated
devices, MuJoCo): the executor settles on the start, decides at 2 Hz, holds once absorbing, and the
rig's probe then pushes 1 cm to measure the stiffness reached. Scored by the rig's task metrics: the
tracker's tip just before the push against the target (reaching error), the probe's stiffness against
the target (stiffness error), and the time to a solution (learning: wall time of the schedule and the
first episode that reached the goal; rig: from the executor's first decision on the settled start to
the decision at which it found the state absorbing and held). The
position-only variant (V-F, Fig. 9c/d) relearns the main targets with only position absorbing.

Beyond the paper: each position-and-stiffness policy also runs on emulator builds the memory was not
measured on (other seeds: a lab's second module), the critics alone (the policy file without its plan)
run on the memory's own build, and the paper's literal schedule (ε halved at every episode that reached
the goal, the plan replayed exactly) is learned on the memory beside ours, to show what it did.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from spinal.device_sim.episode import run_episode
from spinal.device_sim.rigs.soft_arm.plant import SPREAD, Build
from spinal.rt import strict_json
from spinal.tools.identify import soft_rig
from spinal.tools.identify.soft_memory import Memory
from spinal.tools.learn.backends import Backend
from spinal.tools.train import sarsa

MAIN, PAIR = "main", "pair"
BOTH, POSITION = "position+stiffness", "position only"
PUSH_MARGIN_S = 0.5
PUSH_S = 1.2


@dataclass(frozen=True)
class EvalSettings:
    """The protocol's sizes; `learning` is the trainer's config (its seed is replaced per repeat)."""

    targets: int = 4  # of the four main ones (two per bending configuration)
    repeats: int = 5
    pairs: int = 10
    pair_seed: int = 2
    position_only: bool = True
    other_builds: tuple[int, ...] = ()  # emulator seeds the memory was not measured on
    critics_alone: bool = True  # also run each policy without its plan on the memory's own build
    literal: bool = True  # also learn with the paper's literal ε schedule and a replayed plan (memory only)
    learning: sarsa.SarsaConfig = field(default_factory=sarsa.SarsaConfig)


@dataclass(frozen=True)
class Case:
    """One learning run and its rig episode."""

    name: str
    group: str  # MAIN or PAIR
    variant: str  # BOTH or POSITION
    config: str  # the target's bending configuration
    start: int
    target: int
    repeat: int
    learning: sarsa.SarsaConfig


def start_entry(memory: Memory) -> int:
    """V-F: "the initial position is fixed in the inferior most actuation values for base configuration 1"."""
    return memory.index(memory.configs.index("I"), (0, 0, 0))


def target_entries(memory: Memory) -> list[tuple[str, int]]:
    """Two stiffness targets per bending configuration: its 25th and 75th percentile entries."""
    out = []
    n = memory.levels_bar.size**3
    for c, name in enumerate(memory.configs):
        stiff = memory.stiffness_n_per_cm[c].reshape(-1)
        order = np.argsort(stiff, kind="stable")
        for q in (0.25, 0.75):
            out.append((name, c * n + int(order[round(q * (n - 1))])))
    return out


def cases(memory: Memory, settings: EvalSettings) -> list[Case]:
    base = settings.learning
    start = start_entry(memory)
    out: list[Case] = []
    for k, (config, target) in enumerate(target_entries(memory)[: settings.targets]):
        for r in range(settings.repeats):
            out.append(
                Case(f"T{k + 1}", MAIN, BOTH, config, start, target, r, replace(base, seed=base.seed + r))
            )
            if settings.position_only:
                learning = replace(base, seed=base.seed + r, position_only=True)
                out.append(Case(f"T{k + 1}", MAIN, POSITION, config, start, target, r, learning))
    rng = np.random.default_rng(settings.pair_seed)
    tried = 0
    while sum(c.group == PAIR for c in out) < settings.pairs and tried < 1000:
        tried += 1
        s, t = (int(v) for v in rng.choice(memory.size, 2, replace=False))
        task = sarsa.make_task(memory, s, _target(memory, t), base)
        if task.absorbing[s]:
            continue  # the start already meets this target
        k = sum(c.group == PAIR for c in out)
        config = memory.configs[memory.entry(t)[0]]
        out.append(Case(f"S{k + 1}", PAIR, BOTH, config, s, t, 0, base))
    return out


def _target(memory: Memory, entry: int) -> sarsa.Target:
    return sarsa.Target(
        tuple(float(v) for v in memory.flat_tip()[entry]), float(memory.flat_stiffness()[entry])
    )


NOISY_ROLLOUTS = 20  # the critics alone on the memory with the rig's tracker noise on every reading
LITERAL = {"epsilon_halves_on": "any goal", "explore_on_plan": False}  # seed 002 V-E read word for word


@dataclass(frozen=True)
class CaseTask:
    case: Case
    memory: Memory
    config_path: str
    seed: int  # the emulator's: the same rig the memory was collected on
    other_builds: tuple[int, ...] = ()
    critics_alone: bool = True
    literal: bool = True


def run_case(task: CaseTask) -> dict[str, Any]:
    """Learn on the memory, export the policy file, run it on the rig through the daemon (a worker's task);
    a position-and-stiffness policy also runs on the other builds and without its plan."""
    case, memory = task.case, task.memory
    cpu = time.process_time()
    target = _target(memory, case.target)
    lc = case.learning
    learning_task = sarsa.make_task(memory, case.start, target, lc)
    learned = sarsa.train(learning_task, lc)
    name = f"soft-{case.name}-{case.variant.split()[0]}"
    bundle = sarsa.export_bundle(learned, name=name)
    out: dict[str, Any] = {
        "case": {**asdict(case), "learning": None, "seed": lc.seed},
        "start_entry": case.start,
        "target_entry": case.target,
        "target": {"tip_mm": list(target.tip_mm), "stiffness_n_per_cm": target.stiffness_n_per_cm},
        "learning": sarsa.learning_summary(learned),
        "returns": learned.returns.tolist(),
        "rig": on_rig(bundle, target, lc, task.config_path, task.seed),
        "policy_bytes": len(bundle),
    }
    if case.variant == BOTH:
        noise = float(soft_rig.rig_config(task.config_path).rig().emulator["tracker_noise_mm"])
        rng = np.random.default_rng(lc.seed)
        noisy = [sarsa.rollout_on_memory(learned, False, noise, rng)["solved"] for _ in range(NOISY_ROLLOUTS)]
        out["learning"]["critics_alone_noisy"] = {
            "noise_mm": noise,
            "rollouts": len(noisy),
            "solved": sum(noisy),
        }
        if task.critics_alone:
            alone = sarsa.export_bundle(learned, name=f"{name}-critics", use_plan=False)
            out["critics_alone_rig"] = on_rig(alone, target, lc, task.config_path, task.seed)
        out["other_builds"] = {
            str(b): on_rig(bundle, target, lc, task.config_path, b) for b in task.other_builds
        }
        if task.literal:
            literal = replace(lc, **LITERAL)
            out["literal"] = sarsa.learning_summary(sarsa.train(learning_task, literal))
    out["cpu_s"] = round(time.process_time() - cpu, 2)
    return out


def on_rig(
    bundle: bytes, target: sarsa.Target, lc: sarsa.SarsaConfig, config_path: str, seed: int
) -> dict[str, Any]:
    """One policy file on the emulated rig of `seed` through the daemon, then the probe's push: how close
    the tip and the stiffness came, and when the executor found the state absorbing."""
    push_s = (lc.settle_ticks + lc.trials * lc.decision_ticks) / soft_rig.RATE_HZ + PUSH_MARGIN_S
    cfg = soft_rig.rig_config(
        config_path,
        probe={"push_at_s": push_s, "axis": "axial", "depth_mm": 10.0},
        task={
            "target_x_mm": target.tip_mm[0],
            "target_y_mm": target.tip_mm[1],
            "target_z_mm": target.tip_mm[2],
            "target_stiffness_n_per_cm": target.stiffness_n_per_cm,
            "position_tolerance_mm": lc.position_edges_mm[0],
            "stiffness_tolerance_n_per_cm": lc.stiffness_edges_n_per_cm[0],
        },
    )
    episode = run_episode(cfg, soft_rig.ARMING_MARGIN_S + push_s + PUSH_S, seed=seed, policy=bundle)
    metrics = episode.metrics()
    rows = soft_rig.running(episode)
    requested = rows["requested"]
    changed = np.flatnonzero(np.any(np.diff(requested, axis=0) != 0, axis=1))
    last_change = int(changed[-1]) + 1 if changed.size else 0
    # The executor sees the absorbing state one decision after its last move (or at its first decision).
    confirmed = max(last_change + lc.decision_ticks, lc.settle_ticks)
    pos_err = metrics.get("reach_error_mm")
    stiff_err = metrics.get("stiffness_error_n_per_cm")
    pos_ok = pos_err is not None and pos_err <= lc.position_edges_mm[0]
    stiff_ok = stiff_err is not None and stiff_err <= lc.stiffness_edges_n_per_cm[0]
    solved = pos_ok and (stiff_ok or lc.position_only)
    tips = soft_rig.observed(episode, rows, soft_rig.TIP)
    decisions = tips[lc.settle_ticks :: lc.decision_ticks][: lc.trials + 1]
    return {
        "emulator_seed": seed,
        "tip_mm": metrics.get("tip_at_push_mm"),
        "stiffness_n_per_cm": metrics.get("stiffness_n_per_cm"),
        "reach_error_mm": pos_err,
        "stiffness_error_n_per_cm": stiff_err,
        "position_reached": bool(pos_ok),
        "stiffness_reached": bool(stiff_ok),
        "solved": bool(solved),
        "time_to_solution_s": (confirmed - lc.settle_ticks) / soft_rig.RATE_HZ if solved else None,
        "first_within_tolerance_s": metrics.get("time_to_target_s"),
        "final_state": episode.rig_summary()["final_state"],
        "moves": int(changed.size),
        "tip_at_decisions_mm": np.round(decisions, 3).tolist(),
    }


def evaluate(
    memory: Memory,
    settings: EvalSettings,
    backend: Backend,
    config_path: Path | str = soft_rig.DEFAULT_CONFIG,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Every case on the backend; the results and the table of means."""
    path = str(Path(config_path).resolve())
    others = tuple(b for b in settings.other_builds if b != memory.seed)
    todo = [
        CaseTask(c, memory, path, memory.seed, others, settings.critics_alone, settings.literal)
        for c in cases(memory, settings)
    ]
    wall = time.perf_counter()
    load = os.getloadavg()
    results: list[dict[str, Any]] = []
    batch = max(1, backend.workers)
    for i in range(0, len(todo), batch):
        part = backend.map(run_case, todo[i : i + batch])
        results.extend(part)
        if progress is not None:
            progress(len(part))
    return {
        "what": "seed 002 V-F evaluation on the emulated soft arm through the daemon (lockstep)",
        "memory": {"source": memory.source, "seed": memory.seed, "sha256": memory.digest()},
        "settings": {**asdict(settings), "learning": asdict(settings.learning)},
        "spread": asdict(SPREAD),
        "builds": {str(b): Build.draw(b).summary() for b in (memory.seed, *others)},
        "table": table(results),
        "results": results,
        "wall_s": round(time.perf_counter() - wall, 1),
        "cpu_s": round(sum(r["cpu_s"] for r in results), 1),
        "load_average": [round(load[0], 1), round(os.getloadavg()[0], 1)],
        "backend": backend.name,
        "workers": backend.workers,
    }


RIG_KEYS = (
    "emulator_seed", "tip_mm", "stiffness_n_per_cm", "reach_error_mm", "stiffness_error_n_per_cm",
    "position_reached", "stiffness_reached", "solved", "time_to_solution_s", "moves", "final_state",
)  # fmt: skip


def _learned(summary: dict[str, Any]) -> dict[str, Any]:
    g = summary["greedy_on_memory"]
    keep = ("plan_length", "shortest_path", "first_goal_episode", "goal_reached_episodes", "final_epsilon")
    return {
        **{k: summary[k] for k in keep},
        "wall_s": summary["wall_s"],
        "cpu_s": summary["cpu_s"],
        "on_memory_solved": g["solved"],
        "critics_alone_on_memory_solved": g["critics_alone"]["solved"],
        "critics_alone_on_memory_decisions": g["critics_alone"]["decisions"],
        **(
            {"critics_alone_noisy": summary["critics_alone_noisy"]}
            if "critics_alone_noisy" in summary
            else {}
        ),
    }


def record(report: dict[str, Any]) -> dict[str, Any]:
    """What the results page is made from: the protocol and, per run, how learning went and what each
    rig episode reached; not the episodes' telemetry, the tips at each decision or the greedy paths."""
    runs = []
    for r in report["results"]:
        c = r["case"]
        run: dict[str, Any] = {
            **{k: c[k] for k in ("name", "group", "variant", "config", "start", "target", "repeat", "seed")},
            "target_tip_mm": [round(v, 4) for v in r["target"]["tip_mm"]],
            "target_stiffness_n_per_cm": round(r["target"]["stiffness_n_per_cm"], 4),
            "learning": _learned(r["learning"]),
            "rig": {k: r["rig"][k] for k in RIG_KEYS},
        }
        if "critics_alone_rig" in r:
            run["critics_alone_rig"] = {k: r["critics_alone_rig"][k] for k in RIG_KEYS}
        if "other_builds" in r:
            run["other_builds"] = {b: {k: x[k] for k in RIG_KEYS} for b, x in r["other_builds"].items()}
        if "literal" in r:
            run["literal"] = _learned(r["literal"])
        if c["group"] == MAIN and c["variant"] == BOTH:
            run["returns"] = [round(v) for v in r["returns"]]
        runs.append(run)
    keep = (
        "what",
        "memory",
        "settings",
        "spread",
        "builds",
        "wall_s",
        "cpu_s",
        "load_average",
        "backend",
        "workers",
    )
    return {**{k: report[k] for k in keep}, "runs": runs}


def dump_record(record: dict[str, Any]) -> str:
    """The record as JSON text: its header indented, each run on one line (small, and diffs run by run)."""
    head = strict_json.dumps({k: v for k, v in record.items() if k != "runs"}, indent=1)
    runs = ",\n".join("  " + strict_json.dumps(r, compact=True) for r in record["runs"])
    return head[:-2] + ',\n "runs": [\n' + runs + "\n ]\n}\n"


def table(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (target, variant) group: means over its runs, and how many were solved."""
    rows = []
    keys = dict.fromkeys((r["case"]["name"], r["case"]["variant"]) for r in results)
    for name, variant in keys:
        mine = [r for r in results if (r["case"]["name"], r["case"]["variant"]) == (name, variant)]
        rig = [r["rig"] for r in mine]

        def mean(values: list[Any]) -> float | None:
            vals = [v for v in values if v is not None]
            return round(float(np.mean(vals)), 3) if vals else None

        rows.append(
            {
                "target": name,
                "variant": variant,
                "config": mine[0]["case"]["config"],
                "target_stiffness_n_per_cm": round(mine[0]["target"]["stiffness_n_per_cm"], 3),
                "runs": len(mine),
                "solved": sum(x["solved"] for x in rig),
                "reach_error_mm": mean([x["reach_error_mm"] for x in rig]),
                "stiffness_error_n_per_cm": mean([x["stiffness_error_n_per_cm"] for x in rig]),
                "rig_time_to_solution_s": mean([x["time_to_solution_s"] for x in rig]),
                "learning_wall_s": mean([r["learning"]["wall_s"] for r in mine]),
                "first_goal_episode": mean([r["learning"]["first_goal_episode"] for r in mine]),
                "plan_length": mean([r["learning"]["plan_length"] for r in mine]),
                "shortest_path": mean([r["learning"]["shortest_path"] for r in mine]),
                "critics_alone_solved": sum(
                    r["critics_alone_rig"]["solved"] for r in mine if "critics_alone_rig" in r
                ),
                "other_builds_runs": sum(len(r.get("other_builds", {})) for r in mine),
                "other_builds_solved": sum(
                    x["solved"] for r in mine for x in r.get("other_builds", {}).values()
                ),
            }
        )
    return rows


def save(report: dict[str, Any], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "evaluation.json"
    strict_json.write(path, report)
    return path
