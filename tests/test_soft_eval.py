"""The evaluation protocol of seed 002 V-F (which targets, which starts, how runs are scored) and the
`spinal train sarsa` / `spinal evaluate soft` commands on tiny settings."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import TOKEN, live_config, start_live
from soft_lockstep_util import SOFT_CONFIG
from test_sarsa import MEMORY, START, synthetic_memory

from spinal.policies.bundle import read_bundle
from spinal.tools.cli import main
from spinal.tools.evaluate import soft as evaluation
from spinal.tools.evaluate import soft_page
from spinal.tools.train import sarsa

ROOT = Path(__file__).resolve().parents[1]
DATA, PAGE = ROOT / "docs" / "data" / "soft", ROOT / "docs" / "results-soft.md"


def test_the_papers_start_and_targets() -> None:
    assert evaluation.start_entry(MEMORY) == START
    assert MEMORY.actuation(START)[0].tolist() == [0.0, 50.0, 50.0]  # configuration I ...
    assert MEMORY.actuation(START)[1].tolist() == [0.9, 0.9, 0.9]  # ... at the lowest pressures
    targets = evaluation.target_entries(MEMORY)
    assert [c for c, _ in targets] == ["I", "I", "II", "II"]
    for k, (config, entry) in enumerate(targets):
        c = MEMORY.configs.index(config)
        assert MEMORY.entry(entry)[0] == c
        stiff = np.sort(MEMORY.stiffness_n_per_cm[c].reshape(-1))
        q = 0.25 if k % 2 == 0 else 0.75
        assert MEMORY.flat_stiffness()[entry] == stiff[round(q * 124)]


def test_cases_are_the_protocol() -> None:
    settings = evaluation.EvalSettings()
    cases = evaluation.cases(MEMORY, settings)
    main_both = [c for c in cases if c.group == evaluation.MAIN and c.variant == evaluation.BOTH]
    assert len(main_both) == 4 * 5 and len({c.learning.seed for c in main_both}) == 5
    position = [c for c in cases if c.variant == evaluation.POSITION]
    assert len(position) == 20 and all(c.learning.position_only for c in position)
    pairs = [c for c in cases if c.group == evaluation.PAIR]
    assert len(pairs) == 10 and len({(c.start, c.target) for c in pairs}) == 10
    for c in pairs:
        task = sarsa.make_task(MEMORY, c.start, evaluation._target(MEMORY, c.target), c.learning)
        assert not task.absorbing[c.start]
    assert evaluation.cases(MEMORY, settings) == cases  # seeded


def test_table_means_by_target_and_variant() -> None:
    def result(name: str, variant: str, err: float, solved: bool) -> dict:
        rig = {"reach_error_mm": err, "stiffness_error_n_per_cm": err / 10, "solved": solved,
               "time_to_solution_s": 2.0 if solved else None}  # fmt: skip
        return {
            "case": {"name": name, "variant": variant, "config": "I"},
            "target": {"stiffness_n_per_cm": 5.0},
            "rig": rig,
            "learning": {"wall_s": 1.0, "first_goal_episode": 3, "plan_length": 4, "shortest_path": 3},
        }

    rows = evaluation.table(
        [result("T1", "a", 1.0, True), result("T1", "a", 2.0, False), result("S1", "a", 0.5, True)]
    )
    assert [(r["target"], r["runs"], r["solved"]) for r in rows] == [("T1", 2, 1), ("S1", 1, 1)]
    assert rows[0]["reach_error_mm"] == 1.5 and rows[0]["rig_time_to_solution_s"] == 2.0


def test_cli_train_sarsa_writes_a_policy_file_and_uploads_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The real daemon drives the emulated soft arm in real time, takes the file over its control channel,
    verifies it against the rig (kind, names, units, rate) and swaps it in."""
    memory = synthetic_memory()
    memory.save(tmp_path / "memory.json")
    target = memory.flat_tip()[237]
    token = tmp_path / "token"
    token.write_text(TOKEN + "\n")
    running = start_live(live_config(tmp_path, "soft-train-upload", config_path=SOFT_CONFIG), tmp_path)
    try:
        code = main(
            ["train", "sarsa", "--target=" + ",".join(f"{v:.4f}" for v in target), "--stiffness",
             f"{memory.flat_stiffness()[237]:.4f}", "--memory", str(tmp_path / "memory.json"),
             "--episodes", "30", "--seed", "2", "--out", str(tmp_path), "--name", "t237",
             "--upload", running.address, "--token-file", str(token), "--activate", "--quiet"]
        )  # fmt: skip
        active = running.rig.active.loaded.bundle.manifest
    finally:
        running.stop()
    assert code == 0
    out = capsys.readouterr().out
    policy = tmp_path / "t237.spol"
    assert f"wrote {policy}" in out and "reaches the target" in out
    reply = json.loads(out.splitlines()[-1].split(": ", 1)[1])
    assert reply["activated"] and reply["sha256"] == hashlib.sha256(policy.read_bytes()).hexdigest()
    bundle = read_bundle(policy)
    assert active == bundle.manifest
    assert (
        bundle.manifest.kind == "tile_q" and bundle.manifest.provenance["hyperparameters"]["episodes"] == 30
    )
    doc = json.loads((tmp_path / "t237.training.json").read_text())
    assert len(doc["returns"]) == 30 and doc["greedy_on_memory"]["solved"]
    assert (tmp_path / "t237.returns.png").stat().st_size > 0


def test_cli_train_sarsa_refuses_a_target_off_the_memory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    synthetic_memory().save(tmp_path / "memory.json")
    memory = str(tmp_path / "memory.json")
    code = main(["train", "sarsa", "--target", "0,0,100", "--stiffness", "5", "--memory", memory,
                 "--out", str(tmp_path)])  # fmt: skip
    assert code == 2
    assert "no memory entry lies within 1.5 mm and 0.2 N/cm" in capsys.readouterr().err


def test_the_page_end_to_end_in_its_quick_form(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The whole pipeline at tiny settings: the memory measured on the plant of build 1, one target and one
    pair learned (15 episodes) and run through the daemon on build 1, without the plan, and on build 2; the
    V-B curves and the workspace grid cut down; then the page and its figures from those records alone."""
    data = tmp_path / "data"
    config = str(SOFT_CONFIG)
    assert main(["identify", "soft", "memory", "--source", "plant", "--seed", "1", "--config", config,
                 "--out", str(tmp_path / "m"), "--quiet"]) == 0  # fmt: skip
    data.mkdir()
    (data / "memory-1.json").write_text((tmp_path / "m" / "memory.json").read_text())
    code = main(["evaluate", "soft", "--memory", str(data / "memory-1.json"), "--config", config,
                 "--targets", "1", "--repeats", "1", "--pairs", "1", "--episodes", "15",
                 "--other-builds", "2", "--out", str(tmp_path / "e"),
                 "--record", str(data / "evaluation-1.json"), "--quiet"])  # fmt: skip
    assert code == 0
    report = json.loads((tmp_path / "e" / "evaluation.json").read_text())
    assert [(r["case"]["name"], r["case"]["variant"]) for r in report["results"]] == [
        ("T1", "position+stiffness"),
        ("T1", "position only"),
        ("S1", "position+stiffness"),
    ]
    for r in report["results"]:
        rigs = [
            r["rig"],
            *r.get("other_builds", {}).values(),
            *([r["critics_alone_rig"]] if "critics_alone_rig" in r else []),
        ]
        assert len(rigs) == (3 if r["case"]["variant"] == evaluation.BOTH else 1)
        for rig in rigs:
            assert rig["final_state"] == "IDLE"
            assert rig["stiffness_n_per_cm"] is not None and 0.3 < rig["stiffness_n_per_cm"] < 15.0
    assert [x["emulator_seed"] for x in report["results"][0]["other_builds"].values()] == [2]
    record = json.loads((data / "evaluation-1.json").read_text())
    assert set(record["builds"]) == {"1", "2"} and "literal" in record["runs"][0]
    assert "tip_at_decisions_mm" not in record["runs"][0]["rig"]  # the record keeps no telemetry
    assert main(["identify", "soft", "stiffness", "--configs", "I", "--releases", "30,50", "--pressures",
                 "0.9,1.7", "--axes", "axial", "--out", str(tmp_path / "s"), "--quiet"]) == 0  # fmt: skip
    assert main(["identify", "soft", "workspace", "--source", "plant", "--levels", "2", "--stretches", "2",
                 "--out", str(tmp_path / "s"), "--quiet"]) == 0  # fmt: skip
    for name in ("stiffness.json", "workspace.json"):
        (data / name).write_text((tmp_path / "s" / name).read_text())
    page = tmp_path / "results-soft.md"
    assert (
        main(["evaluate", "soft", "--from", str(data), "--page", str(page), "--img", str(tmp_path / "img")])
        == 0
    )
    text = page.read_text()
    assert text.startswith("# Soft arm") and "## The paper's claims on the emulator" in text
    assert text.index("## The paper's claims") < text.index("## Targets") < text.index("## What was run")
    assert text == soft_page.page(soft_page.load(data))  # the same records, the same page
    for name in ("fig6_workspace", "fig7_axial", "fig8_lateral", "fig9a_stiffness_map", "fig9b_returns",
                 "fig9c_reward_matrix", "fig9d_position_only", "plans", "builds"):  # fmt: skip
        assert (tmp_path / "img" / f"soft_{name}.png").stat().st_size > 0
    capsys.readouterr()


def test_the_committed_page_is_the_generators_output() -> None:
    """docs/results-soft.md is what `spinal evaluate soft --from docs/data/soft` writes from the committed
    records: no number on it was typed in."""
    assert PAGE.read_text() == soft_page.page(soft_page.load(DATA))


def test_the_page_refuses_an_empty_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "soft", "--from", str(tmp_path), "--page", str(tmp_path / "p.md")]) == 2
    err = capsys.readouterr().err
    assert "no memory-<seed>.json" in err and len(err.strip().splitlines()) == 1


def test_the_workspace_bound_is_the_smallest_tendon_spread() -> None:
    """Seed 002's module (150 mm, 2.7 cm of release, lines on r = 30 mm): the bend is bounded where the
    lines' lengths spread least (a bend towards a line: 1.5 · r · θ), 0.60 rad and 9.8 cm across."""
    b = soft_page.geometry_bound()
    assert b["theta_rad"] == pytest.approx(27.0 / (30.0 * 1.5))
    assert b["theta_rad"] == pytest.approx(0.60, abs=0.005) and 2 * b["side_mm"] == pytest.approx(
        97.8, abs=0.5
    )
    assert b["arc_mm"] == pytest.approx(150.0 + 18.0)
    assert b["longest_mm"] == pytest.approx(177.0) and b["cc_side_mm"] == pytest.approx(128.3, abs=0.5)
    # Every direction: the lines' spread of cos(ψ − αᵢ) is never below 1.5, so no bend exceeds θ.
    psi = np.linspace(0.0, 2 * np.pi, 721)
    alpha = np.radians([180.0, 300.0, 60.0])
    spread = np.ptp(np.cos(psi[:, None] - alpha[None, :]), axis=1)
    assert spread.min() == pytest.approx(1.5) and spread.max() == pytest.approx(np.sqrt(3.0))


def test_the_memory_fit_finds_the_pressure_slope() -> None:
    """On the linear synthetic memory the fit of S against the summed pressure is exact where the three
    chambers' slopes are equal and close to their mean otherwise."""
    fits = soft_page.memory_fit(MEMORY)
    assert [f["config"] for f in fits] == ["I", "II"]
    assert fits[0]["slope"] == pytest.approx(np.mean([1.17, 1.25, 1.26]), abs=0.01) and fits[0]["r2"] > 0.99
    assert fits[0]["bar_lo"] == pytest.approx(2.7) and fits[0]["bar_hi"] == pytest.approx(5.1)


def test_a_run_meets_the_first_target_only_with_a_short_plan() -> None:
    run = {"rig": {"solved": True}, "learning": {"plan_length": 6, "shortest_path": 3}}
    assert soft_page.own_ok(run)
    assert not soft_page.own_ok({**run, "learning": {"plan_length": 7, "shortest_path": 3}})
    assert not soft_page.own_ok({**run, "rig": {"solved": False}})
    assert soft_page._verdict(90.0, 0.90, "why").startswith("**met**")
    assert soft_page._verdict(80.0, 0.90, "why") == "**not met**, by 10 points: why"


def test_settings_carry_the_learning_config() -> None:
    s = evaluation.EvalSettings(learning=dataclasses.replace(sarsa.SarsaConfig(), episodes=7))
    assert all(c.learning.episodes == 7 for c in evaluation.cases(MEMORY, s))
