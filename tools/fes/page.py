"""The FES results page (`docs/results-fes.md`), every table, number and figure of it made from the runs'
records (`spinal.tools.fes.record`), one per training seed: `spinal evaluate fes --from DIR --doc PAGE`.

Ours is the mean ± the standard deviation over the seeds of each seed's figure (a seed is one whole
pipeline: acquisition, surrogates, PPO, PID tuning, testing session), unless a table says otherwise.
The prose is written here once, around the numbers; where a claim or a target is judged, the judgement
is computed from the same numbers the table shows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spinal.tools.fes import stats
from spinal.tools.fes.record import ALPHA, FIGURE_TASKS, check
from spinal.tools.fes.tasks import SEED_003, TASKS, task_by_name

CONTROLLERS = ("RL", "PID")
LEVELS = ("low", "high")
METRIC_LABEL = dict(stats.METRICS)
FORMS = ("absolute", "increment", "refined")
FORM_LABEL = {
    "absolute": "absolute (Eq. 4 as printed)",
    "increment": "increment",
    "refined": "increment, refined open loop",
}
# The targets this emulation is held to (issue 15), none of them the papers'.
TARGET_E_ABS_DEG = 1.1
TARGET_P = 0.01
TARGET_OVERSHOOT = 0.25
TARGET_SETTLED = 0.90
TARGET_ROLLOUT_DEG = 3.5
PAPER_ALPHA = 0.05  # seed 003's significance level


# -- numbers --------------------------------------------------------------------------------------


def _finite(values: Sequence[float | None]) -> np.ndarray:
    return np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)


def mean_sd(values: Sequence[float | None]) -> tuple[float, float]:
    """Mean and sample standard deviation (NaN where there is no spread to take)."""
    v = _finite(values)
    if not v.size:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan


def pct(values: Sequence[float | None], q: float) -> float:
    """The q-th percentile of the finite values (the median at 50), NaN for none."""
    v = _finite(values)
    return float(np.percentile(v, q)) if v.size else math.nan


def ms(values: Sequence[float | None], digits: int = 2, pct: bool = False) -> str:
    """'mean ± s.d.' of per-seed values (just the mean for one seed), as a percentage with `pct`."""
    m, s = mean_sd(values)
    if math.isnan(m):
        return "–"
    scale, unit = (100.0, " %") if pct else (1.0, "")
    if math.isnan(s):
        return f"{m * scale:.{digits}f}{unit}"
    return f"{m * scale:.{digits}f} ± {s * scale:.{digits}f}{unit}"


def sig(values: Sequence[float | None]) -> str:
    """'mean ± s.d.' to two significant digits (for MSEs that span decades)."""
    m, s = mean_sd(values)
    if math.isnan(m):
        return "–"
    return f"{m:.2g}" if math.isnan(s) else f"{m:.2g} ± {s:.1g}"


def span(values: Sequence[float | None], digits: int = 2) -> str:
    v = _finite(values)
    if not v.size:
        return "–"
    lo, hi = float(v.min()), float(v.max())
    return f"{lo:.{digits}f}" if lo == hi else f"{lo:.{digits}f}–{hi:.{digits}f}"


def fmt_p(p: float) -> str:
    return stats.fmt_p(p) if p is not None else "–"


@dataclass
class Run:
    """One seed's record and the figures the page takes from it."""

    record: dict[str, Any]
    rows: list[dict[str, Any]] = field(init=False)

    def __post_init__(self) -> None:
        self.rows = self.record["trials"]

    @property
    def seed(self) -> int:
        return int(self.record["seed"])

    def select(
        self,
        controller: str | None = None,
        level: str | None = None,
        subjects=SEED_003,
        task: str | None = None,
    ) -> list[dict[str, Any]]:
        return [
            r
            for r in self.rows
            if (controller is None or r["controller"] == controller)
            and (level is None or r["level"] == level)
            and (subjects is None or r["subject"] in subjects)
            and (task is None or r["task"] == task)
        ]

    def mean(self, metric: str, **where: Any) -> float:
        return mean_sd([r[metric] for r in self.select(**where)])[0]

    def share(self, key: str, **where: Any) -> float:
        rows = self.select(**where)
        return float(np.mean([bool(r[key]) for r in rows])) if rows else math.nan

    def p(self, metric: str) -> dict[str, float]:
        if not hasattr(self, "_p"):
            self._p: dict[str, dict[str, float]] = {}
        if metric not in self._p:
            self._p[metric] = stats.mixed_model(self.select(), metric)
        return self._p[metric]

    def dissimilarity(self, controller: str, subjects=SEED_003) -> list[float]:
        d = self.record["dissimilarity"]
        return [
            d[t.name][controller] for t in TASKS if t.subject in subjects and controller in d.get(t.name, {})
        ]

    def agonist_only(self, controller: str) -> float:
        """The share of repetitions in which the antagonist got no pulse."""
        rows = self.select(controller)
        if not rows:
            return math.nan
        other = {"biceps": "triceps", "triceps": "biceps"}
        return float(np.mean([r[other[task_by_name(r["task"]).agonist]] == 0 for r in rows]))

    def pulses(self, controller: str) -> float:
        return mean_sd([r["biceps"] + r["triceps"] for r in self.select(controller)])[0]

    def fitness_last(self, controller: str) -> float:
        """The agonist's fitness as each block's last repetition began, the mean over S1–S5's blocks."""
        rows = self.select(controller)
        last = max((r["index"] for r in rows), default=0)
        return mean_sd([r["agonist_fitness"] for r in rows if r["index"] == last])[0]

    def reward_share(self) -> list[float]:
        """|the φ̈ term| over |the return| for each RL repetition on the rig (all tasks)."""
        out = []
        for r in self.select("RL", subjects=None):
            total = r["reward_tracking"] + r["reward_acceleration"]
            if total:
                out.append(abs(r["reward_acceleration"]) / abs(total))
        return out

    def surrogate(self, subject: int, form: str, key: str = "phi_rmse_deg", where: str = "heldout") -> float:
        forms = self.record["surrogates"].get(f"s{subject}", {}).get("forms", {})
        rec = forms.get(form)
        if rec is None:
            return math.nan
        if where == "heldout":
            return rec["heldout_rollout"].get(key, math.nan)
        if where == "mse":
            return rec["heldout_mse_scaled"].get(key, math.nan)
        agonists = {t.agonist for t in TASKS if t.subject == subject}
        values = [rec["step_rollout"][ch][key] for ch in sorted(agonists) if ch in rec["step_rollout"]]
        return float(np.mean(values)) if values else math.nan


def load_runs(directory: Path) -> list[Run]:
    """The run records `seed*.json` in `directory`, by seed (ValueError when there are none)."""
    import json

    paths = sorted(Path(directory).glob("seed*.json"))
    if not paths:
        raise ValueError(f"no run records (seed*.json) in {directory}")
    runs = [Run(check(json.loads(p.read_text()), str(p))) for p in paths]
    return sorted(runs, key=lambda r: r.seed)


# -- the page ------------------------------------------------------------------------------------


def page(runs: list[Run], image_dir: str, reproducibility: dict[str, Any] | None = None) -> str:
    seeds = ", ".join(str(r.seed) for r in runs)
    lines = [
        "# FES elbow: learning and evaluation on the emulated subjects",
        "",
        "<!-- Generated by `spinal evaluate fes --from docs/data/fes --doc docs/results-fes.md "
        "--images docs/img` from the run records in docs/data/fes/; edit tools/fes/page.py, not this "
        "file. -->",
        "",
        "The pipeline of seeds 003 and 004 (the FES-driven elbow in a passive exoskeleton) run end to end on "
        "the emulated rig: every sample, step response and test repetition went through the daemon and the "
        "wire (policy → limiter → ScienceMode 4 frames → emulated stimulator → MuJoCo arm → CANopen board → "
        "daemon) in lockstep, on this repository's emulated subjects S1–S5 (seed 003's Table I) and S6/S7 "
        "(seed 004's one subject, relaxed at 92° for the two flexions and at 125° for the two "
        f"extensions). The whole pipeline ran once per training seed ({len(runs)} seeds: {seeds}), each "
        "from its own seed: acquisition, surrogates, PPO, PID tuning and the testing session. Ours is the "
        "mean ± the standard deviation over the seeds of each seed's figure unless a table says otherwise; "
        "every number on this page is computed from the runs' records committed in `docs/data/fes/`.",
        "",
    ]
    has_003 = any(r.select("RL") and r.select("PID") for r in runs)
    if has_003:
        lines += _claims(runs)
        lines += _targets(runs)
    else:
        lines += ["No S1–S5 session with both controllers in these records: no claims or targets judged.", ""]
    lines += _what_was_run(runs)
    lines += _surrogates(runs)
    lines += _pid(runs)
    lines += _fatigue(runs)
    lines += _reward_term(runs)
    lines += _seeds(runs, reproducibility)
    if has_003:
        lines += _table_003(runs)
    lines += _table_004(runs)
    lines += _per_task(runs)
    lines += _figure_lines(runs, image_dir)
    return "\n".join(lines).rstrip("\n") + "\n"


def _cells(runs: list[Run], metric: str, controller: str, level: str) -> list[float]:
    return [r.mean(metric, controller=controller, level=level) for r in runs]


def _better(metric: str, rl: float, pid: float) -> bool:
    """Whether RL's mean is the better one: lower error and setting time, higher smoothness."""
    return rl > pid if metric == "smoothness" else rl < pid


def _claims(runs: list[Run]) -> list[str]:
    n = len(runs)
    lines = [
        "## The papers' claims on the emulator",
        "",
        "| claim | paper | ours | holds on the emulator? |",
        "| --- | --- | --- | --- |",
    ]
    # Both controllers < 1° (seed 003's abstract).
    cells = {(c, lv): _cells(runs, "e_abs_deg", c, lv) for c in CONTROLLERS for lv in LEVELS}
    means = {k: mean_sd(v)[0] for k, v in cells.items()}
    over = [f"{c} {lv} ({means[(c, lv)]:.2f}°)" for (c, lv) in cells if means[(c, lv)] >= 1.0]
    verdict = (
        "yes" if not over else "no: " + ", ".join(over) + " at or above 1°; " + _why_not_below_1(runs, cells)
    )
    ours = "; ".join(f"{c} {lv} {ms(cells[(c, lv)])}°" for c in CONTROLLERS for lv in LEVELS)
    lines.append(
        "| 003: both controllers reach the target with mean e_abs < 1° | RL 0.68 / 0.49°, PID 0.69 / 1.00° "
        f"(low / high) | {ours} | {verdict} |"
    )
    # The controller effect in RL's favour on each measure (seed 003 Table II, p = 0.05).
    paper_p = {"e_abs_deg": "p = 0.003", "smoothness": "p = 0.004", "i_set_s": "p < 0.001"}
    for metric, label in stats.METRICS:
        rl = [r.mean(metric, controller="RL") for r in runs]
        pid = [r.mean(metric, controller="PID") for r in runs]
        ps = [r.p(metric)["controller"] for r in runs]
        favour = [_better(metric, a, b) for a, b in zip(rl, pid, strict=True)]
        held = sum(f and p < PAPER_ALPHA for f, p in zip(favour, ps, strict=True))
        verdict = (
            "yes"
            if held == n
            else f"in {held} of {n} seeds; " + _why_not_ahead(runs, metric, favour, ps, PAPER_ALPHA)
        )
        lines.append(
            f"| 003: RL ahead of PID on {label} (controller effect, mixed model) | {paper_p[metric]} | "
            f"RL {ms(rl, 3)}, PID {ms(pid, 3)}; p per seed: {', '.join(fmt_p(p) for p in ps)} | {verdict} |"
        )
    # Overshoot: PID 31 %, RL 16 %.
    o_rl = [r.share("overshoot", controller="RL") for r in runs]
    o_pid = [r.share("overshoot", controller="PID") for r in runs]
    fewer = sum(a < b for a, b in zip(o_rl, o_pid, strict=True))
    lines.append(
        "| 003: PID overshoots more often than RL (past the target by > 2°) | RL 16 %, PID 31 % | "
        f"RL {ms(o_rl, 0, pct=True)}, PID {ms(o_pid, 0, pct=True)} | "
        + ("yes" if fewer == n else f"in {fewer} of {n} seeds: {_why_pid_overshoots_less(runs)}")
        + " |"
    )
    # RL uses the agonist only (003 IV, 004 III).
    agon = [r.agonist_only("RL") for r in runs]
    lines.append(
        '| 003/004: RL stimulates only the agonist | "only the agonist muscle was activated", '
        f'"always decided to activate only one channel" | RL repetitions without an antagonist pulse: '
        f"{ms(agon, 0, pct=True)} | "
        + (
            "yes"
            if min(agon) >= 0.95
            else "no: the policies brake with the antagonist near the target (see the figures); Eq. 2 puts "
            "no price on a pulse, so nothing in the reward keeps a policy from braking"
        )
        + " |"
    )
    # PID stimulates without interruption and so fatigues the muscle more.
    pulses = {c: [r.pulses(c) for r in runs] for c in CONTROLLERS}
    fit = {c: [r.fitness_last(c) for r in runs] for c in CONTROLLERS}
    more = sum(a > b for a, b in zip(pulses["PID"], pulses["RL"], strict=True))
    tired = sum(a < b for a, b in zip(fit["PID"], fit["RL"], strict=True))
    if more == n and tired == n:
        verdict = "yes: more pulses and a more fatigued agonist by a block's end (see 'Fatigue')"
    elif more == n:
        verdict = (
            "PID pulses more in every seed, but its agonist is not the more fatigued one by a block's end "
            f"in {n - tired} of {n} seeds (see 'Fatigue')"
        )
    else:
        verdict = f"PID pulses more in {more} of {n} seeds"
    lines.append(
        "| 003: PID stimulates without interruption, favouring fatigue | (no figure) | pulses per "
        f"repetition RL {ms(pulses['RL'], 1)}, PID {ms(pulses['PID'], 1)}; the agonist's fitness as a "
        f"block's 10th repetition begins RL {ms(fit['RL'], 3)}, PID {ms(fit['PID'], 3)} | {verdict} |"
    )
    # Dissimilarity.
    d = {c: [pct(r.dissimilarity(c), 50) for r in runs] for c in CONTROLLERS}
    lines.append(
        "| 003: repeatability d, median | RL 2.35°, PID 2.30° | "
        f"RL {ms(d['RL'])}°, PID {ms(d['PID'])}° | "
        + (
            "lower than the paper's: the emulated subjects vary less from repetition to repetition "
            "(relaxed angle ± 0.3–0.6°, muscle-gain draws) than a person"
            if max(d["RL"] + d["PID"]) < 2.3
            else "of the paper's order"
        )
        + " |"
    )
    # Seed 004: e_abs < 1.2° on each task.
    rows = []
    worst = []
    for name in ("s6-low", "s6-high", "s7-low", "s7-high"):
        vals = [r.mean("e_abs_deg", controller="RL", subjects=None, task=name) for r in runs]
        rows.append(f"{name} {ms(vals)}°")
        if mean_sd(vals)[0] >= 1.2:
            worst.append(name)
    verdict = (
        "yes"
        if not worst
        else "no on "
        + ", ".join(worst)
        + (
            ": seed 004's 92° → 90° starts inside the brake's ±2° band (see 'Seed 004' below)"
            if "s6-low" in worst
            else ""
        )
    )
    lines.append(
        "| 004: RL e_abs < 1.2° on each of the four tasks | 0.56–1.14° | "
        + "; ".join(rows)
        + f" | {verdict} |"
    )
    # Surrogate one-step MSE.
    mse = {k: [r.surrogate(n_, "refined", k, "mse") for r in runs for n_ in range(1, 8)] for k in MSE_KEYS}
    paper = dict(zip(MSE_KEYS, (0.002, 0.019, 0.028), strict=True))
    names = dict(zip(MSE_KEYS, ("φ", "φ̇", "φ̈"), strict=True))
    order = []
    for k, v in mse.items():
        ratio = pct(v, 100) / paper[k], pct(v, 0) / paper[k]
        if ratio[0] < 0.3:
            order.append(f"{names[k]} {1 / ratio[0]:.0f}–{1 / ratio[1]:.0f}× below the paper's")
        elif ratio[1] > 3.0:
            order.append(f"{names[k]} above the paper's")
        else:
            order.append(f"{names[k]} at its level")
    lines.append(
        "| 004: the surrogate's one-step MSE φ, φ̇, φ̈ | 0.002, 0.019, 0.028 | "
        + ", ".join(f"{pct(v, 0):.2g}–{pct(v, 100):.2g}" for v in mse.values())
        + " (z-scored next state, the refined form, all subjects and seeds) | "
        + ", ".join(order)
        + "; the paper's scaling is not given, and one-step MSE does not show the open-loop bias (see "
        "'Surrogates') |"
    )
    return [*lines, ""]


MSE_KEYS = ("phi_deg", "phidot_deg_s", "phiddot_deg_s2")


def _why_not_ahead(runs: list[Run], metric: str, favour: list[bool], ps: list[float], alpha: float) -> str:
    """Why the controller effect is missing in some seeds, from the same numbers: the direction, and the
    tasks where PID is ahead."""
    wrong = [r.seed for r, f in zip(runs, favour, strict=True) if not f]
    weak = [r.seed for r, f, p in zip(runs, favour, ps, strict=True) if f and not p < alpha]
    parts = []
    if wrong:
        parts.append(f"PID's mean is the better one in seed(s) {', '.join(map(str, wrong))}")
    if weak:
        parts.append(f"RL is ahead but p ≥ {alpha:g} in seed(s) {', '.join(map(str, weak))}")
    ahead = []
    for t in TASKS:
        if t.subject not in SEED_003:
            continue
        rl = mean_sd([r.mean(metric, controller="RL", task=t.name) for r in runs])[0]
        pid = mean_sd([r.mean(metric, controller="PID", task=t.name) for r in runs])[0]
        if math.isfinite(rl) and math.isfinite(pid) and not _better(metric, rl, pid):
            ahead.append(t.name)
    if ahead:
        parts.append("PID is ahead on " + ", ".join(ahead) + " (per task, below)")
    if metric == "smoothness":
        parts.append(_smoothness_span(runs))
    return "; ".join(parts)


def _smoothness_span(runs: list[Run]) -> str:
    """sm is taken to the setting time, or over all 2 s when the brake never fires: what that gives."""
    out = []
    for c in CONTROLLERS:
        rows = [x for r in runs for x in r.select(c)]
        unsettled = [x["smoothness"] for x in rows if not x["settled"]]
        settled = [x["smoothness"] for x in rows if x["settled"]]
        if rows:
            out.append(
                f"{c} {mean_sd(settled)[0]:.2f} over its settled repetitions, "
                f"{mean_sd(unsettled)[0]:.2f} over the {len(unsettled) / len(rows):.0%} it did not settle"
            )
    return "sm runs to the setting time, or over all 2 s when the brake never fires: " + "; ".join(out)


def _why_not_below_1(runs: list[Run], cells: dict[tuple[str, str], list[float]]) -> str:
    """What lifts a cell: the share of its repetitions that never settled, and for PID its design's pace."""
    parts = []
    for c in CONTROLLERS:
        bad = [lv for lv in LEVELS if mean_sd(cells[(c, lv)])[0] >= 1.0]
        if not bad:
            continue
        rows = [x for r in runs for lv in bad for x in r.select(c, lv)]
        caught = mean_sd([x["e_abs_deg"] for x in rows if x["settled"]])[0]
        part = (
            f"{c} settled {np.mean([x['settled'] for x in rows]):.0%} of those repetitions within 2 s, and a "
            f"settled one ends where the brake caught it inside ±2° (mean {caught:.2f}°)"
        )
        if c == "PID":
            settle = [
                r.record["pid"][t.name]["tuning"]["settling_s"]
                for r in runs
                for t in TASKS
                if t.subject in SEED_003 and t.level in bad and t.name in r.record["pid"]
            ]
            part += f" (its linear design settles in {span(settle)} s on its own model, see 'PID')"
        parts.append(part)
    return "; ".join(parts)


def _why_pid_overshoots_less(runs: list[Run]) -> str:
    settle = [
        r.record["pid"][t.name]["tuning"]["settling_s"]
        for r in runs
        for t in TASKS
        if t.subject in SEED_003 and t.name in r.record["pid"]
    ]
    return (
        "the PID was designed not to overshoot its linear model and approaches slowly (nominal settling "
        f"{span(settle)} s, see 'PID'); {_why_overshoot(runs)}"
    )


def _why_overshoot(runs: list[Run]) -> str:
    tasks = []
    for t in TASKS:
        if t.subject not in SEED_003:
            continue
        o = mean_sd([r.share("overshoot", controller="RL", task=t.name) for r in runs])[0]
        if o >= 0.5:
            tasks.append(f"{t.name} {o:.0%}")
    return "RL overshoots most on " + ", ".join(tasks) if tasks else "the shares are close"


def _targets(runs: list[Run]) -> list[str]:
    n = len(runs)
    lines = [
        "## The targets set for this emulation",
        "",
        "Held to at the papers' budgets, on S1–S5 (seed 003's testing session) unless named; none is a "
        "paper's number, and none was loosened to be met.",
        "",
        "| target | ours | met? |",
        "| --- | --- | --- |",
    ]
    for level in LEVELS:
        v = _cells(runs, "e_abs_deg", "RL", level)
        m = mean_sd(v)[0]
        met = m <= TARGET_E_ABS_DEG
        verdict = "yes" if met else f"no, by {m - TARGET_E_ABS_DEG:.2f}°: {_why_e_abs(runs, level)}"
        lines.append(f"| RL mean e_abs ≤ {TARGET_E_ABS_DEG}°, {level} targets | {ms(v)}° | {verdict} |")
    for metric, label in stats.METRICS:
        ps = [r.p(metric)["controller"] for r in runs]
        favour = [
            _better(metric, r.mean(metric, controller="RL"), r.mean(metric, controller="PID")) for r in runs
        ]
        held = sum(f and p < TARGET_P for f, p in zip(favour, ps, strict=True))
        verdict = (
            "yes, in every seed"
            if held == n
            else f"in {held} of {n} seeds; " + _why_not_ahead(runs, metric, favour, ps, TARGET_P)
        )
        lines.append(
            f"| RL ahead of PID on {label} at p < {TARGET_P} (mixed model) | p per seed: "
            f"{', '.join(fmt_p(p) for p in ps)} (seeds {', '.join(str(r.seed) for r in runs)}) | {verdict} |"
        )
    o = [r.share("overshoot", controller="RL") for r in runs]
    m = mean_sd(o)[0]
    lines.append(
        f"| RL overshoot ≤ {TARGET_OVERSHOOT:.0%} of repetitions | {ms(o, 0, pct=True)} | "
        + (
            "yes"
            if m <= TARGET_OVERSHOOT
            else f"no, by {100 * (m - TARGET_OVERSHOOT):.0f} points: {_why_overshoot(runs)}"
        )
        + " |"
    )
    s = [r.share("settled", controller="RL") for r in runs]
    m = mean_sd(s)[0]
    lines.append(
        f"| RL: ≥ {TARGET_SETTLED:.0%} of repetitions settled within 2 s | {ms(s, 0, pct=True)} | "
        + (
            "yes"
            if m >= TARGET_SETTLED
            else f"no, by {100 * (TARGET_SETTLED - m):.0f} points: {_why_unsettled(runs)}"
        )
        + " |"
    )
    worst = max(
        ((r.surrogate(k, "refined"), r.seed, k) for r in runs for k in range(1, 8)),
        key=lambda x: x[0] if math.isfinite(x[0]) else -1.0,
    )
    lines.append(
        f"| every surrogate's 50-tick open-loop RMSE on held-out repetitions ≤ {TARGET_ROLLOUT_DEG}° "
        f"(S1–S7, every seed) | at most {worst[0]:.2f}° (S{worst[2]}, seed {worst[1]}) | "
        + ("yes" if worst[0] <= TARGET_ROLLOUT_DEG else f"no, by {worst[0] - TARGET_ROLLOUT_DEG:.2f}°")
        + " |"
    )
    return [*lines, ""]


def _why_e_abs(runs: list[Run], level: str) -> str:
    """The tasks that lift RL's mean above the target and how much of it the unsettled repetitions carry."""
    parts = []
    for t in TASKS:
        if t.subject not in SEED_003 or t.level != level:
            continue
        e = mean_sd([r.mean("e_abs_deg", controller="RL", task=t.name) for r in runs])[0]
        if e > TARGET_E_ABS_DEG:
            settled = mean_sd([r.share("settled", controller="RL", task=t.name) for r in runs])[0]
            parts.append(f"{t.name} {e:.2f}° ({settled:.0%} settled)")
    settled_e = mean_sd(
        [mean_sd([x["e_abs_deg"] for x in r.select("RL", level) if x["settled"]])[0] for r in runs]
    )[0]
    text = "above it: " + ", ".join(parts) if parts else "no single task carries it"
    return (
        f"{text}; a settled repetition ends wherever the brake caught it inside the ±2° band "
        f"(mean {settled_e:.2f}° over the settled ones), an unsettled one wherever the arm was at 2 s"
    )


def _why_unsettled(runs: list[Run]) -> str:
    parts = []
    for t in TASKS:
        if t.subject not in SEED_003:
            continue
        s = mean_sd([r.share("settled", controller="RL", task=t.name) for r in runs])[0]
        if s < TARGET_SETTLED:
            parts.append(f"{t.name} {s:.0%}")
    return "below it: " + ", ".join(parts) if parts else "spread over the tasks"


def _what_was_run(runs: list[Run]) -> list[str]:
    lines = [
        "## What was run",
        "",
        "Per seed S, from a clean checkout (`make .venv/.spinal-installed`):",
        "",
        "```sh",
        "spinal sysid fes    --seed S --out out/fes-S     # acquisition, rate steps, surrogates, step probes",
        "spinal train ppo    --seed S --backend local --surrogates out/fes-S --out out/fes-S/policies",
        "spinal tune pid     --seed S --steps out/fes-S --out out/fes-S/policies",
        "spinal evaluate fes --seed S --policies out/fes-S/policies --surrogates out/fes-S \\",
        "    --out out/fes-S/evaluation --record docs/data/fes/seedS.json",
        "spinal evaluate fes --from docs/data/fes --doc docs/results-fes.md --images docs/img   # this page",
        "```",
        "",
        "`python -m bench.fes_pipeline --seed S --out out/fes-S` runs the first four, times each and writes "
        "the record (the costs below come from it).",
        "",
        _budget(runs),
        "",
    ]
    costs = [r.record.get("costs") or {} for r in runs]
    stages = [s for s in ("sysid", "ppo", "pid", "evaluate") if any(s in c for c in costs)]
    if stages:
        lines += [
            "| stage | CPU time per seed | wall time per seed |",
            "| --- | --- | --- |",
        ]
        for s in stages:
            cpu = [c[s]["cpu_s"] for c in costs if s in c]
            wall = [c[s]["wall_s"] for c in costs if s in c]
            lines.append(f"| `{s}` | {span(cpu, 0)} s | {span(wall, 0)} s |")
        lines += [
            "",
            "Measured on a 2-core machine shared with other jobs (wall times are pessimistic; CPU times are "
            "the steadier figure).",
            "",
        ]
    return lines


def _budget(runs: list[Run]) -> str:
    """What the records say was run, and whether that is the papers' full budget."""
    samples = {v.get("samples") for r in runs for v in r.record["surrogates"].values()}
    steps = {
        ch["probe"]["repetitions"] for r in runs for v in r.record["steps"].values() for ch in v.values()
    }
    iterations = {v["iterations"] for r in runs for v in r.record["ppo"].values()}
    protocol = runs[0].record.get("protocol", {})
    reps = protocol.get("repetitions")
    full = samples == {35_000} and steps == {10} and iterations == {150} and reps == 10

    def one(values: set[Any]) -> str:
        return "/".join(str(v) for v in sorted(values, key=str)) or "–"

    return (
        ("The papers' full budget, nothing reduced: " if full else "A reduced budget (not the papers'): ")
        + f"{one(samples)} acquisition samples per subject (repetitions of 50 ticks), the step probe at "
        f"ū = 400 µs × 50 steps × {one(steps)} repetitions, PPO with I = 50, batch I × 100 and "
        f"{one(iterations)} iterations per policy, and {reps} repetitions per task and controller "
        f"{protocol.get('rest_s', 10):g} s apart, {protocol.get('recovery_s', 300):g} s between blocks."
    )


def _surrogates(runs: list[Run]) -> list[str]:
    n = len(runs)
    lines = [
        "## Surrogates (seed 003 II-C.2, seed 004 II-E)",
        "",
        "One hidden layer of 13 tanh units, [φ, φ̇, φ̈, h, h′ (Eq. 8–9), action] in, MSE and Adam, the "
        "last 20 % of the acquisition's repetitions held out. Three forms were fitted and validated on "
        "each subject and seed; the refined one is what PPO trained on:",
        "",
        "- *absolute*: the network outputs the next state, as Eq. 4 is printed;",
        "- *increment*: the network outputs s_{n+1} − s_n (same data, units, loss and size);",
        "- *increment, refined open loop*: the increment form, then fitted to its own open-loop rollouts "
        "over the training repetitions (the output-error fit of system identification; beyond the papers, "
        "which fit one step).",
        "",
        "Each is validated where PPO uses it, open loop over the 50-tick training horizon from each "
        "held-out repetition's first state under its recorded actions (RMSE of φ over the 50 ticks), and "
        "on the rate-step probe (the agonist pulsed every tick from rest, 10 repetitions: the final "
        "displacement of the rig and of the surrogate), beside the one-step MSE (z-scored next state, "
        "the scale of the paper's figure) that cannot show a bias that builds up over a rollout.",
        "",
        "| subject | form | one-step MSE φ / φ̇ / φ̈ | 50-tick RMSE, held out [°] | rate step: RMSE [°] | "
        "rate step: displacement rig / surrogate [°] |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for k in range(1, 8):
        if not any(f"s{k}" in r.record["surrogates"] for r in runs):
            continue
        for form in FORMS:
            mse = " / ".join(sig([r.surrogate(k, form, key, "mse") for r in runs]) for key in MSE_KEYS)
            held = ms([r.surrogate(k, form) for r in runs])
            step = ms([r.surrogate(k, form, "phi_rmse_deg", "step") for r in runs])
            rig = ms([r.surrogate(k, form, "displacement_rig_deg", "step") for r in runs], 1)
            sur = ms([r.surrogate(k, form, "displacement_surrogate_deg", "step") for r in runs], 1)
            lines.append(f"| S{k} | {FORM_LABEL[form]} | {mse} | {held} | {step} | {rig} / {sur} |")
    held = {f: [r.surrogate(k, f) for r in runs for k in range(1, 6)] for f in FORMS}
    mse = {f: [r.surrogate(k, f, "phi_deg", "mse") for r in runs for k in range(1, 6)] for f in FORMS}
    acc = {f: [r.surrogate(k, f, "phiddot_deg_s2", "mse") for r in runs for k in range(1, 6)] for f in FORMS}
    lines += [
        "",
        f"Over S1–S5 and the {n} seeds: the absolute form's one-step MSE on φ, "
        f"{span(mse['absolute'], 4)}, is at or below the paper's 0.002, and its held-out 50-tick RMSE is "
        f"{span(held['absolute'])}°: a one-step error that small is a bias, and it accumulates along a "
        "rollout, the multi-step error PPO trains on. The increment form's is "
        f"{span(held['increment'])}° (one-step φ {span(mse['increment'], 5)}), refined "
        f"{span(held['refined'])}°; the refinement gives up some one-step φ̈ error for it (φ̈ "
        f"{span(acc['increment'], 3)} one step ahead before, {span(acc['refined'], 3)} after).",
        "",
    ]
    return lines


def _pid(runs: list[Run]) -> list[str]:
    first = runs[0].record["pid"]
    design = next(iter(first.values()))["design"] if first else {}
    lines = [
        "## PID (seed 003 II-D)",
        "",
        "The agonist's averaged step response (ū = 400 µs, 50 samples, 10 repetitions) identified by "
        "instrumental variables, then Eq. 5's gains tuned on the linear loop as MATLAB's pidtune does it "
        f"(a phase-margin target): stable, phase margin ≥ {design.get('phase_margin_min_deg', 60):g}°, gain "
        f"margin ≥ {design.get('gain_margin_min_db', 6):g} dB, no overshoot (≤ "
        f"{100 * design.get('overshoot_tol', 0.005):g} % of the step), and the width the task's step from "
        f"rest asks of the unclipped loop within the {design.get('pulse_width_max_us', 500):g} µs cap; "
        "among those the least integrated absolute error. Nothing leans on the clip, and no "
        "recruitment-threshold offset is used (the executor has none; the paper's PID had none).",
        "",
        "| task | step [°] | k_P / k_I / k_D [µs/°] | phase margin [°] | gain margin [dB] | nominal settling "
        "into ±2° [s] | limited by |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for t in TASKS:
        tun = [r.record["pid"][t.name]["tuning"] for r in runs if t.name in r.record["pid"]]
        if not tun:
            continue
        step = runs[0].record["pid"][t.name]["design"]["reference_step_deg"]
        gains = " / ".join(ms([x[k] for x in tun], 2) for k in ("kp", "ki", "kd"))
        limits = sorted({lim for x in tun for lim in x["limited_by"]})
        lines.append(
            f"| {t.name} | {step:g} | {gains} | {ms([x['phase_margin_deg'] for x in tun], 0)} | "
            f"{ms([x['gain_margin_db'] for x in tun], 0)} | {ms([x['settling_s'] for x in tun])} | "
            f"{', '.join(limits)} |"
        )
    settle = [
        r.record["pid"][t.name]["tuning"]["settling_s"]
        for r in runs
        for t in TASKS
        if t.subject in SEED_003 and t.name in r.record["pid"]
    ]
    slow = sum(s > 2.0 for s in settle)
    poles = [
        np.roots([1.0, ch["iv"]["a1"], ch["iv"]["a2"]])
        for r in runs
        for subj in r.record["steps"].values()
        for ch in subj.values()
    ]
    complex_pairs = sum(bool(np.iscomplex(p).any()) for p in poles)
    radius = [float(np.abs(p).max()) for p in poles]
    lines += [
        "",
        f"On S1–S5 the nominal loop takes {span(settle)} s to settle into the brake's ±2°; {slow} of "
        f"{len(settle)} designs take longer than the 2 s repetition on their own linear model. The "
        f"identified plants' poles lie at radius {span(radius, 3)} ({complex_pairs} of {len(poles)} models "
        "a complex pair: a slow, lightly damped arm), and without overshoot and within the margins a linear "
        "PID cannot be fast on them. On the rig the muscles' recruitment threshold, a dead zone the linear "
        "model does not have, makes small widths do nothing at all.",
        "",
    ]
    return lines


def _fatigue(runs: list[Run]) -> list[str]:
    fit = {c: [r.fitness_last(c) for r in runs] for c in CONTROLLERS}
    lowest = {
        c: pct([x["agonist_fitness"] for r in runs for x in r.select(c, subjects=None)], 0)
        for c in CONTROLLERS
    }
    return [
        "## Fatigue across a session",
        "",
        "Each subject's session runs on one person, in seed 003's order: 10 repetitions of the low target "
        "with RL, 5 minutes' recovery, 10 with PID, 5 minutes, then the high target with RL and with PID; "
        "repetitions 10 s apart. Each repetition is its own episode on a freshly powered bench, but the "
        "muscles' fitness at its end, recovered over the rest by the emulated muscle's own rule, is where "
        "the next one starts. The agonist's fitness as a block's 10th repetition begins (1 = rested; mean "
        f"over S1–S5's blocks): RL {ms(fit['RL'], 3)}, PID {ms(fit['PID'], 3)}; the lowest at any "
        f"repetition's start, all tasks and seeds: RL {lowest['RL']:.3f}, PID {lowest['PID']:.3f}. The "
        "emulated muscles' fatigue and recovery time constants (40–60 s under fully recruiting pulses at "
        "25 Hz, 80–120 s at rest) are what set how much 2 s of stimulation every 12 s costs.",
        "",
    ]


def _reward_term(runs: list[Run]) -> list[str]:
    shares = [s for r in runs for s in r.reward_share()]
    diffs = [
        abs(x["reward_acceleration"] - x["reward_acceleration_telescoped"])
        for r in runs
        for x in r.select("RL", subjects=None)
    ]
    acc = [abs(x["reward_acceleration"]) for r in runs for x in r.select("RL", subjects=None)]
    return [
        "## The reward's φ̈ term",
        "",
        f"Eq. 2 is kept as the paper writes it, r = −(φᵗ − φ_{{i+1}})² − α·φ̈_{{i+1}} with α = {ALPHA:g}, "
        "the acceleration signed and taken per sample (φ̈·dt², the papers give no unit). Summed over an "
        "episode, with φ̈ the difference of successive velocities (as the rig's board estimate is; the "
        "surrogate's φ̈ follows its φ̇ as far as it learnt to), the term telescopes: Σ φ̈·dt² = "
        "dt·(φ̇_I − φ̇_0), so it adds −α·dt·(φ̇ at the end − φ̇ at the start) to the return (exactly "
        "without discounting, nearly with γ = 0.99). It does not penalise "
        "acceleration along the way, so it cannot make a movement smoother; it only prefers, by a "
        "little, an episode that ends with the arm moving toward flexion. Measured on every RL repetition "
        f"on the rig: its share of the return is {_pct(mean_sd(shares)[0])} on average and at most "
        f"{_pct(pct(shares, 100))}; the sum and its telescoped form differ by at most {pct(diffs, 100):.3g} "
        f"(the term itself is at most {pct(acc, 100):.3g}). So the overshoot is not the φ̈ term's doing; "
        "what it comes from is not measured here. Eq. 2 puts no price on a pulse, so nothing in the "
        "reward keeps a policy from driving the arm fast and braking it with the antagonist.",
        "",
    ]


def _pct(x: float) -> str:
    if not math.isfinite(x):
        return "–"
    return f"{100 * x:.3f} %" if x < 0.01 else f"{100 * x:.2f} %"


def _seeds(runs: list[Run], repro: dict[str, Any] | None) -> list[str]:
    lines = [
        "## One seed against another, one machine against another",
        "",
        "RL's per-task e_abs over the seeds (mean, and the seeds' range):",
        "",
        "| task | " + " | ".join(f"seed {r.seed}" for r in runs) + " | range |",
        "| --- | " + " | ".join("---" for _ in runs) + " | --- |",
    ]
    for t in TASKS:
        vals = [r.mean("e_abs_deg", controller="RL", subjects=None, task=t.name) for r in runs]
        if not _finite(vals).size:
            continue
        lines.append(
            f"| {t.name} | "
            + " | ".join(f"{v:.2f}" for v in vals)
            + f" | {pct(vals, 100) - pct(vals, 0):.2f} |"
        )
    lines += [
        "",
        "Within one machine and software build every stage is bit-reproducible from its seed (the tests "
        "check the lockstep episodes, the surrogate fit and PPO for this). Across machines it is not "
        "guaranteed: the surrogate fit and PPO run numpy's and torch's kernels, which pick SIMD code by "
        "the CPU (numpy's tanh and exp, MKL's and OpenBLAS's matrix products), and the last bits they "
        "differ in grow through training into a different policy wherever the learning is marginal.",
        "",
    ]
    if repro:
        lines += _repro_lines(repro)
    return lines


def _repro_lines(repro: dict[str, Any]) -> list[str]:
    variants = repro["variants"]
    pins = variants["avx2"]["env"]
    lines = [
        f"`python -m bench.fes_reproducibility` ran {repro['description']} four times, each in its own "
        "process: twice as it is, once with the kernels held to an AVX2 machine's ("
        + ", ".join(f"`{k}={v}`" for k, v in pins.items())
        + "), which is what moving the run to an older CPU does, and once on MKL's most conservative "
        "code path (`MKL_CBWR=COMPATIBLE`), standing for a CPU on which MKL picks another path than "
        "here. Bit-identical to the first run:",
        "",
        "| stage | " + " | ".join(v["label"] for v in variants.values()) + " |",
        "| --- | " + " | ".join("---" for _ in variants) + " |",
    ]
    for stage, same in repro["identical"].items():
        lines.append(f"| {stage} | " + " | ".join("yes" if same[k] else "no" for k in variants) + " |")
    e = repro["e_abs_deg"]
    sentences = []
    for k, v in variants.items():
        differ = [stage for stage, same in repro["identical"].items() if not same[k]]
        if differ:
            sentences.append(
                f"{v['label']}: {', '.join(differ)} differ, and {repro['task']}'s RL e_abs moved from "
                f"{e['first']:.2f}° to {e[k]:.2f}°"
            )
        else:
            sentences.append(f"{v['label']}: every stage bit-identical")
    lines += [
        "",
        "; ".join(sentences) + ". Every row of this page is a run on one machine and one build of the "
        "libraries; a machine on which the libraries take other code paths (or other versions of them) "
        "can train other policies from the same seed, and the spread over seeds above is the measure of "
        "how much that moves the results.",
        "",
    ]
    return lines


def _table_003(runs: list[Run]) -> list[str]:
    lines = [
        "## Seed 003's testing session (S1–S5), in the layout of its Table II",
        "",
        "Ours: the mean over the seeds ± the s.d. over the seeds of each seed's cell (a cell: the mean "
        "over its 50 repetitions, i_set over the settled ones); p from the linear mixed model (controller, "
        "task and their interaction fixed, sum-coded; subject random), one per seed. The paper's row "
        "(mean ± s.e.) below each of ours.",
        "",
        "| Metrics | RL low | RL high | PID low | PID high | P_controller | P_task | P_interaction |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for metric, label in stats.METRICS:
        cells = [ms(_cells(runs, metric, c, lv), 3) for c in CONTROLLERS for lv in LEVELS]
        ps = [", ".join(fmt_p(r.p(metric)[k]) for r in runs) for k in ("controller", "task", "interaction")]
        lines.append(f"| {label} ours | " + " | ".join(cells + ps) + " |")
        lines.append(f"| {label} paper | " + " | ".join(stats.PAPER_003[metric]) + " |")
    o = {c: [r.share("overshoot", controller=c) for r in runs] for c in CONTROLLERS}
    s = {c: [r.share("settled", controller=c) for r in runs] for c in CONTROLLERS}
    d = {c: [r.dissimilarity(c) for r in runs] for c in CONTROLLERS}
    quart = {
        c: f"{ms([pct(x, 50) for x in d[c]])} [{ms([pct(x, 25) for x in d[c]])}, "
        f"{ms([pct(x, 75) for x in d[c]])}]"
        for c in CONTROLLERS
    }
    lines += [
        "",
        "| | RL | PID |",
        "| --- | --- | --- |",
        f"| overshoot share ours | {ms(o['RL'], 0, pct=True)} | {ms(o['PID'], 0, pct=True)} |",
        "| overshoot share paper | 16 % | 31 % |",
        f"| d [°] ours, median [quartiles] | {quart['RL']} | {quart['PID']} |",
        f"| d [°] paper | {stats.PAPER_003_DISSIMILARITY['RL']} | {stats.PAPER_003_DISSIMILARITY['PID']} |",
        f"| settled within 2 s | {ms(s['RL'], 0, pct=True)} | {ms(s['PID'], 0, pct=True)} |",
        "",
    ]
    return lines


def _table_004(runs: list[Run]) -> list[str]:
    lines = [
        "## Seed 004's four tasks, in the layout of its Table II",
        "",
        "Ours: mean ± s.d. over all the seeds' repetitions (i_set over the settled ones), as the paper's "
        "spread is over repetitions; d the mean over the seeds; the paper's RL in brackets (it tested no "
        "PID).",
        "",
        "| Task | controller | e_abs [°] | i_set [s] | sm | d [°] | settled | overshoot |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in ("s6-low", "s6-high", "s7-low", "s7-high"):
        for c in CONTROLLERS:
            rows = [x for r in runs for x in r.select(c, subjects=None, task=name)]
            if not rows:
                continue
            cols = [
                stats.fmt(*stats.mean_sd([x[m] for x in rows])[:2], 2)
                for m in ("e_abs_deg", "i_set_s", "smoothness")
            ]
            d = mean_sd([r.record["dissimilarity"].get(name, {}).get(c) for r in runs])[0]
            cols.append(f"{d:.2f}" if math.isfinite(d) else "–")
            if c == "RL":
                cols = [
                    f"{ours} ({theirs})" for ours, theirs in zip(cols, stats.PAPER_004[name], strict=True)
                ]
            settled = sum(bool(x["settled"]) for x in rows)
            over = float(np.mean([bool(x["overshoot"]) for x in rows]))
            lines.append(f"| {name} | {c} | " + " | ".join(cols) + f" | {settled}/{len(rows)} | {over:.0%} |")
    starts = [
        x
        for r in runs
        for x in r.select(subjects=None, task="s6-low")
        if x["i_set_s"] is not None and x["i_set_s"] <= 0.04
    ]
    total = sum(len(r.select(subjects=None, task="s6-low")) for r in runs)
    lines += [
        "",
        "Seed 004's 92° → 90° task (s6-low) starts inside the brake's ±2° band whenever the relaxed angle "
        f"comes out below 92°: {len(starts)} of its {total} repetitions (both controllers) were braked on "
        "the first tick (i_set ≤ 0.04 s, sm 0), so its row is not comparable with the paper's 1.16 s.",
        "",
    ]
    return lines


def _per_task(runs: list[Run]) -> list[str]:
    lines = [
        "## Per task",
        "",
        "Mean ± s.d. over the seeds of each seed's task mean (settled: of all the seeds' repetitions).",
        "",
        "| task | controller | target [°] | e_abs [°] | sm | i_set [s] | settled | overshoot | d [°] "
        "| pulses |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for t in TASKS:
        for c in CONTROLLERS:
            where = {"controller": c, "subjects": None, "task": t.name}
            if not any(r.select(**where) for r in runs):
                continue
            settled = sum(sum(bool(x["settled"]) for x in r.select(**where)) for r in runs)
            total = sum(len(r.select(**where)) for r in runs)
            d = [r.record["dissimilarity"].get(t.name, {}).get(c) for r in runs]
            pulses = [mean_sd([x["biceps"] + x["triceps"] for x in r.select(**where)])[0] for r in runs]
            lines.append(
                f"| {t.name} | {c} | {t.target_deg:g} | {ms([r.mean('e_abs_deg', **where) for r in runs])} | "
                f"{ms([r.mean('smoothness', **where) for r in runs])} | "
                f"{ms([r.mean('i_set_s', **where) for r in runs])} | {settled}/{total} | "
                f"{ms([r.share('overshoot', **where) for r in runs], 0, pct=True)} | {ms(d)} | "
                f"{ms(pulses, 1)} |"
            )
    return [*lines, ""]


FIGURES = {
    "s4-low": (
        "fes_003_fig2_s4_low.png",
        "Seed 003 Fig. 2 layout: S4, low target (70°). (a) RL trajectories, (b) the pulses of the "
        "highlighted one, (c) PID trajectories, (d) its pulse width.",
    ),
    "s4-high": ("fes_003_fig3_s4_high.png", "Seed 003 Fig. 3 layout: S4, high target (90°)."),
    "s6-high": ("fes_004_fig2_s6_high.png", "Seed 004 Fig. 2 layout: the high-range flexion (92° → 70°)."),
    "s6-low": ("fes_004_fig3_s6_low.png", "Seed 004 Fig. 3 layout: the low-range flexion (92° → 90°)."),
}


def _figure_lines(runs: list[Run], image_dir: str) -> list[str]:
    lines = ["## Figures", "", f"From seed {runs[0].seed}'s testing session.", ""]
    for name in FIGURE_TASKS:
        if name not in runs[0].record["trajectories"]:
            continue
        png, caption = FIGURES[name]
        lines += [
            f"![{caption}]({image_dir}/{png})",
            "",
            f"*{caption} Stars: setting times; dashed: target.*",
            "",
        ]
    return lines


def figures(run: Run, out_dir: Path) -> list[Path]:
    """The papers' figure layouts from one run's stored trajectories."""
    from spinal.tools.fes.figures import task_figure
    from spinal.tools.fes.session import TaskResult, Trial

    written = []
    for name in FIGURE_TASKS:
        per = run.record["trajectories"].get(name)
        if not per:
            continue
        results = []
        for c in CONTROLLERS:
            if c not in per:
                continue
            rows = sorted(run.select(c, subjects=None, task=name), key=lambda x: x["index"])
            trials = [
                Trial(
                    controller=c,
                    task=name,
                    subject=row["subject"],
                    level=row["level"],
                    target_deg=row["target_deg"],
                    index=row["index"],
                    seed=row["seed"],
                    phi=traj["phi"],
                    phidot=[],
                    phiddot=[],
                    codes=traj["codes"],
                    signed_width_us=traj["signed_width_us"],
                    e_abs_deg=row["e_abs_deg"],
                    smoothness=row["smoothness"],
                    i_set_s=row["i_set_s"],
                    overshoot=row["overshoot"],
                    overshoot_deg=row["overshoot_deg"],
                    pulses={"biceps": row["biceps"], "triceps": row["triceps"]},
                )
                for row, traj in zip(rows, per[c], strict=True)
            ]
            results.append(TaskResult(c, task_by_name(name), trials))
        written.append(task_figure(results, Path(out_dir) / FIGURES[name][0]))
    return written
