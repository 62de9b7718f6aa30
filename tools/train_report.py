"""docs/results-pi2.md from the runs' JSON: every table, figure and number of the page.

Two steps. `collect` reads finished training runs (the folders `spinal train` writes), the real-time
replays (`bench.pi2_realtime`) and the emulator's own constants into small JSON files (summaries and
learning curves; for the figures, one downsampled rollout before and after learning of the first
seed): these are committed beside the page. `page` writes the page (and its figures) from those files
alone, so a reviewer regenerates it with one command and a test checks the committed page is what the
files give.

    .venv/bin/python -m spinal.tools.train_report collect RUN_DIR... --realtime RT.json --data docs/data/pi2
    .venv/bin/python -m spinal.tools.train_report page --data docs/data/pi2 --out docs/results-pi2.md \\
        --img docs/img
"""

from __future__ import annotations

import argparse
import json
import statistics
import textwrap
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinal.rt import strict_json
from spinal.tools.paths import DOCS
from spinal.tools.train_plots import plot_learning, plot_rollouts

EXPERIMENTS = {1: "1: gains", 2: "2: gains + references", 3: "3: + spring"}
TASKS = {1: "1: switch", 2: "2: knob, index", 3: "3: knob, terminal cost", 4: "4: knob, index + thumb"}
SWITCH_TRAVEL_CM = 2.75  # the switch's full travel (seed 001: 2.75 cm; ours the same)
TARGET_SHARE = 0.95
PAPER_TRIALS = 100  # both seeds' budget: 100 trials of 10 rollouts
LEARNED_SHARE = 0.02  # a task "learned" in a space: its mean kept cost at least 2 % under the initial
TRACE_STEP = 2  # the figures' rollouts at 100 Hz
# The runs whose first seed's rollouts are drawn (seed 000 Fig. 5; seed 001 Fig. 5-6 and task 1-2).
FIGURE_RUNS = (
    "pi2-exp1",
    "pi2-exp2",
    "pi2-exp3",
    "pi2-dmp-task1-tendon-uniform",
    "pi2-dmp-task1-synergy-uniform",
    "pi2-dmp-task1-tendon-remaining",
    "pi2-dmp-task1-synergy-remaining",
    "pi2-dmp-task2-tendon-uniform",
    "pi2-dmp-task4-tendon-uniform",
    "pi2-dmp-task4-synergy-uniform",
)


# --- collect ---------------------------------------------------------------------------------------------


def run_key(summary: dict[str, Any]) -> str:
    """A run's setup with its time weighting (DMP runs), without the seed: what seeds are pooled over."""
    weighting = summary["provenance"]["hyperparameters"].get("time_weighting")
    return summary["setup"] + (f"-{weighting}" if weighting else "")


def _ints(a: np.ndarray, scale: float) -> list[Any]:
    return np.rint(np.asarray(a)[::TRACE_STEP] * scale).astype(int).tolist()


def trace_doc(npz: Any, tag: str) -> dict[str, Any]:
    """One rollout for the figures at 100 Hz, in integers: mA, µm, µm of switch, millidegrees of knob."""
    doc = {
        "command_mA": _ints(npz[f"{tag}_command_mA"], 1.0),
        "length_um": _ints(npz[f"{tag}_length_m"], 1e6),
    }
    if f"{tag}_switch_m" in npz.files:
        doc["switch_um"] = _ints(npz[f"{tag}_switch_m"], 1e6)
    else:
        doc["knob_mdeg"] = _ints(np.degrees(npz[f"{tag}_knob_rad"]), 1e3)
    return doc


def collect(run_dirs: Iterable[Path], realtime: Iterable[Path], data: Path) -> list[Path]:
    """Write each run's summary (and the figures' rollouts of the first seed), the real-time replays and
    the emulator's constants into `data`; returns the files written."""
    written = []
    runs = data / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    summaries = [(d, json.loads((d / "summary.json").read_text())) for d in run_dirs]
    first_seed: dict[str, int] = {}
    for _, s in summaries:
        first_seed[run_key(s)] = min(first_seed.get(run_key(s), s["seed"]), s["seed"])
    for folder, s in summaries:
        key = run_key(s)
        doc = {k: v for k, v in s.items() if k not in ("files",)}
        doc["key"] = key
        if key in FIGURE_RUNS and s["seed"] == first_seed[key]:
            with np.load(folder / s["files"]["traces"]) as npz:
                doc["traces"] = {tag: trace_doc(npz, tag) for tag in ("before", "best", "after")}
        path = runs / f"{key}-s{s['seed']}.json"
        strict_json.write(path, doc, indent=None, compact=True)
        written.append(path)
    replays: dict[str, Any] = {"machine": [], "runs": {}}
    for source in realtime:  # one or more `bench.pi2_realtime --out` files, merged
        doc = json.loads(source.read_text())
        replays["machine"].append(doc["machine"])
        replays["runs"].update(doc["runs"])
    if replays["runs"]:
        path = data / "realtime.json"
        strict_json.write(path, replays)
        written.append(path)
    path = data / "emulator.json"
    strict_json.write(path, emulator_facts())
    written.append(path)
    return written


def playback_press_n(thumb: bool) -> float:
    """The largest normal force of the index pad on the knob while the knob demonstration is played back
    at the playback gain on the plant (I = k·(l − l̂) within the floor, cap and slew limit of the rig)."""
    import mujoco

    from spinal.device_sim.rigs.finger.hand_demonstration import knob_demonstration
    from spinal.device_sim.rigs.finger.hand_plant import HandPlant
    from spinal.device_sim.rigs.finger.plant import TENSION_PER_MA_N
    from spinal.tools.train.experiments import PLAYBACK_GAIN_MA_PER_MM

    hand = HandPlant()
    m, d = hand.model, hand.data
    pair = {m.geom("knob").id, m.geom("pad").id}
    home = hand.tendon_lengths().copy()
    command = np.full(len(home), 250.0)
    force, most = np.zeros(6), 0.0
    for reference in knob_demonstration(thumb).excursions_m:
        wanted = PLAYBACK_GAIN_MA_PER_MM * 1000.0 * (hand.tendon_lengths() - home - reference)
        command = np.clip(np.clip(wanted, 250.0, 1800.0), command - 200.0, command + 200.0)
        hand.set_tensions(command * TENSION_PER_MA_N)
        hand.step(2)
        for i in range(d.ncon):
            if {int(d.contact[i].geom1), int(d.contact[i].geom2)} == pair:
                mujoco.mj_contactForce(m, d, i, force)
                most = max(most, float(force[0]))
    return most


def emulator_facts() -> dict[str, Any]:
    """The constants of the emulated switch, knob and demonstrations the page quotes, read off the models."""
    from spinal.device_sim.rigs.finger.demonstration import reach_limit
    from spinal.device_sim.rigs.finger.hand_demonstration import knob_demonstration
    from spinal.device_sim.rigs.finger.hand_plant import HandPlant
    from spinal.device_sim.rigs.finger.plant import FingerPlant
    from spinal.device_sim.rigs.finger.rig import FingerRigConfig
    from spinal.policies.dmp import N_BASIS
    from spinal.tools.train.experiments import (
        DMP_SIGMA_THETA,
        PLAYBACK_GAIN_MA_PER_MM,
        SPRING_N_PER_M,
        SYNERGY_LOOKAHEAD,
    )
    from spinal.tools.train.finger_rollout import EXCURSION_MARGIN_M
    from spinal.tools.train.identification import Identification

    hand = HandPlant()
    m = hand.model
    friction = float(m.dof_frictionloss[m.joint("knob").dofadr[0]])
    offset = abs(float(hand.data.geom_xpos[m.geom("pad").id][1] - hand.data.xpos[m.body("knob").id][1]))
    mu = float(m.pair_friction[m.pair("pad_knob").id][0])
    finger = FingerPlant()
    switch = finger.model.joint("switch")
    ident = Identification()
    return {
        "knob_friction_mnm": round(1000.0 * friction, 3),
        "knob_diameter_mm": round(2000.0 * float(m.geom_size[m.geom("knob").id][0]), 2),
        "knob_shaft_offset_mm": round(1000.0 * offset, 2),
        "knob_drag_n": round(friction / offset, 3),
        "knob_press_n": round(friction / offset / mu, 3),
        "knob_noise_mrad": round(1000.0 * FingerRigConfig.knob_noise_rad, 3),
        "playback_press_n": round(playback_press_n(thumb=False), 3),
        "demo_no_slip_deg": {
            "index": round(float(np.degrees(knob_demonstration(False).knob_rad[-1])), 2),
            "index_and_thumb": round(float(np.degrees(knob_demonstration(True).knob_rad[-1])), 2),
        },
        "switch_friction_n": float(finger.model.dof_frictionloss[switch.dofadr[0]]),
        "switch_travel_cm": round(100.0 * FingerPlant.TRAVEL, 3),
        "x_reach_travel_cm": round(100.0 * (FingerPlant.X_MAX - reach_limit(finger)), 3),
        "playback_gain_ma_per_mm": PLAYBACK_GAIN_MA_PER_MM,
        "spring_n_per_m": SPRING_N_PER_M,
        "dmp_sigma_theta": DMP_SIGMA_THETA,
        "dmp_kernels": N_BASIS,
        "synergy_lookahead_ticks": SYNERGY_LOOKAHEAD,
        "excursion_margin_mm": round(1000.0 * EXCURSION_MARGIN_M, 3),
        "identification": {
            "episodes": ident.episodes,
            "ticks": ident.ticks,
            "hold": ident.hold,
            "max_activation": ident.max_activation,
            "guard_margin_mm": round(1000.0 * ident.guard_margin_m, 3),
        },
    }


# --- the data the page is made from ------------------------------------------------------------------------


@dataclass
class Data:
    """The committed JSON: runs grouped by key (setup and weighting) and seed, replays, emulator facts."""

    runs: dict[str, list[dict[str, Any]]]
    realtime: dict[str, Any]
    emulator: dict[str, Any]

    @classmethod
    def load(cls, data: Path) -> Data:
        runs: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for path in sorted((data / "runs").glob("*.json")):
            doc = json.loads(path.read_text())
            runs[doc["key"]].append(doc)
        for docs in runs.values():
            docs.sort(key=lambda d: d["seed"])
        rt_path = data / "realtime.json"
        realtime = json.loads(rt_path.read_text()) if rt_path.exists() else {"runs": {}}
        emulator = json.loads((data / "emulator.json").read_text())
        return cls(dict(runs), realtime, emulator)

    def get(self, key: str) -> list[dict[str, Any]]:
        return self.runs.get(key, [])

    def all_runs(self) -> list[dict[str, Any]]:
        return [r for key in sorted(self.runs) for r in self.runs[key]]


def headline(run: dict[str, Any]) -> str:
    return "travel_cm" if "initial_travel_cm" in run else "rotation_deg"


def evaluation(run: dict[str, Any], trial: int) -> dict[str, Any]:
    return next(c for c in run["curve"] if c["trial"] == trial)


def at_trial(run: dict[str, Any], trial: int) -> float:
    """The mean headline of the evaluation at `trial` (or the last one before it)."""
    before = [c for c in run["curve"] if c["trial"] <= trial]
    return float(np.mean(before[-1][headline(run)]))


def first_reaching(run: dict[str, Any], share: float) -> int | None:
    """The first evaluation whose every rollout moved the switch `share` of its travel."""
    for c in run["curve"]:
        if min(c["travel_cm"]) >= share * SWITCH_TRAVEL_CM:
            return int(c["trial"])
    return None


def stat(values: list[float], fmt: str = "{:.2f}", unit: str = "") -> str:
    """mean ± SD (n) of per-seed values; one value as itself."""
    if not values:
        return "—"
    if len(values) == 1:
        return fmt.format(values[0]) + unit
    sd = statistics.stdev(values)
    return f"{fmt.format(statistics.mean(values))} ± {fmt.format(sd)}{unit}"


def span(values: list[float], fmt: str = "{:.2f}", unit: str = "") -> str:
    if not values:
        return "—"
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo + unit if lo == hi else f"{lo}–{hi}{unit}"


def reduced(runs: list[dict[str, Any]]) -> str:
    """ " (N trials, not the papers' 100)" where these runs ran a reduced budget; "" at the papers'."""
    trials = sorted({r["trials"] for r in runs})
    if trials == [PAPER_TRIALS]:
        return ""
    return f" ({'/'.join(map(str, trials))} trials, not the papers' {PAPER_TRIALS}: reduced for time)"


def pct(x: float) -> str:
    return f"{100.0 * x:.0f} %"


def of(runs: list[dict[str, Any]], fn: Callable[[dict[str, Any]], float]) -> list[float]:
    return [fn(r) for r in runs]


def travel_share(run: dict[str, Any], which: str = "best") -> float:
    return run[f"{which}_travel_cm"] / SWITCH_TRAVEL_CM


# --- the page ---------------------------------------------------------------------------------------


WIDTH = 105


def para(*sentences: str) -> str:
    """A paragraph of the page, wrapped as the hand-written docs are."""
    return textwrap.fill(" ".join(sentences), WIDTH, break_on_hyphens=False, break_long_words=False)


def bullet(*sentences: str) -> str:
    return textwrap.fill(
        " ".join(sentences),
        WIDTH,
        initial_indent="- ",
        subsequent_indent="  ",
        break_on_hyphens=False,
        break_long_words=False,
    )


def table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def page(data: Data) -> str:
    """The whole Markdown page."""
    parts = [
        head(),
        claims(data),
        what_was_run(data),
        method(data),
        seed000(data),
        seed001(data),
        realtime_section(data),
        cost_section(data),
    ]
    return "\n".join(p.rstrip() + "\n" for p in parts if p)


def head() -> str:
    return "\n\n".join(
        [
            "# PI² on the emulated tendon hand, side by side with the papers",
            para(
                'Seed 000 ("variable impedance control of the ACT finger", Sections IV–VI: PI² on per-tick',
                "gains and reference lengths, experiments 1–3 on the sliding switch) and seed 001",
                '("reinforcement learning and synergistic control of the ACT hand": DMP PI² in tendon and',
                "synergy space, tasks 1–4 on the switch and the dimmer knob), run on our emulated finger and",
                "hand. Every rollout is one lockstep episode "
                "through the episode API: the policy file packed and",
                "loaded as the daemon loads it, the supervisor and "
                "limiter, CANSimple frames on in-process buses,",
                "the emulated ODrive boards and task board, and MuJoCo.",
            ),
            para(
                "This page is generated: `python -m "
                "spinal.tools.train_report page --data docs/data/pi2 --out",
                "docs/results-pi2.md --img docs/img` writes it, "
                "its tables, its figures and every number in its",
                "prose from the JSON in `docs/data/pi2/` (each "
                "run's summary and learning curve, the real-time",
                "replays, the emulator's constants), which `python -m spinal.tools.train_report collect`",
                "gathered from the run folders; `tests/test_pi2_report.py` checks that the committed page is",
                "what that JSON gives.",
            ),
        ]
    )


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def spring_back_mm(run: dict[str, Any]) -> tuple[float, float]:
    """From a run's kept rollout: how far the switch rose again after it was first pushed down (the
    spring returning it), and how far it moved in the last 0.25 s (mm)."""
    x = np.asarray(run["traces"]["best"]["switch_um"]) * 1e-3
    lowest = np.minimum.accumulate(x)
    return float(np.max(x - lowest)), float(x[-26] - x[-1])


def _claim_vi(data: Data) -> list[list[str]]:
    rows = []
    e1, e2, e3 = (data.get(f"pi2-exp{e}") for e in (1, 2, 3))
    initial = of(e1 + e2, lambda r: r["initial_travel_cm"])
    if initial:
        close = abs(_mean(initial) - 0.7) < 0.15
        rows.append(
            [
                "The demonstration played back at one gain moves the switch (seed 001)",
                "≈ 0.7 cm",
                stat(initial, unit=" cm"),
                "yes" if close else "no",
            ]
        )
    if e1:
        best = [100 * (1 - r["best_cost_normalised"]) for r in e1]
        final = [100 * (1 - r["final_cost_normalised"]) for r in e1]
        travel = [100 * travel_share(r) for r in e1]
        ours = (
            f"cost −{stat(best, '{:.0f}', ' %')} (best, trials "
            f"{span(of(e1, lambda r: r['best_trial']), '{:.0f}')}), "
            f"−{stat(final, '{:.0f}', ' %')} (final); travel {stat(travel, '{:.0f}', ' %')}"
        )
        holds = (
            "no: the cost falls further, because the gains alone throw the switch on to its stop"
            if min(travel) > 90
            else "yes"
        )
        rows.append(
            [
                "Exp. 1 (gains only): the cost −15 % after 100 trials, the switch near the "
                "demonstration's position",
                "−15 %",
                ours,
                holds,
            ]
        )
    if e2:
        shares = [travel_share(r) for r in e2]
        met = min(shares) >= TARGET_SHARE
        rows.append(
            [
                "Exp. 2 (gains + references): the switch thrown "
                "past x_reach to its end; target ≥ 95 % of the "
                "travel on every seed",
                "100 %",
                f"{stat([100 * x for x in shares], '{:.0f}', ' %')} (lowest seed {pct(min(shares))})",
                "yes, on every seed"
                if met
                else f"no: lowest seed {pct(min(shares))}, {pct(TARGET_SHARE - min(shares))} short",
            ]
        )
    if e3:
        end = of(e3, lambda r: r["best_travel_cm_at_end"])
        shown = next((r for r in e3 if "traces" in r), None)
        holds = "not judged: no rollout of the first seed is committed"
        if shown is not None:
            back, late = spring_back_mm(shown)
            holds = (
                f"no: on seed {shown['seed']} the switch springs back {back:.1f} mm mid-episode and is pushed"
                f" {late:.1f} mm in the last 0.25 s, for the terminal cost: a late push, not a stop at the"
                " edge"
            )
        rows.append(
            [
                "Exp. 3 (+ spring): pushed quickly and stopped at the edge of contact",
                "qualitative",
                f"switch at {stat(end, unit=' cm')} of travel at the end, against the spring",
                holds,
            ]
        )
    return rows


def _claim_task1(data: Data) -> list[list[str]]:
    rows = []
    for weighting in ("uniform", "remaining"):
        cells, lows = [], []
        for sp in ("tendon", "synergy"):
            runs = data.get(f"pi2-dmp-task1-{sp}-{weighting}")
            if runs:
                shares = [travel_share(r) for r in runs]
                at9 = of(runs, lambda r: at_trial(r, 9))
                cells.append(
                    f"{sp}: {stat([100 * x for x in shares], '{:.0f}', ' %')} "
                    f"(trial 9: {stat(at9, unit=' cm')})"
                )
                lows.append((sp, min(shares)))
        if not cells:
            continue
        label = (
            "seed 001 Table 1's plain time average" if weighting == "uniform" else "remaining-horizon average"
        )
        short = [
            f"{sp} lowest seed {pct(m)}, {pct(TARGET_SHARE - m)} short" for sp, m in lows if m < TARGET_SHARE
        ]
        holds = "yes, on every seed" if not short else "no: " + "; ".join(short)
        if short:
            reach = data.emulator["x_reach_travel_cm"]
            holds += (
                ". The DMP ends at the demonstration's pose, whose flexion keeps the pad on the lever only to"
                f" x_reach ({reach:.2f} cm, {pct(reach / SWITCH_TRAVEL_CM)} of the travel): further takes a"
                " throw or a posture the demonstration does not have"
            )
            if weighting == "uniform":
                holds += "; and the plain average moves θ slowly (seed 001 below)"
        rows.append(
            [
                f"Task 1 ({label}): 0.7 cm to the full 2.75 cm within 10 trials, both spaces; target ≥ 95 % "
                "on every seed",
                "100 % by trial 10",
                "; ".join(cells),
                holds,
            ]
        )
    return rows


def _claim_knob(data: Data) -> list[list[str]]:
    rows = []
    for task, paper in ((2, "≈ 5° to ≈ 35°"), (3, "less steady than task 2"), (4, "≈ 1° to 35°")):
        cells, learned = [], []
        for sp in ("tendon", "synergy"):
            runs = data.get(f"pi2-dmp-task{task}-{sp}-uniform")
            if runs:
                before = of(runs, lambda r: r["initial_rotation_deg"])
                after = of(runs, lambda r: r["best_rotation_deg"])
                learned += after
                cells.append(
                    f"{sp}: {stat(before, '{:.1f}', '°')} to {stat(after, '{:.1f}', '°')}{reduced(runs)}"
                )
        if cells:
            emu = data.emulator
            holds = "yes, of the same order"
            if min(learned) < 0.5 * 35.0:
                holds = (
                    f"no: played back, the demonstration presses its pad with {emu['playback_press_n']:.2f} N"
                    f" where {emu['knob_press_n']:.1f} N turns the {emu['knob_friction_mnm']:.0f} mN·m knob,"
                    " so the initial policy reads only the pot's noise and PI² starts without a gradient"
                    + _explored(data, task).replace(" The largest", "; the largest")
                )
            rows.append(
                [
                    f"Task {task}: the knob's rotation before and after learning",
                    paper,
                    "; ".join(cells),
                    holds,
                ]
            )
    ratios = {
        sp: {
            t: of(data.get(f"pi2-dmp-task{t}-{sp}-uniform"), lambda r: r["best_cost_normalised"])
            for t in TASKS
        }
        for sp in ("tendon", "synergy")
    }
    if all(ratios[sp][t] for sp in ratios for t in TASKS):
        # A task where neither space moved the mean cost by LEARNED_SHARE decides nothing between them.
        learned = [t for t in TASKS if min(_mean(ratios[sp][t]) for sp in ratios) < 1.0 - LEARNED_SHARE]
        better = [t for t in learned if _mean(ratios["synergy"][t]) < _mean(ratios["tendon"][t])]
        idle = [t for t in TASKS if t not in learned]
        ours = (
            f"synergy space cut the mean cost more in {len(better)} of the {len(learned)} tasks where "
            f"either space learned (tasks: {', '.join(map(str, better)) or 'none'})"
        )
        if idle:
            ours += (
                f"; on task{'s' if len(idle) > 1 else ''} {', '.join(map(str, idle))} neither space moved "
                f"the cost by {pct(LEARNED_SHARE)}"
            )
        means = "; ".join(
            f"task {t}: synergy {_mean(ratios['synergy'][t]):.3f}, tendon {_mean(ratios['tendon'][t]):.3f}"
            for t in learned
        )
        if len(learned) < 3:
            verdict = (
                f"cannot be decided on {len(idle)} of 4 tasks, which neither space learned; where one did, "
                f"the mean kept cost ratios are {means or 'none'}"
            )
        elif len(better) >= 3:
            verdict = "yes"
        else:
            verdict = f"no: {means}; the synergies limit what the controller can pull (seed 001 below)"
        rows.append(
            [
                "Synergy space comparable to tendon space; it cut the cost more in 3 of 4 tasks",
                "3 of 4",
                ours,
                verdict,
            ]
        )
        knob = [r for t in (2, 3, 4) for r in data.get(f"pi2-dmp-task{t}-synergy-uniform")]
        turned = max(r["best_rotation_deg"] for r in knob)
        rows.append(
            [
                "A new knob strategy in synergy space (an adduction before contact)",
                "qualitative",
                f"largest rotation of a kept synergy-space knob policy {turned:.1f}°",
                "no: no synergy-space policy turns the knob, so there is no strategy to compare"
                if turned < 1.0
                else "not examined: the rollouts' postures before contact are not analysed here",
            ]
        )
    return rows


def _claim_realtime(data: Data) -> list[list[str]]:
    replays = list(data.realtime.get("runs", {}).values())
    if not replays:
        return []
    files = [row[w] for row in replays for w in ("policy", "final_policy")]
    policy_safe = [f for f in files if f["policy_safe"]]
    machine = [f for f in files if f["safe"] and not f["policy_safe"]]
    clean = len(files) - len(policy_safe) - len(machine)
    ours = (
        f"{clean} of {len(files)} policy files ran clean in real time; {len(policy_safe)} went SAFE for "
        f"the policy's reason; {len(machine)} only for the machine's, in every one of their runs"
    )
    if policy_safe:
        holds = f"no: {len(policy_safe)} of {len(files)}"
    elif machine:
        holds = (
            f"not shown for {len(machine)} of {len(files)}: each of their real-time runs went SAFE for the "
            "loaded machine (deadline misses, a stale encoder) before the policy's 2 s were over; none for "
            "the policy's reason"
        )
    else:
        holds = "yes"
    return [["Target: no learned policy trips SAFE in a real-time replay", "—", ours, holds]]


def claims(data: Data) -> str:
    """The opening table: the paper's number, ours over the seeds, and whether the claim holds."""
    rows = _claim_vi(data) + _claim_task1(data) + _claim_knob(data) + _claim_realtime(data)
    all_seeds = ", ".join(map(str, sorted({r["seed"] for r in data.all_runs()})))
    return "\n\n".join(
        [
            "## The papers' claims on the emulator",
            para(
                f"Ours is the mean ± SD over seeds {all_seeds} of the policy each run keeps (its best",
                "noise-free evaluation that did not trip); the per-seed values are in the sections below.",
            ),
            table(["claim (paper)", "paper", "ours", "holds on the emulator?"], rows),
        ]
    )


def what_was_run(data: Data) -> str:
    runs = data.all_runs()
    if not runs:
        return ""
    full = [r for r in runs if r["trials"] == PAPER_TRIALS]
    short = sorted({r["key"] for r in runs if r["trials"] != PAPER_TRIALS})
    hyper = runs[0]["provenance"]["hyperparameters"]
    per_setup = sorted({len(v) for v in data.runs.values()})
    loads = [max(r["load_avg"]) for r in runs]
    budget = f"{len(full)} runs at the papers' budget"
    if short:
        cut = [r for r in runs if r["trials"] != PAPER_TRIALS]
        budget += (
            f" and {len(cut)} at a reduced one, {span(of(cut, lambda r: r['trials']), '{:.0f}')} trials "
            f"({', '.join(short)}: the papers' budget did not fit the time this page had on the shared "
            "machine; their rows say so)"
        )
    commands = "\n".join(
        [
            "```",
            "for s in 0 1 2; do",
            "  for e in 1 2 3; do",
            "    spinal train pi2 --experiment $e --seed $s --backend local --out runs/pi2-exp$e-s$s",
            "  done",
            "  for t in 1 2 3 4; do for sp in tendon synergy; do",
            "    spinal train pi2-dmp --task $t --space $sp --seed $s --backend local \\",
            "      --out runs/pi2-dmp-task$t-$sp-uniform-s$s",
            "  done; done",
            "  for sp in tendon synergy; do",
            "    spinal train pi2-dmp --task 1 --space $sp --time-weighting remaining --seed $s \\",
            "      --backend local --out runs/pi2-dmp-task1-$sp-remaining-s$s",
            "  done",
            "done",
            "python -m bench.pi2_realtime runs/* --out runs/realtime.json",
            "python -m spinal.tools.train_report collect runs/* --realtime runs/realtime.json \\",
            "  --data docs/data/pi2",
            "python -m spinal.tools.train_report page --data docs/data/pi2 --out docs/results-pi2.md \\",
            "  --img docs/img",
            "```",
        ]
    )
    return "\n\n".join(
        [
            "## What was run",
            para(
                f"{budget}. The papers' budget is {PAPER_TRIALS} trials of {hyper['rollouts']}",
                f"exploring rollouts; each run also evaluates {hyper['eval_rollouts']} noise-free rollouts",
                f"before every {_ordinal(hyper['eval_every'])} trial and after the last",
                f"({span(of(full or runs, lambda r: r['rollouts']), '{:.0f}')} rollouts a run at the papers'",
                "budget), seeds",
                f"{span(of(runs, lambda r: r['seed']), '{:.0f}')} "
                f"({span(per_setup, '{:.0f}')} per setup), each",
                "run in one process, two runs at a time (the exact commands and code of each run are in",
                "`docs/data/pi2/README.md`; a reduced run adds `--trials N`):",
            ),
            commands,
            para(
                "Each run folder holds two policy files: "
                "`<setup>.spol`, **the best noise-free evaluation that",
                "did not trip** (the policy a run keeps), and "
                "`<setup>-final.spol`, the controls after the last",
                "trial; both carry their provenance (trainer, "
                "hyperparameters, seed, demonstration SHA-256, which",
                'of the two it is). "Initial" is the noise-free evaluation of the initial policy (trial 0),',
                '"best" and "final" those of the kept and the '
                "last policy, each the mean of its rollouts; the",
                "headline is the largest switch travel or knob "
                "rotation from the start within the 2 s episode,",
                '"at the end" its value at the last tick (a travel above 2.75 cm, over 100 %, is the switch',
                "pressing into its soft bottom stop). Cost ratios are over the initial noise-free cost.",
            ),
            para(
                "Machine: the project's shared 2-core VM, loaded by other sessions throughout (1-minute load",
                f"averages up to {max(loads):.0f} recorded in the "
                "summaries), so wall times are inflated. Rollouts",
                "are lockstep and seeded: a run is reproducible to the bit on this machine.",
            ),
        ]
    )


def _ordinal(n: int) -> str:
    return {1: "", 2: "second", 3: "third"}.get(n, f"{n}th")


def method(data: Data) -> str:
    """What the runs do beyond a literal transcription of the seeds, and why, with the runs' numbers."""
    emu = data.emulator
    runs = data.all_runs()
    if not runs:
        return ""
    tripped = sum(r["tripped_rollouts"] for r in runs)
    faulted = sum(r["faulted_rollouts"] for r in runs)
    total = sum(r["rollouts"] for r in runs)
    worst = max(runs, key=lambda r: r["tripped_rollouts"])
    vi = [r for k in ("pi2-exp1", "pi2-exp2", "pi2-exp3") for r in data.get(k)]
    bound = [100 * r["diagnostics"].get("gain_at_bound_share", 0.0) for r in vi]
    fits: dict[int, dict[str, Any]] = {}
    for r in runs:
        if r["kind"] == "synergy":
            fits.setdefault(r["notes"]["task"], r["notes"])
    fit_text = "; ".join(
        f"task {t}: R² {n['jacobian_fit_r2']:.2f} on {n['jacobian_fit_samples']} samples, peak command "
        f"{n['jacobian_fit_peak_command_ma']:.0f} mA"
        for t, n in sorted(fits.items())
    )
    drops = [100 * n["jacobian_fit_dropped_share"] for n in fits.values()]
    ident = emu["identification"]
    margin = f"{emu['excursion_margin_mm']:.0f} mm"
    bullets = [
        bullet(
            "**A rollout that trips costs more than any that does not.** A rollout trips when the supervisor",
            "takes the rig out of RUNNING or when a tendon leaves the *training window*,",
            f"{margin} inside the supervisor's ±30 mm excursion window at both ends (the supervisor's window",
            "is the config's and is not touched). From the tick it trips, the task is scored as if back at",
            "home, and its terminal cost gains the most a rollout that never trips can cost (every tick and",
            "the terminal at the switch's top or the knob's home); in the PI² update every tripped rollout's",
            "cost-to-go is also lifted above every clean one's, tick by tick, whatever the control costs",
            "(`pi2.rank_trips`), and a run keeps its best noise-free evaluation none of whose rollouts",
            f"tripped. Over the {len(runs)} runs, {tripped} of {total} rollouts tripped ({faulted} of them",
            f"stopped by the supervisor in lockstep; the most in {worst['key']} seed {worst['seed']},",
            f"{worst['tripped_rollouts']}). The margin is for real time, whose timing moves a tendon further",
            "than its lockstep episode does (the replays below).",
        ),
        bullet(
            "**Seed 000's gains explore in log space.** Eq. 11 runs on ln k with σ = σ_k/k₀, the paper's",
            f"σ_k = 50 relative to the {emu['playback_gain_ma_per_mm']:.0f} "
            "mA/mm playback gain, so a draw held",
            "for 50 ticks scales a gain by e^(±0.31) and never takes it through zero. With k itself, a gain",
            "near zero explores one way only: the part of a draw below zero is clipped, yet PI² credits the",
            "whole draw, so the noise-free policy drifts from what the rollouts ran. Table I's clip",
            "(u_min, u_max) bounds ln k to [ln 1, ln 2000] mA/mm; after the last trial",
            f"{span(bound, '{:.1f}', ' %')} of the (tick, tendon) gains sit within one σ of a bound",
            "(experiments 1–3, every seed). Reflecting the draws at zero was the other option: it keeps",
            "Eq. 11 linear, but near zero its draws are still not symmetric about the policy.",
        ),
        bullet(
            "**The policy kept is the best noise-free evaluation; the final one is reported beside it.**",
            "PI²'s noise-free cost is not monotone (each tick's "
            "update stitches together the best rollouts of",
            "that tick), so a run's last controls need not be its best. The tables give both; the policy",
            "file holds the best, the `-final` file the last.",
        ),
        bullet(
            "**Seed 001's time average is Table 1's plain mean**, 1/(N − 1) Σ δθ(t_i), in every DMP run",
            'below except those marked "remaining", which weight each kernel\'s per-tick updates by',
            "(N − i)·ψ_j (the PI² JMLR paper's form, an option beyond seed 001). The plain mean spreads each",
            f"of the {emu['dmp_kernels']} kernels' steps over all 400 ticks, so with the same exploration",
            f"(σ_θ = {emu['dmp_sigma_theta']:.0f}; the seed gives none) it moves θ about as many times less",
            "per trial. Task 1 is run both ways.",
        ),
        bullet(
            "**The synergy Jacobian is fitted where it is used.** The controller aims",
            f"{emu['synergy_lookahead_ticks']} ticks ahead (δx̂ = (x*(t + k) − x(t))/k; the literal one-tick",
            "Eq. 12 chatters between flexor and extensor synergies) and its learned policies command up to",
            "the 1800 mA cap in contact, so Eq. 13 is fitted on the mean displacement over the next",
            f"{emu['synergy_lookahead_ticks']} ticks against the mean activation over them, from",
            f"{ident['episodes']} identification episodes of {ident['ticks']} ticks through the daemon's",
            f"stack: random activations held for {ident['hold']} ticks, up to {ident['max_activation']:.0f}",
            "(the cap over the 250 mA bias at a synergy's peak "
            "tendon), each draw uniform up to its own scale",
            "so that weak and strong pushes are both sampled, from the task's start, where flexion meets the",
            "switch or the knob. The player drops its activations while a tendon is (or, 5 ticks on, would",
            f"be) within {ident['guard_margin_mm']:.0f} mm of the supervisor's window, so no identification",
            f"episode goes SAFE; those ticks ({span(drops, '{:.0f}', ' %')}) are left out of the fit.",
            f"Fits: {fit_text}.",
        ),
        bullet(
            f"**The emulated dimmer is calibrated**: a {emu['knob_diameter_mm']:.0f} mm knob, its shaft",
            f"{emu['knob_shaft_offset_mm']:.0f} mm off the index "
            f"pad's path, {emu['knob_friction_mnm']:.0f} mN·m",
            "of friction held without creep (a rotary dimmer's order, 10–30 mN·m), and a demonstration",
            f"whose strokes would turn it {emu['demo_no_slip_deg']['index']:.0f}° (index) and",
            f"{emu['demo_no_slip_deg']['index_and_thumb']:.0f}° "
            "(index and thumb) without slipping, the order",
            "of seed 001's ≈ 35° learned maximum, which the paper puts down to the kinematics of the pose.",
            f"Turning it takes {emu['knob_drag_n']:.1f} N of drag {emu['knob_shaft_offset_mm']:.0f} mm from",
            f"the shaft, so a pad pressing with at least {emu['knob_press_n']:.1f} N; the demonstration",
            f"played back at {emu['playback_gain_ma_per_mm']:.0f} mA/mm presses with",
            f"{emu['playback_press_n']:.2f} N at most (on the plant).",
        ),
        bullet(
            f"**Unstated constants (ours).** Experiment 3's spring ({emu['spring_n_per_m']:.0f} N/m);",
            "σ_l̂ = 0.05 read as cm (0.5 mm); the control costs R (1e-8 on the gains' α·k; 1e-8 per tick on",
            f"θ); the DMP exploration σ_θ = {emu['dmp_sigma_theta']:.0f}; the knob cost's coefficients",
            "(Eq. 15: the wiper voltage falls linearly over 270°, q = 20 per V² per tick,",
            "q_terminal = 300·q·5 V). All are in `tools/train/experiments.py`, `pi2.py` and",
            "`finger_rollout.py` with their reasons, and in each policy file's provenance.",
        ),
    ]
    return "\n\n".join(["## How the runs differ from a literal transcription, and why", "\n".join(bullets)])


def _vi_row(r: dict[str, Any]) -> list[str]:
    best = evaluation(r, r["best_trial"])
    reach = first_reaching(r, TARGET_SHARE)
    return [
        EXPERIMENTS[r["notes"]["experiment"]],
        str(r["seed"]),
        f"{r['initial_travel_cm']:.2f} cm",
        str(r["best_trial"]),
        f"{r['best_cost_normalised']:.3f}",
        f"{r['best_travel_cm']:.2f} cm ({r['best_travel_cm_at_end']:.2f})",
        f"{max(best['max_excursion_mm']):.1f} mm",
        f"{r['final_cost_normalised']:.3f}",
        f"{r['final_travel_cm']:.2f} cm ({r['final_travel_cm_at_end']:.2f})",
        "—" if reach is None else str(reach),
        str(r["tripped_rollouts"]),
        f"{r['cpu_s']:.0f}",
    ]


def seed000(data: Data) -> str:
    e = {k: data.get(f"pi2-exp{k}") for k in (1, 2, 3)}
    if not any(e.values()):
        return ""
    head = [
        "experiment",
        "seed",
        "initial travel",
        "best trial",
        "best cost ratio",
        "best travel (at the end)",
        "best's largest excursion",
        "final cost ratio",
        "final travel (at the end)",
        "first evaluation ≥ 95 %",
        "tripped rollouts",
        "CPU (s)",
    ]
    prose = []
    if e[1]:
        r1 = e[1]
        prose.append(
            bullet(
                "**Experiment 1 (paper: the cost −15 % after 100 trials, the switch near the demonstration's",
                "position).** The kept policies cut the cost by",
                f"{span([100 * (1 - r['best_cost_normalised']) for r in r1], '{:.0f}', ' %')} (best",
                "evaluations at trials "
                f"{span(of(r1, lambda r: r['best_trial']), '{:.0f}')}), the final ones by",
                f"{span([100 * (1 - r['final_cost_normalised']) for r in r1], '{:.0f}', ' %')}, and move the",
                f"switch {span(of(r1, lambda r: r['best_travel_cm']), unit=' cm')}. "
                "With the references fixed a",
                "gain burst is a current burst (I = k·(l − l̂) on a tendon stretched past its reference), and",
                f"the emulated switch ({data.emulator['switch_friction_n']:.2f} "
                "N of friction) keeps sliding once",
                "pushed fast, so the gains alone throw it further than the paper's rig did.",
            )
        )
    if e[2]:
        r2 = e[2]
        reach = ", ".join("—" if x is None else str(x) for x in (first_reaching(r, TARGET_SHARE) for r in r2))
        prose.append(
            bullet(
                "**Experiment 2 (paper: thrown past x_reach to its end).** The kept policies move the switch",
                f"{span([100 * travel_share(r) for r in r2], '{:.0f}', ' %')} of its travel (cost ratios",
                f"{span(of(r2, lambda r: r['best_cost_normalised']), '{:.3f}')}); "
                "the first evaluation with every",
                f"rollout past 95 % came at trials {reach}.",
            )
        )
    if e[3]:
        r3 = e[3]
        late = ""
        shown = next((r for r in r3 if "traces" in r), None)
        if shown is not None:
            back, moved = spring_back_mm(shown)
            late = (
                f" On seed {shown['seed']} the switch springs back {back:.1f} mm after its first push, and"
                f" the kept policy pushes it {moved:.1f} mm in the last 0.25 s."
            )
        prose.append(
            bullet(
                "**Experiment 3 (paper: pushed quickly and stopped at the edge of contact).** The kept",
                "policies leave the switch at "
                f"{span(of(r3, lambda r: r['best_travel_cm_at_end']), unit=' cm')} of",
                f"travel against the spring ({data.emulator['spring_n_per_m']:.0f} N/m; cost ratios",
                f"{span(of(r3, lambda r: r['best_cost_normalised']), '{:.3f}')}).{late}",
                "PI² times a final push for the terminal cost (q_terminal = 300·q(x_T)); whether the finger",
                "then holds the switch against the spring is not what the 2 s episode scores.",
            )
        )
    return "\n\n".join(
        [
            "## Seed 000: variable-impedance PI² on the switch",
            table(head, [_vi_row(r) for k in (1, 2, 3) for r in e[k]]),
            "![learning curves, experiments 1–3](img/pi2_learning_vi.png)",
            "![the kept policies of experiments 1–3 (first seed), as seed 000 Fig. 5](img/pi2_fig5_vi.png)",
            "Against the paper:",
            "\n".join(prose),
        ]
    )


def _dmp_row(r: dict[str, Any]) -> list[str]:
    key = headline(r)
    unit, fmt = (" cm", "{:.2f}") if key == "travel_cm" else ("°", "{:.1f}")
    best = evaluation(r, r["best_trial"])

    def h(x: float) -> str:
        return fmt.format(x) + unit

    return [
        TASKS[r["notes"]["task"]],
        r["notes"]["space"],
        r["provenance"]["hyperparameters"]["time_weighting"],
        str(r["seed"]),
        str(r["trials"]),
        h(r[f"initial_{key}"]),
        h(at_trial(r, 9)),
        str(r["best_trial"]),
        f"{r['best_cost_normalised']:.3f}",
        f"{h(r[f'best_{key}'])} ({fmt.format(r[f'best_{key}_at_end'])})",
        f"{max(best['max_excursion_mm']):.1f} mm",
        f"{r['final_cost_normalised']:.3f}",
        h(r[f"final_{key}"]),
        str(r["tripped_rollouts"]),
        f"{r['cpu_s']:.0f}",
    ]


def seed001(data: Data) -> str:
    keys = [
        f"pi2-dmp-task{t}-{sp}-{w}"
        for t in TASKS
        for w in ("uniform", "remaining")
        for sp in ("tendon", "synergy")
    ]
    runs = [r for k in keys for r in data.get(k)]
    if not runs:
        return ""
    head = [
        "task",
        "space",
        "time average",
        "seed",
        "trials",
        "initial",
        "at trial 9",
        "best trial",
        "best cost ratio",
        "best (at the end)",
        "best's largest excursion",
        "final cost ratio",
        "final",
        "tripped rollouts",
        "CPU (s)",
    ]
    parts = ["## Seed 001: DMP PI², tendon and synergy space", table(head, [_dmp_row(r) for r in runs])]
    syn: dict[int, dict[str, Any]] = {}
    for r in runs:
        if r["kind"] == "synergy":
            syn.setdefault(r["notes"]["task"], r["notes"])
    if syn:
        found = "; ".join(
            f"task {t}: s = {n['s']}, w = {n['w']} ({100 * n['pca_variance']:.2f} %)"
            for t, n in sorted(syn.items())
        )
        spans = "every one" if all(n["positively_spans"] for n in syn.values()) else "not every one"
        parts.append(
            para(
                "Synergies (PCA of the demonstration, ≥ 99 % of the variance; NMF of its rectified rates):",
                f"{found}. The paper found s = 1, 2, 2 and 4. Of the identified Jacobians {spans}",
                "positively spans synergy space.",
            )
        )
    parts += [
        "![learning curves, tendon space](img/pi2_learning_dmp_tendon.png)",
        "![learning curves, synergy space](img/pi2_learning_dmp_synergy.png)",
    ]
    if any(data.get(f"pi2-dmp-task1-{sp}-remaining") for sp in ("tendon", "synergy")):
        parts.append("![task 1 with either time average](img/pi2_learning_dmp_task1_weighting.png)")
    for key in FIGURE_RUNS[3:]:
        if data.get(key):
            parts.append(f"![{key}: before learning, kept, final (first seed)](img/pi2_rollouts_{key}.png)")
    parts += ["Against the paper:", "\n".join(seed001_prose(data))]
    return "\n\n".join(parts)


def seed001_prose(data: Data) -> list[str]:
    out = []
    parts = []
    for w in ("uniform", "remaining"):
        for sp in ("tendon", "synergy"):
            runs = data.get(f"pi2-dmp-task1-{sp}-{w}")
            if runs:
                parts.append(
                    f"{sp} space, {w}: {span([100 * travel_share(r) for r in runs], '{:.0f}', ' %')} of the"
                    f" travel (trial 9: {span(of(runs, lambda r: at_trial(r, 9)), unit=' cm')})"
                )
    if parts:
        out.append(
            bullet(
                "**Task 1 (paper: 0.7 cm to the full 2.75 cm within 10 trials, both spaces, the synergy case",
                "slightly better).**",
                "; ".join(parts) + ".",
                "With Table 1's plain mean a kernel moves by about",
                f"1/{data.emulator['dmp_kernels']} of its weighted "
                "noise per trial, with the remaining-horizon",
                "average by about its weighted noise.",
            )
        )
    out += synergy_prose(data)
    for task in (2, 3, 4):
        cells = []
        for sp in ("tendon", "synergy"):
            runs = data.get(f"pi2-dmp-task{task}-{sp}-uniform")
            if runs:
                cells.append(
                    f"{sp} space {span(of(runs, lambda r: r['best_rotation_deg']), '{:.1f}', '°')} "
                    "(cost ratios"
                    f" {span(of(runs, lambda r: r['best_cost_normalised']), '{:.3f}')}){reduced(runs)}"
                )
        if cells:
            out.append(bullet(f"**Task {task}.**", "; ".join(cells) + "." + _explored(data, task)))
    if len(out) > 1:
        emu = data.emulator
        out.append(
            bullet(
                "**The knob.** The playback presses its pad with "
                f"{emu['playback_press_n']:.2f} N at most, where",
                f"turning the calibrated knob ({emu['knob_friction_mnm']:.0f} mN·m) takes at least",
                f"{emu['knob_press_n']:.1f} N: the initial policies' rotations are the pot's noise",
                f"({emu['knob_noise_mrad']:.0f} mrad), not a turn "
                "(the paper's turned it 5° in task 2 and 1° in",
                "task 4), so PI² starts without a gradient and has to find a press in its exploration.",
            )
        )
    return out


def _explored(data: Data, task: int) -> str:
    """How far exploration turned the knob: the largest rotation of any exploring rollout in a run."""
    runs = [
        r
        for sp in ("tendon", "synergy")
        for r in data.get(f"pi2-dmp-task{task}-{sp}-uniform")
        if "explored_rotation_deg_max" in r
    ]
    if not runs:
        return ""
    most = [max(r["explored_rotation_deg_max"]) for r in runs]
    trials = sum(len(r["explored_rotation_deg_max"]) for r in runs)
    turned = sum(x > 1.0 for r in runs for x in r["explored_rotation_deg_max"])
    return (
        f" The largest rotation any exploring rollout gave was {span(most, '{:.1f}', '°')} per run; in "
        f"{turned} of the {trials} trials of these {len(runs)} runs some rollout turned the knob more "
        "than 1°."
    )


def _synergy_words(w: list[list[float]], tendons: list[str]) -> str:
    """Activation synergies in words: each column's tendons with a weight of at least 0.1."""
    cols = np.asarray(w).T
    return "; ".join(
        ", ".join(f"{tendons[i]} {c[i]:.2f}" for i in np.argsort(-c) if c[i] >= 0.1) for c in cols
    )


def synergy_prose(data: Data) -> list[str]:
    """What the synergies let the controller pull, next to what the tendon-space policy pulls."""
    syn = next(iter(data.get("pi2-dmp-task1-synergy-uniform")), None)
    tendon = next(
        (
            r
            for key in ("pi2-dmp-task1-tendon-remaining", "pi2-dmp-task1-tendon-uniform")
            for r in data.get(key)
            if "traces" in r
        ),
        None,
    )
    if syn is None or "activation_synergies" not in syn["notes"]:
        return []
    words = _synergy_words(syn["notes"]["activation_synergies"], syn["tendons"])
    sentences = [
        "**Why the spaces differ on the switch.** NMF of the demonstration's rectified rates gives",
        f"{syn['notes']['w']} activation synergies ({words}); a synergy-space policy pulls its tendons",
        "only in these proportions, plus the 250 mA bias.",
    ]
    if tendon is not None:
        peaks = np.asarray(tendon["traces"]["best"]["command_mA"]).max(axis=0)
        pulls = ", ".join(f"{name} {peak:.0f}" for name, peak in zip(tendon["tendons"], peaks, strict=True))
        weighting = tendon["provenance"]["hyperparameters"]["time_weighting"]
        sentences.append(
            f"The tendon-space policy kept on seed {tendon['seed']} ({weighting}, "
            f"{100 * travel_share(tendon):.0f} % of the travel) commands at its peak (mA): {pulls}."
        )
    return [bullet(*sentences)]


def realtime_section(data: Data) -> str:
    rt = data.realtime.get("runs", {})
    if not rt:
        return ""
    rows = []
    for name in sorted(rt):
        row = rt[name]
        for which, tag in (("policy", "best"), ("final_policy", "final")):
            f = row[which]
            last = f["last"]
            cause = "no" if not f["safe"] else "; ".join(s["cause"] for s in last["safe"])
            if "travel_cm" in last:
                moved = f"{last['travel_cm']:.2f} cm"
            else:
                moved = f"{last['rotation_deg']:.1f}°" if "rotation_deg" in last else "—"
            exc, episode = last.get("max_excursion_mm"), last.get("episode_max_excursion_mm")
            rows.append(
                [
                    name,
                    f["file"],
                    f"{f['attempts']} ({f['machine_safe_attempts']} SAFE for the machine)",
                    cause,
                    str(last.get("running_ticks", "—")),
                    f"{'—' if episode is None else f'{episode:.1f}'} "
                    f"({'—' if exc is None else f'{exc:.1f}'}) / "
                    f"{row['lockstep_max_excursion_mm'][tag]:.1f} mm",
                    moved,
                ]
            )
    gaps = [
        (
            row[which]["last"]["episode_max_excursion_mm"] - row["lockstep_max_excursion_mm"][tag],
            name,
            tag,
        )
        for name, row in rt.items()
        for which, tag in (("policy", "best"), ("final_policy", "final"))
        if row[which]["last"].get("episode_max_excursion_mm") is not None
    ]
    gap, gap_run, gap_tag = max(gaps) if gaps else (0.0, "", "")
    holds = [
        (row[which]["last"]["max_excursion_mm"] - row[which]["last"]["episode_max_excursion_mm"], name, tag)
        for name, row in rt.items()
        for which, tag in (("policy", "best"), ("final_policy", "final"))
        if row[which]["last"].get("episode_max_excursion_mm") is not None
    ]
    hold, hold_run, hold_tag = max(holds) if holds else (0.0, "", "")
    head = [
        "run",
        "policy file",
        "real-time runs",
        "SAFE (cause), last run",
        "ticks RUNNING, last run",
        "largest excursion, real time 2 s (with the hold) / lockstep",
        "travel or rotation in real time",
    ]
    return "\n\n".join(
        [
            "## The learned policies in real time",
            para(
                "`python -m bench.pi2_realtime` runs each policy file with `spinal run` against the emulator",
                "in its own process behind SLCAN ptys, as a bench would, for its 2 s and a hold. A SAFE for",
                "the machine's reason (deadline misses or a stale "
                "encoder on the loaded machine) says nothing",
                "about the policy and is retried (up to 4 or 6 runs, per batch: docs/data/pi2/README.md); "
                "a SAFE for the policy's (an excursion) counts.",
                f"Machine (at each batch of replays): {'; '.join(data.realtime.get('machine', []))}.",
            ),
            table(head, rows),
            para(
                "The excursion columns: the largest over the policy's own 2 s in real time, over the whole",
                "run with the hold in brackets (what the supervisor saw), and over its lockstep evaluations",
                f"(2 s). Over the 2 s the largest real-time excess is {gap:.1f} mm"
                + (f" ({gap_run}, {gap_tag} policy)" if gap_run else "")
                + "; the hold that follows (the schedule's last row or the DMP's goal, held 0.8 s, which",
                f"no lockstep evaluation runs) adds up to {hold:.1f} mm"
                + (f" ({hold_run}, {hold_tag} policy)." if hold_run else "."),
            ),
        ]
    )


def cost_section(data: Data) -> str:
    runs = data.all_runs()
    if not runs:
        return ""
    full = [r for r in runs if r["trials"] == PAPER_TRIALS] or runs
    switch = [r["cpu_s"] for r in full if headline(r) == "travel_cm"]
    knob = [r["cpu_s"] for r in full if headline(r) != "travel_cm"]
    return "\n\n".join(
        [
            "## What a run costs",
            para(
                "CPU seconds a run at the papers' budget (one process): switch runs",
                f"{span(switch, '{:.0f}')}, knob runs on the 14-tendon hand {span(knob, '{:.0f}')}, on the",
                "loaded machine. The backends benchmark",
                "(`python -m bench.pi2_backends`) and the synergy controller's loop figures",
                "(`python -m bench.pi2_synergy_loop`) are in bench/RESULTS.md.",
            ),
        ]
    )


# --- the figures -------------------------------------------------------------------------------------


def _trace(doc: dict[str, Any]) -> dict[str, np.ndarray]:
    out = {
        "command_mA": np.asarray(doc["command_mA"], dtype=np.float64),
        "length_m": np.asarray(doc["length_um"], dtype=np.float64) * 1e-6,
    }
    if "switch_um" in doc:
        out["switch_m"] = np.asarray(doc["switch_um"], dtype=np.float64) * 1e-6
    else:
        out["knob_rad"] = np.radians(np.asarray(doc["knob_mdeg"], dtype=np.float64) * 1e-3)
    return out


def _small(path: Path) -> Path:
    """A figure reduced to 64 colours: the page's PNGs are committed."""
    from PIL import Image

    with Image.open(path) as image:
        reduced = image.convert("RGB").quantize(colors=64)
    reduced.save(path, optimize=True)
    return path


def figures(data: Data, img: Path) -> list[Path]:
    """The page's figures, from the JSON alone (reduced to 64 colours)."""
    return [_small(p) for p in _figures(data, img)]


def _figures(data: Data, img: Path) -> list[Path]:
    out = []

    def panels(names: dict[str, str]) -> dict[str, list[tuple[str, Any]]]:
        return {
            title: [(f"seed {r['seed']}", r["curve"]) for r in data.get(key)]
            for key, title in names.items()
            if data.get(key)
        }

    vi = panels({f"pi2-exp{e}": f"experiment {EXPERIMENTS[e]}" for e in EXPERIMENTS})
    if vi:
        out.append(plot_learning(img / "pi2_learning_vi.png", vi))
    for sp in ("tendon", "synergy"):
        p = panels({f"pi2-dmp-task{t}-{sp}-uniform": f"task {t} ({sp})" for t in TASKS})
        if p:
            out.append(plot_learning(img / f"pi2_learning_dmp_{sp}.png", p))
    p = panels(
        {
            f"pi2-dmp-task1-{sp}-{w}": f"task 1, {sp}, {w}"
            for w in ("uniform", "remaining")
            for sp in ("tendon", "synergy")
        }
    )
    if any("remaining" in k for k in p):
        out.append(plot_learning(img / "pi2_learning_dmp_task1_weighting.png", p))
    shown = {key: next((r for r in data.get(key) if "traces" in r), None) for key in FIGURE_RUNS}
    fig5: dict[str, dict[str, np.ndarray]] = {}
    for key, r in shown.items():
        if r is not None and key.startswith("pi2-exp"):
            experiment = EXPERIMENTS[r["notes"]["experiment"]]
            fig5[f"experiment {experiment}, seed {r['seed']}, trial {r['best_trial']}"] = _trace(
                r["traces"]["best"]
            )
    if fig5:
        vi_run = next(r for k, r in shown.items() if r is not None and k.startswith("pi2-exp"))
        out.append(
            plot_rollouts(img / "pi2_fig5_vi.png", fig5, vi_run["tendons"], vi_run["rate_hz"] / TRACE_STEP)
        )
    for key, r in shown.items():
        if r is None or key.startswith("pi2-exp"):
            continue
        cols = {
            "before learning": _trace(r["traces"]["before"]),
            f"kept (trial {r['best_trial']})": _trace(r["traces"]["best"]),
            "final": _trace(r["traces"]["after"]),
        }
        out.append(
            plot_rollouts(img / f"pi2_rollouts_{key}.png", cols, r["tendons"], r["rate_hz"] / TRACE_STEP)
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser(
        "collect", help="gather runs, real-time replays and the emulator's constants into JSON"
    )
    c.add_argument("runs", nargs="+", type=Path, help="folders written by `spinal train`")
    c.add_argument(
        "--realtime", type=Path, nargs="*", default=[], help="the JSON files `bench.pi2_realtime --out` wrote"
    )
    c.add_argument("--data", type=Path, default=DOCS / "data" / "pi2")
    p = sub.add_parser("page", help="write the page (and its figures) from the collected JSON")
    p.add_argument("--data", type=Path, default=DOCS / "data" / "pi2")
    p.add_argument("--out", type=Path, default=DOCS / "results-pi2.md")
    p.add_argument("--img", type=Path, help="also draw the figures into this folder")
    args = ap.parse_args(argv)
    if args.command == "collect":
        for path in collect(
            [d for d in args.runs if (d / "summary.json").exists()], args.realtime, args.data
        ):
            print(f"wrote {path}")
        return 0
    data = Data.load(args.data)
    args.out.write_text(page(data))
    print(f"wrote {args.out}")
    if args.img is not None:
        for path in figures(data, args.img):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
