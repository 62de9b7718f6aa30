"""docs/results-pi2.md is what its committed JSON gives, and the whole chain (train, collect, page,
figures) runs end to end in a quick form; the real-time replay tells the machine's SAFE from the
policy's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinal.tools import train_report
from spinal.tools.train import experiments, run

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "pi2"
PAGE = ROOT / "docs" / "results-pi2.md"
QUICK = {"trials": 2, "subsample": 8, "rollouts": 3, "eval_rollouts": 1}


def test_the_committed_page_is_what_its_json_gives() -> None:
    data = train_report.Data.load(DATA)
    assert PAGE.read_text() == train_report.page(data), (
        "docs/results-pi2.md differs from its JSON: run `python -m spinal.tools.train_report page`"
    )
    # Every run the page is made from is committed beside it, over at least three seeds per setup.
    assert data.runs and all(len(runs) >= 3 for runs in data.runs.values())
    for key in ("pi2-exp1", "pi2-exp2", "pi2-exp3"):
        assert key in data.runs
    for task in (1, 2, 3, 4):
        for space in ("tendon", "synergy"):
            assert f"pi2-dmp-task{task}-{space}-uniform" in data.runs


def test_spinal_report_papers_writes_the_committed_page(tmp_path: Path) -> None:
    from spinal.tools import papers

    written = papers.regenerate(["pi2"], ROOT / "docs" / "data", tmp_path)
    assert written[0] == tmp_path / "results-pi2.md"
    assert written[0].read_text() == PAGE.read_text()
    assert all(p.parent == tmp_path / "img" and p.suffix == ".png" for p in written[1:])


def test_the_committed_json_is_small() -> None:
    sizes = [p.stat().st_size for p in DATA.rglob("*.json")]
    assert sum(sizes) < 2_000_000 and max(sizes) < 100_000


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two runs in a quick form (the demonstration 8x faster, two trials of three rollouts), written as
    `spinal train` writes them."""
    root = tmp_path_factory.mktemp("pi2-report")
    setups = [
        experiments.variable_impedance(2, hold_ticks=6, **QUICK),
        experiments.dmp_task(1, "tendon", **QUICK),
    ]
    for setup in setups:
        run.write_outputs(run.train(setup, backend="local"), root / "runs" / f"{setup.name}-s0")
    return root


def test_a_run_is_reproducible_to_the_bit(quick: Path, tmp_path: Path) -> None:
    """The page says a seeded run repeats to the bit on one machine: train the quick setup again."""
    setup = experiments.variable_impedance(2, hold_ticks=6, **QUICK)
    run.write_outputs(run.train(setup, backend="local"), tmp_path / "again")
    first = json.loads((quick / "runs" / f"{setup.name}-s0" / "summary.json").read_text())
    again = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert first["curve"] == again["curve"] and first["final_cost"] == again["final_cost"]
    policy = f"{setup.name}.spol"
    assert (quick / "runs" / f"{setup.name}-s0" / policy).read_bytes() == (
        tmp_path / "again" / policy
    ).read_bytes()


def test_train_collect_and_page_end_to_end(quick: Path) -> None:
    runs = sorted((quick / "runs").iterdir())
    written = train_report.collect(runs, [], quick / "data")
    assert {p.name for p in written} == {
        "pi2-exp2-s0.json",
        "pi2-dmp-task1-tendon-uniform-s0.json",
        "emulator.json",
    }
    data = train_report.Data.load(quick / "data")
    text = train_report.page(data)
    for heading in ("## The papers' claims on the emulator", "## Seed 000", "## Seed 001", "## How the runs"):
        assert heading in text
    exp2 = data.get("pi2-exp2")[0]
    summary = json.loads((quick / "runs" / "pi2-exp2-s0" / "summary.json").read_text())
    assert exp2["best_cost_normalised"] == summary["best_cost_normalised"]
    row = f"| 2: gains + references | 0 | {summary['initial_travel_cm']:.2f} cm | {summary['best_trial']} | "
    assert row in text
    # The figures' rollouts: the first seed's, at 100 Hz in integers, read back within their rounding.
    with np.load(quick / "runs" / "pi2-exp2-s0" / "rollouts.npz") as npz:
        kept = train_report._trace(exp2["traces"]["best"])
        np.testing.assert_allclose(
            kept["switch_m"], npz["best_switch_m"][:: train_report.TRACE_STEP], atol=1e-6
        )
        np.testing.assert_allclose(kept["command_mA"], npz["best_command_mA"][::2], atol=0.5)
    names = {p.name for p in train_report.figures(data, quick / "img")}
    assert names == {
        "pi2_learning_vi.png",
        "pi2_learning_dmp_tendon.png",
        "pi2_fig5_vi.png",
        "pi2_rollouts_pi2-dmp-task1-tendon-uniform.png",
    }
    for name in names:
        assert (quick / "img" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert train_report.main(["page", "--data", str(quick / "data"), "--out", str(quick / "page.md")]) == 0
    assert (quick / "page.md").read_text() == text


def test_the_page_says_when_a_target_is_missed(quick: Path) -> None:
    train_report.collect(sorted((quick / "runs").iterdir()), [], quick / "data")
    data = train_report.Data.load(quick / "data")
    run_doc = data.get("pi2-exp2")[0]
    run_doc["best_travel_cm"] = 0.9 * train_report.SWITCH_TRAVEL_CM
    assert "no: lowest seed 90 %, 5 % short" in train_report.page(data)
    run_doc["best_travel_cm"] = train_report.SWITCH_TRAVEL_CM
    assert "| 100 % (lowest seed 100 %) | yes, on every seed |" in train_report.page(data)


@pytest.mark.parametrize(
    ("causes", "machine"),
    [
        (["9 consecutive deadline misses"], True),
        (["FDS encoder stale: 10.2 ms old > 10.0 ms"], True),
        (["FDP axis error <AxisError.WATCHDOG_TIMER_EXPIRED: 16777216>"], True),
        (["FDP axis error <AxisError.MOTOR_FAILED: 64>"], False),
        (["FDP excursion -30.03 mm outside [-30.0, 30.0] mm"], False),
        (["3 consecutive deadline misses", "FDP excursion -30.03 mm outside [-30.0, 30.0] mm"], False),
        ([], False),
    ],
)
def test_the_replay_tells_the_machines_safe_from_the_policys(
    causes: list[str], machine: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(ROOT))  # the benchmarks run from the repository root
    from bench import pi2_realtime

    assert pi2_realtime.machine_caused([{"cause": c} for c in causes]) is machine
