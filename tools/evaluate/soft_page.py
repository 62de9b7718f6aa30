# ruff: noqa: E501  (the page's prose is written line for line as it reads, with its numbers' expressions)
"""docs/results-soft.md from the soft arm's committed records: every table, figure and number in the
page's prose is computed here from the JSON in one folder (`spinal evaluate soft --from DIR`).

The folder holds what the run commands wrote: `memory-<seed>.json` (`spinal identify soft memory`, one per
emulator build, through the daemon), `evaluation-<seed>.json` (`spinal evaluate soft --record`, the
policies learned on that memory, on their own build and on the others), `stiffness.json` and
`workspace.json` (`spinal identify soft stiffness` and `workspace`). Means are given ± the sample
standard deviation over the runs (learning seeds and builds) they are taken over.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinal.device_sim.rigs.soft_arm.model import ModuleGeometry
from spinal.tools.identify import soft_memory
from spinal.tools.identify.soft_memory import Memory
from spinal.tools.identify.soft_stiffness import CONFIGS, Curve

BOTH, POSITION = "position+stiffness", "position only"
PAPER = {
    "workspace_cm": (29.0, 27.6, 20.0),
    "stiffness_range": (0.3, 7.2),
    "memory_stiffness_range": (0.5, 3.7),
    "variability_pct": {30: {"I": 50, "II": 126, "III": 60}, 50: {"I": 100, "II": 222, "III": 123}},
    "bend_rad": math.pi,  # "approximately 180°"
}
TARGETS = {"own": 0.90, "other": 0.75, "plan_factor": 2.0}
COMMAND = "spinal evaluate soft --from docs/data/soft"


@dataclass
class PageData:
    """The records of one folder, by emulator build."""

    memories: dict[int, Memory]
    checks: dict[int, dict[str, Any] | None]
    evaluations: dict[int, dict[str, Any]]
    stiffness: dict[str, Any]
    workspace: dict[str, Any]

    def runs(self, variant: str | None = None, group: str | None = None) -> list[dict[str, Any]]:
        """Every run of every evaluation, tagged with the build its memory came from."""
        out = []
        for seed, ev in sorted(self.evaluations.items()):
            for r in ev["runs"]:
                if (variant is None or r["variant"] == variant) and (group is None or r["group"] == group):
                    out.append({**r, "memory_seed": seed})
        return out


def load(folder: Path) -> PageData:
    """Read a record folder; a missing or unreadable record is an error naming the file."""
    folder = Path(folder)
    memories, checks, evaluations = {}, {}, {}
    for path in sorted(folder.glob("memory-*.json")):
        seed = _seed_of(path)
        memories[seed] = Memory.load(path)
        checks[seed] = json.loads(path.read_text()).get("plant_check")
    for path in sorted(folder.glob("evaluation-*.json")):
        evaluations[_seed_of(path)] = json.loads(path.read_text())
    if not memories or not evaluations:
        raise ValueError(f"{folder} holds no memory-<seed>.json or no evaluation-<seed>.json")
    missing = sorted(set(evaluations) - set(memories))
    if missing:
        raise ValueError(f"{folder}: evaluations of builds {missing} have no memory file")
    stiffness = json.loads((folder / "stiffness.json").read_text())
    workspace = json.loads((folder / "workspace.json").read_text())
    return PageData(memories, checks, evaluations, stiffness, workspace)


def _seed_of(path: Path) -> int:
    m = re.fullmatch(r"[a-z]+-(\d+)\.json", path.name)
    if m is None:
        raise ValueError(f"{path}: record names end in -<emulator seed>.json")
    return int(m.group(1))


# --- numbers as the page writes them --------------------------------------------------------------


def _f(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _ms(values: Iterable[float | None], digits: int = 2) -> str:
    """mean ± s.d. (sample) of the values given; one value alone has no spread."""
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return "–"
    if v.size == 1:
        return f"{v[0]:.{digits}f}"
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1):.{digits}f}"


def _pct(n: int, total: int) -> str:
    return "–" if total == 0 else f"{100.0 * n / total:.0f} %"


def _count(flags: Sequence[bool]) -> str:
    return f"{sum(flags)} of {len(flags)} ({_pct(sum(flags), len(flags))})"


def _per_build(data: PageData, value: Callable[[list[dict[str, Any]]], float | None]) -> list[float]:
    """A figure computed per memory build (over that build's runs), for a mean ± s.d. across builds."""
    out = []
    for seed in sorted(data.evaluations):
        v = value([r for r in data.runs() if r["memory_seed"] == seed])
        if v is not None:
            out.append(v)
    return out


def _rate(flags: list[bool]) -> float | None:
    return None if not flags else 100.0 * sum(flags) / len(flags)


# --- what the numbers say ---------------------------------------------------------------------------


def plan_ok(run: dict[str, Any], key: str = "learning") -> bool:
    shortest = run[key]["shortest_path"]
    return shortest is not None and run[key]["plan_length"] <= TARGETS["plan_factor"] * shortest


def own_ok(run: dict[str, Any]) -> bool:
    """The first target's test of one run: solved on its own build, with a plan ≤ 2× the shortest path."""
    return bool(run["rig"]["solved"]) and plan_ok(run)


def other_results(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [x for r in runs for x in r.get("other_builds", {}).values()]


def geometry_bound() -> dict[str, float]:
    """What the paper's own module allows: its length, tendon release and ring radius (II, V-A)."""
    g = ModuleGeometry()
    length = g.segments * g.segment_m * 1e3
    release = g.servo_max_deg * g.release_m_per_deg * 1e3
    r = g.radius_m * 1e3
    longest = length + release
    # Three lines 120° apart: for a bend θ towards ψ their lengths spread by r·θ·(max − min of cos(ψ − α_i)),
    # 1.5 with ψ on a line (the two others released alike) up to √3 between two: the smallest bounds θ.
    spread_min, spread_max = 1.5, math.sqrt(3.0)
    theta = release / (r * spread_min)
    arc = length + 2.0 * release / 3.0  # the centre line with two lines out by the whole release
    side = arc * (1.0 - math.cos(theta)) / theta
    best = max(np.linspace(1e-3, math.pi, 2000), key=lambda t: (1 - math.cos(t)) / t)
    return {
        "length_mm": length,
        "release_mm": release,
        "longest_mm": longest,
        "cc_side_factor": (1 - math.cos(best)) / best,
        "cc_side_mm": longest * (1 - math.cos(best)) / best,
        "cc_best_deg": math.degrees(best),
        "theta_rad": theta,
        "theta_deg": math.degrees(theta),
        "theta_wrong_rad": release / (r * spread_max),
        "arc_mm": arc,
        "side_mm": side,
    }


def memory_fit(memory: Memory) -> list[dict[str, float]]:
    """Per configuration: S against the summed chamber pressure, least squares (the chambers' p·A sets
    the force at 1 cm once the lines go slack)."""
    out = []
    n = memory.levels_bar.size**3
    for c, name in enumerate(memory.configs):
        bars = np.array([memory.actuation(c * n + i)[1].sum() for i in range(n)])
        s = memory.stiffness_n_per_cm[c].reshape(-1)
        slope, offset = np.polyfit(bars, s, 1)
        residual = s - (offset + slope * bars)
        r2 = 1.0 - residual.var() / s.var()
        out.append(
            {"config": name, "offset": offset, "slope": slope, "r2": r2, "lo": s.min(), "hi": s.max(),
             "bar_lo": bars.min(), "bar_hi": bars.max()}
        )  # fmt: skip
    return out


def build_differences(data: PageData) -> dict[str, Any]:
    """Between every two measured builds, at the same actuation: how far apart the tips and stiffnesses
    are, over all 250 entries and at the position-and-stiffness runs' target entries."""
    seeds = sorted(data.memories)
    tips, stiff, within = [], [], []
    for a in seeds:
        for b in seeds:
            if a == b:
                continue
            ma, mb = data.memories[a], data.memories[b]
            tips.append(np.linalg.norm(ma.flat_tip() - mb.flat_tip(), axis=1))
            stiff.append(np.abs(ma.flat_stiffness() - mb.flat_stiffness()))
            for r in data.runs(BOTH):
                if r["memory_seed"] != a or str(b) not in r.get("other_builds", {}):
                    continue
                t = r["target"]
                d = float(np.linalg.norm(mb.flat_tip()[t] - np.array(r["target_tip_mm"])))
                e = abs(float(mb.flat_stiffness()[t]) - r["target_stiffness_n_per_cm"])
                within.append((d <= 1.5 and e <= 0.2, bool(r["other_builds"][str(b)]["solved"])))
    if not tips:
        return {}
    t, s = np.concatenate(tips), np.concatenate(stiff)
    return {
        "pairs": len(tips),
        "tip_median": float(np.median(t)),
        "tip_max": float(t.max()),
        "tip_over": float(np.mean(t > 1.5)),
        "stiff_median": float(np.median(s)),
        "stiff_max": float(s.max()),
        "stiff_over": float(np.mean(s > 0.2)),
        "target_within": within,
    }


# --- the page ----------------------------------------------------------------------------------------


def page(data: PageData) -> str:
    """The whole results page as markdown."""
    parts = [
        _head(data),
        _claims(data),
        _targets(data),
        _what_was_run(data),
        _differences(data),
        _readings(data),
        _workspace(data),
        _stiffness(data),
        _memory(data),
        _learning(data),
        _evaluation(data),
        _timing(data),
    ]
    return "\n\n".join(p.strip("\n") for p in parts) + "\n"


def write_page(data: PageData, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page(data))
    return path


def write_figures(data: PageData, img: Path) -> list[Path]:
    """The page's figures (Fig. 6-9 and ours) from the same records, into `img`."""
    from spinal.tools.evaluate import soft_plots
    from spinal.tools.identify import soft_plots as identify_plots

    img.mkdir(parents=True, exist_ok=True)
    first = min(data.memories)
    ws = data.workspace
    cloud = np.array(ws["cloud_mm"])
    title = (
        f"Workspace, {ws['points']} points ({ws['source']}, build {ws['emulator_seed']}), "
        f"extent {np.round(ws['extent_mm'], 1).tolist()} mm; stiffness map of build {first}"
    )
    curves = [Curve.from_dict(c) for c in data.stiffness["curves"]]
    seed = data.stiffness.get("emulator_seed")
    paths = [
        identify_plots.workspace_figure(cloud, img / "soft_fig6_workspace.png", title, data.memories[first]),
        identify_plots.axial_figure(curves, img / "soft_fig7_axial.png", f"Axial F-D (plant, build {seed})"),
        identify_plots.lateral_figure(
            curves, img / "soft_fig8_lateral.png", f"Lateral stiffness (build {seed})"
        ),
    ]
    paths += soft_plots.figure9(data.runs(), data.memories[first], img)
    for path in paths:
        _shrink(path)
    return paths


def _shrink(path: Path) -> None:
    """A figure as a 256-colour palette PNG: the same picture in a third of the bytes, for the repository."""
    from PIL import Image

    with Image.open(path) as image:
        small = image.convert("RGB").quantize(256)
    small.save(path, optimize=True)


def _head(data: PageData) -> str:
    builds = sorted(data.evaluations)
    return f"""
# Soft arm: identification, cooperative SARSA(λ) and its evaluation on the emulator

<!-- Generated by `{COMMAND}` (tools/evaluate/soft_page.py) from the records in docs/data/soft/:
     edit the generator or rerun the records, not this page. -->

This is seed 002's Sections IV and V ("a soft hybrid-actuated manipulator for assistive bathing": the
distal module, its workspace, its stiffness, the memory, multi-objective cooperative SARSA(λ) with tile
coding) run on our emulated module: the daemon, the Dynamixel Protocol 2.0 wire at 1 Mbaud, the
emulated winches, valves, tracker and probe, and the MuJoCo module behind them, in lockstep. Each
emulator seed is one build of the module (its manufacturing tolerances drawn from the seed, below); the
memory was measured through the daemon on builds {_list(builds)}, and every policy learned on one build's
memory runs on that build (the paper's protocol) and on the other ones (a lab's second module). Every
number, table and figure below is computed by `{COMMAND}` from the records
committed in `docs/data/soft/`; mean ± s.d. are over the runs they name (learning seeds and builds).
"""


def _list(values: Iterable[Any]) -> str:
    v = [str(x) for x in values]
    return v[0] if len(v) == 1 else ", ".join(v[:-1]) + " and " + v[-1]


def _variability(data: PageData) -> dict[float, dict[str, float]]:
    out: dict[float, dict[str, float]] = {}
    for key, v in data.stiffness["axial_force_variability"].items():
        config, _, release = key.split()
        out.setdefault(float(release.removesuffix("deg")), {})[config] = v["emulator_pct"]
    return out


def _trends(data: PageData) -> dict[str, Any]:
    table = data.stiffness["stiffness_n_per_cm"]
    rising = [all(np.diff([by[b] for b in sorted(by)]) > 0) for by in table.values() if len(by) > 1]
    lower, exceptions = [], []
    for key, by in table.items():
        config, axis, release = key.split()
        if release == "50deg" and f"{config} {axis} 30deg" in table:
            other = table[f"{config} {axis} 30deg"]
            higher = [b for b in by if b in other and by[b] >= other[b]]
            lower.append(not higher)
            exceptions += [
                f"{config} {axis} at {b} bar ({_f(by[b])} against {_f(other[b])} N/cm)" for b in higher
            ]
    return {"rising": rising, "lower_at_50": lower, "exceptions": exceptions}


def _claims(data: PageData) -> str:
    ws, bound = data.workspace, geometry_bound()
    ext = ws["extent_cm"]
    lo, hi = data.stiffness["range_n_per_cm"]
    tr = _trends(data)
    var = _variability(data)
    levels = next(iter(data.memories.values())).levels_bar
    mem_lo = [float(m.flat_stiffness().min()) for m in data.memories.values()]
    mem_hi = [float(m.flat_stiffness().max()) for m in data.memories.values()]
    main = data.runs(BOTH, "main")
    pairs = data.runs(BOTH, "pair")
    pos = data.runs(POSITION, "main")
    pos_in = [r["rig"]["position_reached"] for r in pos]
    pos_stiff = [r["rig"]["stiffness_error_n_per_cm"] for r in pos]
    both_stiff = [r["rig"]["stiffness_error_n_per_cm"] for r in main]
    pos_stiff_in = [e is not None and e <= 0.2 for e in pos_stiff]
    distinct = []
    for name in sorted({r["name"] for r in main}):
        for seed in sorted(data.evaluations):
            tips = [
                tuple(r["rig"]["tip_mm"] or ())
                for r in main
                if r["name"] == name and r["memory_seed"] == seed
            ]
            if len(tips) > 1:
                distinct.append(len({tuple(np.round(t, 0)) for t in tips}))
    rows = [
        ("claim (seed 002)", "paper", "emulator (mean ± s.d. where over runs)", "holds on the emulator?"),
        (
            "Workspace (V-A, Fig. 6)",
            f"{_f(PAPER['workspace_cm'][0], 1)} × {_f(PAPER['workspace_cm'][1], 1)} × "
            f"{_f(PAPER['workspace_cm'][2], 1)} cm, ~180° of bending",
            f"{_f(ext[0])} × {_f(ext[1])} × {_f(ext[2])} cm ({ws['points']:,} points, {ws['source']}, "
            f"build {ws['emulator_seed']})",
            f"no: the paper's own module allows at most {_f(2 * bound['side_mm'] / 10, 1)} cm across, "
            f"{_f(bound['longest_mm'] / 10, 1)} cm deep and {_f(bound['theta_rad'])} rad of bending (below)",
        ),
        (
            "Stiffness over V-B's configurations (Fig. 7, 8)",
            f"{_f(PAPER['stiffness_range'][0], 1)}–{_f(PAPER['stiffness_range'][1], 1)} N/cm",
            f"{_f(lo)}–{_f(hi)} N/cm (build {data.stiffness.get('emulator_seed')})",
            _range_verdict(lo, hi),
        ),
        (
            "Stiffness rises with pressure",
            "every configuration",
            f"{sum(tr['rising'])} of {len(tr['rising'])} (configuration, release, axis) series",
            "yes" if all(tr["rising"]) else "partly",
        ),
        (
            "Lower forces at 50° than at 30°",
            '"overall lower"',
            f"{sum(tr['lower_at_50'])} of {len(tr['lower_at_50'])} (configuration, axis) pairs, at every "
            "pressure",
            "yes" if all(tr["lower_at_50"]) else f"partly: not {', '.join(tr['exceptions'])}",
        ),
        (
            "Axial force variability, I / II / III at 30°",
            " / ".join(f"{v} %" for v in PAPER["variability_pct"][30].values()),
            " / ".join(f"{_f(var.get(30.0, {}).get(c), 0)} %" for c in CONFIGS),
            _variability_verdict(var, 30),
        ),
        (
            "… at 50°",
            " / ".join(f"{v} %" for v in PAPER["variability_pct"][50].values()),
            " / ".join(f"{_f(var.get(50.0, {}).get(c), 0)} %" for c in CONFIGS),
            _variability_verdict(var, 50),
        ),
        (
            "Memory stiffness (V-C; the tile coder's S range, V-E)",
            f"{_f(PAPER['memory_stiffness_range'][0], 1)}–{_f(PAPER['memory_stiffness_range'][1], 1)} N/cm",
            f"{_ms(mem_lo)} to {_ms(mem_hi)} N/cm (over {len(mem_lo)} build{'s' if len(mem_lo) > 1 else ''})",
            f"no: in the emulator the force at 1 cm is the chambers' p·A, so S spans {_f(float(np.mean(mem_hi)) / float(np.mean(mem_lo)), 1)}× "
            f"over the memory's {_f(levels[-1] / levels[0], 1)}× of summed pressure, and no scale of the module gives the paper's "
            f"{_f(PAPER['memory_stiffness_range'][1] / PAPER['memory_stiffness_range'][0], 1)}× (below); not calibrated",
        ),
        (
            "Main targets: both objectives met on the rig, repeats in the absorbing cell (V-F, Fig. 9c)",
            "all repeats",
            f"{_count([r['rig']['solved'] for r in main])} on the memory's own build; per build "
            f"{_ms(_per_build(data, lambda rs: _rate([r['rig']['solved'] for r in rs if r['variant'] == BOTH and r['group'] == 'main'])), 0)} %",
            "yes"
            if main and all(r["rig"]["solved"] for r in main)
            else _gap([r["rig"]["solved"] for r in main]),
        ),
        (
            f"{len(pairs) // len(data.evaluations)} further start/target pairs per build (V-E (ii): ten)",
            "consistent",
            f"{_count([r['rig']['solved'] for r in pairs])} on the own build",
            "yes"
            if pairs and all(r["rig"]["solved"] for r in pairs)
            else _gap([r["rig"]["solved"] for r in pairs]),
        ),
        (
            "Position only: within the position tolerance, stiffness anywhere (Fig. 9d)",
            "positions met, stiffness varies",
            f"{_count(pos_in)} within 1.5 mm; stiffness error {_ms(pos_stiff)} N/cm "
            f"({_count(pos_stiff_in)} within 0.2) against {_ms(both_stiff)} with both objectives",
            "yes"
            if pos and sum(pos_in) >= 0.9 * len(pos) and _mean(pos_stiff) > _mean(both_stiff)
            else "partly: see the evaluation below",
        ),
        (
            "Repeats find different solutions (Fig. 9c, its 2.8 N target)",
            "variance in the solution set",
            f"{_ms(distinct, 1)} distinct rig solutions (to 1 mm) per target and build, of "
            f"{max((sum(1 for r in main if r['name'] == n and r['memory_seed'] == s) for n in {r['name'] for r in main} for s in data.evaluations), default=0)} repeats",
            "yes" if distinct and max(distinct) > 1 else "no: every repeat ends on the same entry",
        ),
    ]
    return "## The paper's claims on the emulator\n\n" + _table(rows)


def _gap(flags: list[bool]) -> str:
    if not flags:
        return "not run"
    return f"no: {len(flags) - sum(flags)} of {len(flags)} missed (see the evaluation below)"


def _variability_verdict(var: dict[float, dict[str, float]], release: int) -> str:
    ours = var.get(float(release), {})
    paper = PAPER["variability_pct"][release]
    if not ours:
        return "not run"
    close = [abs(ours[c] - paper[c]) <= 0.25 * paper[c] for c in ours if c in paper]
    if all(close):
        return "yes: each within a quarter of the paper's"
    return (
        f"partly: {sum(close)} of {len(close)} within a quarter of the paper's; stiffness rises with pressure "
        "throughout, but the emulator's pressure stiffening is nearly the same at both releases, where the "
        "real module's grows as the tendons slacken"
    )


def _range_verdict(lo: float, hi: float) -> str:
    """Whether the emulator's V-B range is the paper's: both ends within a tenth of its top."""
    p_lo, p_hi = PAPER["stiffness_range"]
    tol = 0.1 * p_hi
    ok = abs(lo - p_lo) <= tol and abs(hi - p_hi) <= tol
    return f"{'yes' if ok else 'partly'}: the ends {_f(lo - p_lo, 2)} and {_f(hi - p_hi, 2)} N/cm off the paper's"


def _mean(values: Iterable[float | None]) -> float:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else math.nan


def _table(rows: Sequence[Sequence[str]]) -> str:
    head, *body = rows
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def _targets(data: PageData) -> str:
    both = data.runs(BOTH)
    own = [own_ok(r) for r in both]
    solved = [r["rig"]["solved"] for r in both]
    plans = [plan_ok(r) for r in both]
    other = [x["solved"] for x in other_results(both)]
    own_rate, other_rate = _rate(own), _rate(other)
    diff = build_differences(data)
    within = diff.get("target_within", [])
    why_own = (
        f"{sum(solved)} of {len(solved)} solved, {sum(plans)} of {len(plans)} plans within twice the "
        "shortest path"
    )
    why_other = _why_other(within)
    rows = [
        ("target (issue 15)", "measured", "met?"),
        (
            f"≥ {TARGETS['own']:.0%} of evaluation targets within 1.5 mm and 0.2 N/cm on the memory's own "
            "build, plans at most twice the shortest path",
            f"{_count(own)}; per build {_ms(_per_build(data, lambda rs: _rate([own_ok(r) for r in rs if r['variant'] == BOTH])), 0)} %",
            _verdict(own_rate, TARGETS["own"], why_own),
        ),
        (
            f"≥ {TARGETS['other']:.0%} on builds the memory was not measured on",
            f"{_count(other)}; per memory build {_ms(_per_build(data, lambda rs: _rate([x['solved'] for x in other_results([r for r in rs if r['variant'] == BOTH])])), 0)} %",
            _verdict(other_rate, TARGETS["other"], why_other),
        ),
    ]
    return (
        "## Targets\n\nThe evaluation targets are the position-and-stiffness runs: the four main targets "
        "with every learning seed and the ten further pairs, on each measured build. No limit, band or "
        "tolerance was changed to meet them.\n\n" + _table(rows)
    )


def _why_other(within: list[tuple[bool, bool]]) -> str:
    """Why policies miss on other builds: how often the target's actuation is itself within the
    tolerances there, and how often the policy solved it in each case."""
    if not within:
        return "no other build was run"
    inside = [solved for ok, solved in within if ok]
    outside = [solved for ok, solved in within if not ok]
    return (
        "a policy plays its plan to the target's actuation, and on another build that actuation puts the "
        f"tip and stiffness within 1.5 mm and 0.2 N/cm of the target in {_count([ok for ok, _ in within])} of "
        f"the (run, other build) pairs; there the policy solved {len(inside) and sum(inside)} of {len(inside)}, "
        f"elsewhere {len(outside) and sum(outside)} of {len(outside)}: the critics, which never saw that "
        "build's states and read the stiffness from the first build's map, seldom recover"
    )


def _verdict(rate: float | None, target: float, why: str) -> str:
    if rate is None:
        return "not run"
    if rate >= 100 * target:
        return f"**met** ({rate:.0f} %)"
    return f"**not met**, by {100 * target - rate:.0f} points: {why}"


def _what_was_run(data: PageData) -> str:
    builds = sorted(data.evaluations)
    ev = data.evaluations[builds[0]]
    st = ev["settings"]
    lc = st["learning"]
    others = ",".join(str(b) for b in sorted(data.memories))
    return f"""
## What was run

```
spinal identify soft memory --seed B --backend process --workers 2 --out out/soft/build-B   # V-C, B = {_list(sorted(data.memories))}
spinal identify soft stiffness --backend process --workers 2 --out out/soft/vb              # V-B (Fig. 7, 8)
spinal identify soft workspace --source plant --backend process --workers 2 --out out/soft/ws  # V-A (Fig. 6)
spinal evaluate soft --memory out/soft/build-B/memory.json --other-builds {others} \\
    --backend process --workers 2 --out out/soft/eval-B --record docs/data/soft/evaluation-B.json   # V-F
{COMMAND}                                                  # this page, docs/img/soft_*
```

`docs/data/soft/memory-B.json` is `out/soft/build-B/memory.json`; `stiffness.json` and `workspace.json`
are the two identify commands' files of that name. Each evaluation: the {st["targets"]} main targets with
{st["repeats"]} learning seeds each ({lc["seed"]}–{lc["seed"] + st["repeats"] - 1}), {st["pairs"]} further start/target pairs
(pair seed {st["pair_seed"]}), the position-only variant of the main targets, {lc["episodes"]} episodes of {lc["trials"]} trials per
learning run; every position-and-stiffness policy file runs on its own build, on the other builds and
without its plan. A single target: `spinal train sarsa --target=X,Y,Z --stiffness S --memory
docs/data/soft/memory-1.json --out out/soft/policy` writes a `tile_q` policy file, its training record
and learning curve; `--upload HOST:PORT --token-file F --activate` sends it to a running daemon.

"Through the daemon" means the episode API (`spinal.device_sim.episode.run_episode`): a policy file
loaded and verified as the daemon loads it, the limiter, one Sync Write and one Sync Read per 50 Hz tick
on the emulated RS-485 line, the emulated devices' control tables, and the physics. "On the plant"
means MuJoCo alone (`SoftArmPlant`), rest poses settled with the servo and valve lags skipped; it is
labelled wherever it is used.
"""


def _spread_rows(data: PageData) -> list[tuple[str, ...]]:
    ev = next(iter(data.evaluations.values()))
    spread = ev["spread"]
    builds: dict[str, Any] = {}
    for e in data.evaluations.values():
        builds.update(e["builds"])
    seeds = sorted(builds, key=int)
    geo = ModuleGeometry()
    bore_mm = 2.0 * 2.2  # the design's chamber bore (ModulePhysics.bore_radius_m)

    def each(key: str, fmt: Callable[[Any], str]) -> list[str]:
        return [fmt(builds[s][key]) for s in seeds]

    lists = lambda v: ", ".join(f"{x:+.2f}" for x in v)  # noqa: E731
    factors = lambda v: ", ".join(f"{x:.3f}" for x in v)  # noqa: E731
    rows = [
        ("tolerance (1 σ)", "what it moves", *(f"build {s}" for s in seeds)),
        (
            f"line length at 0°: {spread['tendon_length_sd_m'] * 1e3:.2f} mm",
            "T1-T3 rest length (the tilt of Fig. 6); mm",
            *each("tendon_length_offset_mm", lists),
        ),
        (
            f"chamber bore: {spread['bore_diameter_sd_m'] * 1e3:.2f} mm on {bore_mm:.1f} mm",
            "P1-P3 pushing area p·A; factor",
            *each("chamber_area_factor", factors),
        ),
        (
            f"elastomer modulus: {spread['elastomer_modulus_sd']:.0%}",
            "axial, bending and pressure stiffening; factor",
            *each("elastomer_factor", lambda v: f"{v:.3f}"),
        ),
        (
            f"line and winch stiffness: {spread['line_stiffness_sd']:.0%}",
            "T1-T3; factor",
            *each("line_stiffness_factor", factors),
        ),
        (
            f"ring holes: {spread['ring_position_sd_m'] * 1e3:.2f} mm in x and y",
            f"the lines' path through {geo.segments + 1} discs; r.m.s. mm",
            *each("ring_offset_rms_mm", lambda v: f"{v:.3f}"),
        ),
        (
            f"sponge on the probe's plate: μ {spread['plate_friction_sd']:.0%}",
            "the probe's grip; factor",
            *each("plate_friction_factor", lambda v: f"{v:.3f}"),
        ),
    ]
    return rows


def _differences(data: PageData) -> str:
    b = geometry_bound()
    ws = data.workspace
    fits = {s: memory_fit(m) for s, m in data.memories.items()}
    first = min(data.memories)
    fit = fits[first]
    p_lo, p_hi = PAPER["memory_stiffness_range"]
    bar_ratio = fit[0]["bar_hi"] / fit[0]["bar_lo"]
    slopes = [f["slope"] for fs in fits.values() for f in fs]
    offsets = [f["offset"] for fs in fits.values() for f in fs]
    r2 = [f["r2"] for fs in fits.values() for f in fs]
    ratios = [m.flat_stiffness().max() / m.flat_stiffness().min() for m in data.memories.values()]
    scale = p_hi / max(float(m.flat_stiffness().max()) for m in data.memories.values())
    iii = [
        v
        for k, by in data.stiffness["stiffness_n_per_cm"].items()
        if k.startswith("III axial")
        for v in by.values()
    ]
    iii_top = max(iii) if iii else math.nan
    x = data.memories[first].state()
    lo, hi = x.min(axis=0), x.max(axis=0)
    diff = build_differences(data)
    builds_text = (
        f"Between any two of the measured builds, at the same actuation, the memory's tips lie "
        f"{_f(diff['tip_median'])} mm apart (median; at most {_f(diff['tip_max'])} mm; "
        f"{diff['tip_over']:.0%} of entries more than 1.5 mm) and their stiffnesses "
        f"{_f(diff['stiff_median'], 3)} N/cm (median; at most {_f(diff['stiff_max'])}; "
        f"{diff['stiff_over']:.0%} more than 0.2 N/cm)."
        if diff
        else "Only one build was measured."
    )
    return f"""
## Where the emulator differs from the paper, and why

- **Workspace size.** The paper reports 29 × 27.6 × 20 cm. Its own numbers cannot reach that: the
  module is {_f(b["length_mm"], 0)} mm long and 90° of winch releases {_f(b["release_mm"] / 10, 1)} cm of tendon (10° ≈ 0.3 cm), so no
  configuration is longer than {_f(b["longest_mm"] / 10, 1)} cm; a constant-curvature arc of at most {_f(b["longest_mm"] / 10, 1)} cm reaches at most
  {_f(b["cc_side_factor"], 3)} × {_f(b["longest_mm"] / 10, 1)} = {_f(b["cc_side_mm"] / 10, 1)} cm sideways (at a {_f(b["cc_best_deg"], 0)}° bend) and never 20 cm deep. The tendons
  limit the bend further. Three lines 120° apart on the 30 mm circle, bent by θ towards a direction ψ,
  differ in length by 30 mm · θ · (the spread of cos(ψ − αᵢ) over the lines), which is 1.5 when ψ
  points at a line and √3 when it points between two; no two lines differ by more than the
  {_f(b["release_mm"] / 10, 1)} cm of release, so the smallest spread bounds the bend: θ ≤ {_f(b["release_mm"], 0)} / (30 · 1.5) = {_f(b["theta_rad"])} rad
  ({_f(b["theta_deg"], 0)}°), not the paper's ~180° (nor {_f(b["theta_wrong_rad"])} rad, which the largest spread gives). At that bend two
  lines are out by the whole release and one is wound, so the centre line is {_f(b["arc_mm"], 0)} mm long and its tip
  lies at most {_f(b["arc_mm"], 0)} · (1 − cos {_f(b["theta_rad"])}) / {_f(b["theta_rad"])} = {_f(b["side_mm"] / 10, 2)} cm off the axis: {_f(2 * b["side_mm"] / 10, 1)} cm across. Our
  module, which bends with constant curvature and releases exactly what the paper says, reaches
  {_f(ws["extent_cm"][0], 1)} × {_f(ws["extent_cm"][1], 1)} × {_f(ws["extent_cm"][2], 1)} cm (Fig. 6 below), its tip at most {_f(ws["max_offset_mm"] / 10, 2)} cm from the axis: the order that
  geometry allows.
- **The grid.** V-A gives servos 0–90° in 15° steps (7 values) and pressures 0.9–1.7 bar in 0.2 bar steps
  (5 values), which make 7³·5³ = 42,875 points, yet reports 46,656 = 6⁶. We keep the count: 6 evenly
  spaced values per actuator over 0–90° and 0.9–1.7 bar.
- **Stiffness in the memory: not calibrated, and why.** The paper's tile coder spans S =
  {_f(p_lo, 1)}–{_f(p_hi, 1)} N/cm. Our memories (the V-C protocol: the released servo at 50° and all three chambers at
  0.9–1.7 bar) span {_ms([m.flat_stiffness().min() for m in data.memories.values()])} to
  {_ms([m.flat_stiffness().max() for m in data.memories.values()])} N/cm over {len(data.memories)} builds, about twice the paper's. In the emulator the
  probe's force at 1 cm is, once the lines go slack under the push, the chambers' pressure force: in
  each configuration S = a + b · (P1 + P2 + P3) fits the memory with R² {_f(min(r2))}–{_f(max(r2))}, b = {_f(min(slopes))}–{_f(max(slopes))} N/cm per bar and a =
  {_f(min(offsets))}–{_f(max(offsets))} N/cm. The summed pressure only varies {_f(bar_ratio)}-fold ({_f(fit[0]["bar_lo"], 1)} to {_f(fit[0]["bar_hi"], 1)} bar), so S varies
  {_ms(ratios)}-fold, where the paper's range, if its memory fills it, is {_f(p_hi / p_lo, 1)}-fold. Scaling the chambers' area to put the memory's top at
  {_f(p_hi, 1)} N/cm (× {_f(scale)}) would scale V-B's by about as much: its configuration III inflates all three
  chambers as the memory does and reaches {_f(iii_top)} N/cm here against the paper's overall top of {_f(PAPER["stiffness_range"][1], 1)}; and no scale gives a {_f(p_hi / p_lo, 1)}-fold range: the real
  module's stiffness must depend on something our model does not have (perhaps the tendons' slack, or
  the bent module buckling under the push), and the paper does not give Fig. 7's values to fit it to. So the
  module keeps its V-B calibration, and the tile coder's ranges of R, φ, θ and S and the stiffness
  targets are taken from each memory (each range widened by 5% a side), keeping the paper's tile counts
  (10, 10, 20, 35), its 4 offset tilings and all its learning parameters.
- **The tracker's origin.** The paper's R = 0.36–0.46 m says its Aurora field generator sat about 0.4 m
  from the module. Our tracker reads in the module frame (origin at the base, z towards the tip), so the
  state uses a fixed, documented offset (`TRACKER_ORIGIN_MM = (−205, −205, −140)` mm in
  `tools/identify/soft_memory.py`) that puts the straight module's tip at R = 0.41 m, φ = 45°, θ = 45°.
  Build {first}'s memory then spans R = {_f(lo[0], 4)}–{_f(hi[0], 4)} m, φ = {_f(lo[1], 1)}–{_f(hi[1], 1)}°, θ = {_f(lo[2], 1)}–{_f(hi[2], 1)}°: inside the paper's ranges.
- **Fig. 7's shape.** The emulator's axial curves rise steeply over the first few millimetres (the
  sponge between the plate and the taut module) and then follow a softer, nearly straight slope, where
  the paper's curves are smooth; the stiffness the protocol reads (force at 1 cm over 1 cm) keeps the
  paper's trends (below).
- **Builds, repeats and seeds.** The paper repeats each stiffness reading three times and each learning
  experiment five times, on one module. The emulator is deterministic for a seed, so a repeated reading
  is the same curve and is not run; the repeats of a learning experiment are learning seeds, each
  learned afresh. An emulator seed is one build of the module: the design's constants moved by
  manufacturing tolerances (ours, the paper gives none but the tilt of Fig. 6; `BuildSpread` in
  `device_sim/rigs/soft_arm/model.py`), each drawn from the seed:

{_table(_spread_rows(data))}

  {builds_text} The lines' friction in their rings is not modelled: MuJoCo's tendon friction also
  holds a slack line, so it would add to the probe's force once the lines slacken under the push.
"""


def _readings(data: PageData) -> str:
    lc = next(iter(data.evaluations.values()))["settings"]["learning"]
    eps = [r["literal"]["final_epsilon"] for r in data.runs(BOTH) if "literal" in r]
    eps_literal = f"{np.median(eps):.0e}" if eps else "–"
    return f"""
## Readings of the paper's method (ours where it is silent)

- **Trials** are the steps of an episode: {lc["episodes"]} episodes of at most {lc["trials"]} joint actions, an episode ending
  early in an absorbing state.
- **Reward values.** V-D: 5 regions per objective, "from −10e3 exponentially reduced by a power of 10
  until the absorbing states"; IV-D: −1 between the first and second hypersphere. Together: 0
  (absorbing), −1, −10, −100, −10³. Region edges are ours, doubling outwards ({", ".join(f"{v:g}" for v in lc["position_edges_mm"])} mm and
  {", ".join(f"{v:g}" for v in lc["stiffness_edges_n_per_cm"])} N/cm). The paper gives no cell values for the 5 × 5 matrix; ours is the sum of the two
  objectives' values, absorbing only in the (0, 0) cell (both objectives met); the position-only variant
  is the same matrix with the whole first row absorbing.
- **The tendon agent** sets T2 to 50° (configuration I: T2 and T3 released) or 0° (configuration II: T3
  released); T1 stays at 0° and T3 at 50°, so "two servomotor values always remain constant while the
  third shifts between 0° and 50°" (V-E).
- **Intermediate goals (IV-D).** Whenever a joint action lands in a region of higher value than any met
  before, the joint actions that led there (loops cut out, since the memory is deterministic) are taken
  first in every later episode; among equal values a shorter way replaces a longer one (ours). On the
  plan each actor is ε-greedy about the plan's action ("each actor follows the ε-greedy policy"), so an
  episode can still leave the plan and find a shorter way. The exported joint policy is this plan
  followed by the greedy critics, as the paper's "temporally ordered policies".
- **ε is "reduced by half every time the goal is reached"**: read by us as the goal reached by the
  learned joint policy. After an episode that reached the goal, the greedy critics alone are rolled out
  on the memory from the start; ε halves when they reach the goal in no more joint actions than the
  plan, whose way they then become. Read word for word (halve at every episode that reached the goal,
  the plan replayed exactly), ε falls to {eps_literal} (median) within the run: each episode replays the
  plan to the goal, nothing explores, the first long plan stays and the critics seldom learn the way
  (the "literal" columns below, learned on the same memories).
- **Shortest path.** The fewest joint actions from the start to an absorbing entry on the memory,
  breadth-first over its 250 entries and 54 joint actions: every chamber moves one level per action,
  all at once, so it is the largest number of levels any chamber must climb.
- **Step size.** α = {lc["alpha"]:g} per weight: the 4 active tiles each move by α·δ·e.
- **The stiffness state on the rig.** No sensor measures stiffness while the arm moves (the probe pushes
  the tip), so the executor reads S from the memory's stiffness map at its own set points, as in the
  synthetic roll-outs it learned on; R, φ, θ come from the rig's tracker (`tip.x_mm`, `tip.y_mm`,
  `tip.z_mm`) every decision. On another build the map is the first build's, not the module's.
- **On the rig** the executor commands the start configuration, waits {lc["settle_ticks"] / 50:g} s, then decides every
  {lc["decision_ticks"]} ticks ({50 / lc["decision_ticks"]:g} Hz, the paper's sampling rate: the module must settle between moves, as the memory's
  transitions assume), holds once absorbing (its tracker reading within 1.5 mm of the target and the
  map's stiffness within 0.2 N/cm) or after {lc["trials"]} decisions; 0.5 s after the last possible decision the rig's
  probe pushes 1 cm and the stiffness actually reached is measured. A run is solved when that tip and
  that stiffness are within 1.5 mm and 0.2 N/cm of the target.
- **The critics alone** are the same policy file with its plan left out: the greedy critics decide from
  the first decision.
"""


def _workspace(data: PageData) -> str:
    ws = data.workspace
    st = ws["settings"]
    return f"""
## Workspace (V-A, Fig. 6)

The whole {ws["points"]:,}-point grid walked **on the {ws["source"]}** (build {ws["emulator_seed"]}; MuJoCo alone, in snake order, so
consecutive points differ by one step of one actuator, each point settled to rest from the previous
one, cut into {st["stretches"]} stretches run on the {ws["backend"]} backend with {ws["workers"]} workers): {_f(ws["wall_s"], 0)} s wall, {_f(ws["cpu_s"], 0)} s of CPU
(under the shared machine's load). `--source daemon` walks the same grid through the daemon and the wire
in lockstep, each point held {_f(st["hold_s"], 1)} s; its timing on the quiet machine is in `bench/RESULTS.md`.

| | x | y | z |
|---|---|---|---|
| extent, emulator ({ws["points"]:,} points) | {_f(ws["extent_cm"][0])} cm | {_f(ws["extent_cm"][1])} cm | {_f(ws["extent_cm"][2])} cm |
| range, emulator (mm, module frame) | {_f(ws["min_mm"][0])} to {_f(ws["max_mm"][0])} | {_f(ws["min_mm"][1])} to {_f(ws["max_mm"][1])} | {_f(ws["min_mm"][2])} to {_f(ws["max_mm"][2])} |
| start tip (winches 0°, chambers 0.9 bar; mm) | {_f(ws["start_tip_mm"][0])} | {_f(ws["start_tip_mm"][1])} | {_f(ws["start_tip_mm"][2])} |
| extent, paper (V-A) | {_f(PAPER["workspace_cm"][0], 1)} cm | {_f(PAPER["workspace_cm"][1], 1)} cm | {_f(PAPER["workspace_cm"][2], 1)} cm |

The cloud is smaller than the paper's by the factors the geometry above says it must be: the tip moves
at most {_f(ws["max_offset_mm"] / 10, 2)} cm from the axis, within the {_f(geometry_bound()["side_mm"] / 10, 2)} cm bound.

![Fig. 6 layout: workspace on the plant](img/soft_fig6_workspace.png)

Layout of the paper's Fig. 6: (a) isometric view with the stiffness map (build {min(data.memories)}'s memory, 250 entries
coloured by axial stiffness), (b) XY, (c) YZ, (d) XZ; the start (all winches at 0°, chambers at 0.9 bar)
in red; every {ws["cloud_every"]}th point of the walk is drawn. The paper's "minor tilt … due to a small variation of
the tension in the tendons" is in the emulator too: each build's lines differ in length at 0° (above).
"""


def _stiffness(data: PageData) -> str:
    st = data.stiffness
    table = st["stiffness_n_per_cm"]
    var = st["axial_force_variability"]
    rows = [("configuration, release", "0.9 bar", "1.1", "1.3", "1.5", "1.7 bar", "increase (emulator)",
             "increase (paper, V-B)")]  # fmt: skip
    lateral = []
    for key, by in table.items():
        config, axis, release = key.split()
        bars = sorted(by)
        if axis == "axial":
            v = var[key]
            paper = "–" if v["paper_pct"] is None else f"{v['paper_pct']}%"
            rows.append((f"{config}, {release.removesuffix('deg')}°", *(_f(by.get(b)) for b in
                         ("0.9", "1.1", "1.3", "1.5", "1.7")), f"{v['emulator_pct']:.0f}%", paper))  # fmt: skip
        else:
            lateral.append(f"{_f(by[bars[0]])}–{_f(by[bars[-1]])} ({config}, {release.removesuffix('deg')}°)")
    lo, hi = st["range_n_per_cm"]
    tr = _trends(data)
    return f"""
## Stiffness (V-B, Fig. 7 and 8)

`spinal identify soft stiffness` on the plant of build {st.get("emulator_seed")} (a force–displacement curve needs the probe at
the physics rate, finer than the daemon's 50 Hz rows; the memory below shows the daemon's probe
agrees with the plant's): {len(st["curves"])} curves, I and II pushed 2 cm, III 1 cm (the paper stops there for
buckling).

Axial stiffness (force at 1 cm / 1 cm, N/cm):

{_table(rows)}

Lateral, from the lowest to the highest pressure: {"; ".join(lateral) if lateral else "not run"} N/cm.
Overall {_f(lo)}–{_f(hi)} N/cm against the paper's {_f(PAPER["stiffness_range"][0], 1)}–{_f(PAPER["stiffness_range"][1], 1)}.

Stiffness rises with pressure in {sum(tr["rising"])} of {len(tr["rising"])} series and is lower at 50° than at 30° in
{sum(tr["lower_at_50"])} of {len(tr["lower_at_50"])} (configuration, axis) pairs at every pressure (the paper: "the actual force values are
overall lower"). The relative increase with pressure is nearly the same at both releases here, where
the paper's roughly doubles at 50°: the emulator's pressure stiffening does not grow as the tendons
slacken.

![Fig. 7 layout: axial force-displacement](img/soft_fig7_axial.png)
![Fig. 8 layout: lateral stiffness](img/soft_fig8_lateral.png)
"""


def _config_box(memory: Memory, c: int) -> str:
    tip = memory.tip_mm[c].reshape(-1, 3)
    ext = tip.max(axis=0) - tip.min(axis=0)
    return " × ".join(_f(v, 1) for v in ext)


def _memory(data: PageData) -> str:
    rows = [("build", "I: entries within (mm)", "II: within (mm)", "I and II apart (mm)", "S, I (N/cm)",
             "S, II (N/cm)", "daemon − plant, tip (mm, median / max)", "daemon − plant, S (N/cm, median / max)")]  # fmt: skip
    for seed, m in sorted(data.memories.items()):
        centres = [m.tip_mm[c].reshape(-1, 3).mean(axis=0) for c in range(len(m.configs))]
        s = [m.stiffness_n_per_cm[c] for c in range(len(m.configs))]
        chk = data.checks.get(seed)
        rows.append((
            str(seed), _config_box(m, 0), _config_box(m, 1), _f(float(np.linalg.norm(centres[0] - centres[1])), 1),
            f"{_f(s[0].min())}–{_f(s[0].max())}", f"{_f(s[1].min())}–{_f(s[1].max())}",
            "–" if chk is None else f"{_f(chk['tip_mm']['median'])} / {_f(chk['tip_mm']['max'])}",
            "–" if chk is None else f"{_f(chk['stiffness_n_per_cm']['median'], 3)} / {_f(chk['stiffness_n_per_cm']['max'])}",
        ))  # fmt: skip
    return f"""
## The memory (V-C)

`spinal identify soft memory --seed B`: 250 episodes through the daemon per build, each holding one
actuation for 2.5 s, then the rig's probe pushes 1 cm; the tracker's reading just before the push and
the force at 1 cm over 1 cm come from the rig's task metrics. Each memory is checked against the same
entries on the plant of its build (rest poses, lags skipped, the plant's own probe): the difference is
the tracker's 0.05 mm noise and 0.01 mm counts, and the path the lags take.

{_table(rows)}

The entries are plotted as the stiffness map in Fig. 6(a) and Fig. 9(a).
"""


def _groups(runs: list[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Main targets one by one, the further pairs together."""
    names = sorted({r["name"] for r in runs if r["group"] == "main"})
    out = [(n, [r for r in runs if r["name"] == n and r["group"] == "main"]) for n in names]
    pairs = [r for r in runs if r["group"] == "pair"]
    if pairs:
        out.append((f"S1–S{max(int(r['name'][1:]) for r in pairs)}", pairs))
    return out


def _learning(data: PageData) -> str:
    ev = next(iter(data.evaluations.values()))
    lc = ev["settings"]["learning"]
    both = data.runs(BOTH)
    rows = [("target", "runs", "shortest path", "plan, ours", "≤ 2×", "plan, literal", "≤ 2×, literal",
             "critics alone reach it on the memory: ours / literal", "critics alone on the rig (own build)",
             "first goal episode", "episodes that reached it")]  # fmt: skip
    for name, runs in _groups(both):
        lit = [r for r in runs if "literal" in r]
        alone = [r["critics_alone_rig"]["solved"] for r in runs if "critics_alone_rig" in r]
        rows.append((
            name, str(len(runs)), _ms([r["learning"]["shortest_path"] for r in runs], 1),
            _ms([r["learning"]["plan_length"] for r in runs], 1), f"{sum(plan_ok(r) for r in runs)}",
            _ms([r["literal"]["plan_length"] for r in lit], 1), f"{sum(plan_ok(r, 'literal') for r in lit)}",
            f"{sum(r['learning']['critics_alone_on_memory_solved'] for r in runs)} / "
            f"{sum(r['literal']['critics_alone_on_memory_solved'] for r in lit)}",
            f"{sum(alone)} of {len(alone)}", _ms([r["learning"]["first_goal_episode"] for r in runs], 1),
            _ms([r["learning"]["goal_reached_episodes"] for r in runs], 0),
        ))  # fmt: skip
    lit = [r for r in both if "literal" in r]
    ratio = [
        r["learning"]["plan_length"] / r["learning"]["shortest_path"]
        for r in both
        if r["learning"]["shortest_path"]
    ]
    ratio_lit = [
        r["literal"]["plan_length"] / r["literal"]["shortest_path"]
        for r in lit
        if r["literal"]["shortest_path"]
    ]
    alone = [r["critics_alone_rig"]["solved"] for r in both if "critics_alone_rig" in r]
    eps_lit = [r["literal"]["final_epsilon"] for r in lit]
    noisy = [r["learning"]["critics_alone_noisy"] for r in both if "critics_alone_noisy" in r["learning"]]
    noise_mm = noisy[0]["noise_mm"] if noisy else math.nan
    noisy_solved, noisy_total = sum(n["solved"] for n in noisy), sum(n["rollouts"] for n in noisy)
    cpu = [r["learning"]["cpu_s"] for r in data.runs()]
    return f"""
## Learning (IV, V-E)

Hyperparameters (the `SarsaConfig` dataclass, written verbatim into every policy file's provenance and
into each record): {lc["episodes"]} episodes × {lc["trials"]} trials, α = {lc["alpha"]:g}, λ = {lc["trace_decay"]:g} (accumulating traces), γ = {lc["gamma"]:g}, ε = {lc["epsilon"]:g}
halved as read above, weights initialised at {lc["initial_weight"]:g} (optimistic: every return is ≤ 0), {lc["tilings"]} tilings of
{" × ".join(str(t) for t in lc["tiles"])} tiles ({int(np.prod(lc["tiles"])) * lc["tilings"]:,} tiles) with asymmetric offsets (1, 3, 5, 7)/4 of a tile, hashed by
Fibonacci hashing with linear probing into a {2 ** lc["table_bits"]:,}-slot index table saved with the weights. Four
critics, vectorised: one (agent, slot, action) weight array and one trace array.

Per position-and-stiffness target, over every learning seed and build (plan lengths in joint actions;
"literal" is the paper's schedule read word for word, learned on the same memory from the same seed):

{_table(rows)}

Over all {len(both)} runs the plans are {_ms(ratio)} times the shortest path ({_count([r <= 2 for r in ratio])} at most
twice); with the literal schedule {_ms(ratio_lit)} times ({_count([r <= 2 for r in ratio_lit])}), its ε ending at
a median of {f"{np.median(eps_lit):.0e}" if eps_lit else "–"}. What the critics learn on their own: greedy Q from the start without the plan reaches
the goal on the memory in {_count([r["learning"]["critics_alone_on_memory_solved"] for r in both])} runs (literal schedule:
{_count([r["literal"]["critics_alone_on_memory_solved"] for r in lit])}), and on the rig of the memory's own build in {_count(alone)}. On the rig
the critics see the tracker's reading, not the memory's: with the tracker's {_f(noise_mm, 2)} mm of noise added to
the memory's tips, the critics alone reach the goal in {noisy_solved} of {noisy_total} roll-outs on the memory
({_pct(noisy_solved, noisy_total)}), as the noise moves the state across tile edges the memory's entries do not cross and
independent critics can then pick a joint action none of them learned together; the plan does not
depend on that.
Learning took {_ms(cpu, 2)} s of CPU per run (the whole {lc["episodes"]} × {lc["trials"]} schedule).

![Fig. 9b: accumulated reward](img/soft_fig9b_returns.png)
![Plans against the shortest path](img/soft_plans.png)
"""


def _evaluation(data: PageData) -> str:
    both, pos = data.runs(BOTH), data.runs(POSITION)
    rows = [("target", "config", "target S (N/cm)", "variant", "runs", "solved, own build", "reach error (mm)",
             "stiffness error (N/cm)", "rig time to solution (s)", "solved, other builds",
             "reach / stiffness error, other builds")]  # fmt: skip
    for variant, runs_of in ((BOTH, both), (POSITION, pos)):
        for name, runs in _groups(runs_of):
            rig = [r["rig"] for r in runs]
            other = other_results(runs)
            rows.append((
                name, "/".join(sorted({r["config"] for r in runs})), _ms([r["target_stiffness_n_per_cm"] for r in runs]),
                variant, str(len(runs)), _count([x["solved"] for x in rig]),
                _ms([x["reach_error_mm"] for x in rig]), _ms([x["stiffness_error_n_per_cm"] for x in rig], 3),
                _ms([x["time_to_solution_s"] for x in rig], 1),
                _count([x["solved"] for x in other]) if other else "–",
                f"{_ms([x['reach_error_mm'] for x in other])} / {_ms([x['stiffness_error_n_per_cm'] for x in other], 3)}"
                if other else "–",
            ))  # fmt: skip
    rig = [r["rig"] for r in both]
    other = other_results(both)
    missed = [x for x in other if not x["solved"]]
    pos_rig = [r["rig"] for r in pos]
    diff = build_differences(data)
    within = diff.get("target_within", [])
    first = min(data.memories)
    memory_minutes = data.memories[first].size * (soft_memory.SETTLE_S + soft_memory.PUSH_S) / 60.0
    return f"""
## Evaluation on the rig (V-F, Fig. 9)

Four main targets per memory (the entries at the 25th and 75th percentile of each bending
configuration's stiffness; the paper's "two different stiffness values in each configuration"), each
learned from the paper's start (configuration I, every chamber at 0.9 bar) with every learning seed;
the further start/target pairs drawn from the memory; and the main targets again with the
position-only matrix. Every policy file runs on the emulated rig through the daemon (lockstep), then
the probe measures the stiffness. Errors are mean ± s.d. over the runs: the reaching error is the
tracker's tip just before the probe's push against the target, the stiffness error the probe's reading
against the target; "solved" is both within 1.5 mm and 0.2 N/cm (position only: within 1.5 mm). The
rig's time to a solution runs from the executor's first decision on the settled start to the decision
at which it found the state absorbing (decisions are 0.5 s apart).

{_table(rows)}

**On the memory's own build** {_count([x["solved"] for x in rig])} position-and-stiffness runs are solved: reaching error
{_ms([x["reach_error_mm"] for x in rig])} mm, stiffness error {_ms([x["stiffness_error_n_per_cm"] for x in rig], 3)} N/cm, {_ms([x["time_to_solution_s"] for x in rig], 1)} s from the start.
The position-only variant reaches the position in {_count([x["position_reached"] for x in pos_rig])} runs, its stiffness off by
{_ms([x["stiffness_error_n_per_cm"] for x in pos_rig], 2)} N/cm ({_count([x["stiffness_reached"] for x in pos_rig])} within 0.2): the contrast of the paper's Fig. 9c/d ("the
solutions found lie within the required positional accuracy, but vary across the stiffness range").

**On builds the memory was not measured on** the same policy files solve {_count([x["solved"] for x in other])}: of the
{len(missed)} misses, {sum(not x["position_reached"] for x in missed)} miss the position and {sum(not x["stiffness_reached"] for x in missed)} the stiffness. The plan ends on the
target's actuation, and at that actuation the other build is itself within 1.5 mm and 0.2 N/cm of the
target in {_count([ok for ok, _ in within])} of these (run, build) pairs, of which the policies solved
{sum(solved for ok, solved in within if ok)}; in the others the executor's critics take over on states they never visited, with the
stiffness read from the first build's map, and solved {sum(solved for ok, solved in within if not ok)} of {sum(not ok for ok, _ in within)}. The paper ran one module; a lab's second module needs its own memory ({_f(memory_minutes, 0)} minutes of rig
time: {data.memories[first].size} entries of {_f(soft_memory.SETTLE_S + soft_memory.PUSH_S, 1)} s) or a policy that measures more than it does.

![Fig. 9a: stiffness map, targets and rig solutions](img/soft_fig9a_stiffness_map.png)
![Fig. 9c: solutions on the reward matrix](img/soft_fig9c_reward_matrix.png)
![Fig. 9d: position only against both objectives](img/soft_fig9d_position_only.png)
![Own build, other builds, critics alone](img/soft_builds.png)

Next to the paper's Fig. 9: (a) the paper highlights its two stiffness targets per configuration on the
stiffness map in magenta and cyan, as here (build {first}), with the rig's solutions (x) on its own build;
(b) the accumulated reward, mean per target and its range over seeds and builds shaded; (c) the
paper's markers of repeated trials cluster in the matrix's absorbing cell, as ours do on the own build;
(d) the position-only solutions keep the position and scatter in stiffness, in the paper and here. The
last figure puts the same position-and-stiffness runs on their own build, on the other builds, and
with the critics alone.
"""


def _timing(data: PageData) -> str:
    rows = [("evaluation (memory build)", "runs", "rig episodes", "wall (s)", "CPU, all workers (s)",
             "load average (start, end)")]  # fmt: skip
    for seed, ev in sorted(data.evaluations.items()):
        runs = ev["runs"]
        episodes = sum(1 + ("critics_alone_rig" in r) + len(r.get("other_builds", {})) for r in runs)
        rows.append((str(seed), str(len(runs)), str(episodes), _f(ev["wall_s"], 0), _f(ev["cpu_s"], 0),
                     ", ".join(_f(v, 1) for v in ev["load_average"])))  # fmt: skip
    wall = [r["learning"]["wall_s"] for r in data.runs()]
    return f"""
## Timing

Measured on the project's shared 2-core machine while other sessions ran (load averages as given), so
wall times are inflated several-fold; CPU times are the figures to compare. One learning schedule took
{_ms(wall, 2)} s wall (at most {_f(max(wall), 2)} s; issue 11's target: 30 s). The identification and lookup benchmarks
(`bench/soft_identify.py`, `bench/sarsa_schedule.py`, `bench/sarsa_lookups.py`) are run and reported on
the quiet machine in `bench/RESULTS.md`.

{_table(rows)}
"""
