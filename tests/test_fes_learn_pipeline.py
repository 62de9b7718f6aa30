"""The FES pipeline end to end in its quick form, as `bench.fes_pipeline --quick` runs it (S6 only, tiny
budgets, each command its own process): sysid, PPO, PID, the testing session, the run's record, and the
page and figures written from that record alone."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from spinal.tools.cli import main
from spinal.tools.fes import page, record

ROOT = Path(__file__).resolve().parents[1]


# bench/ is scripts, not part of the installed package: load fes_pipeline.py from its file.
_spec = importlib.util.spec_from_file_location("fes_pipeline", ROOT / "bench" / "fes_pipeline.py")
assert _spec is not None and _spec.loader is not None
fes_pipeline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fes_pipeline)


def test_the_quick_pipeline_gives_a_record_and_a_page_from_it(tmp_path: Path) -> None:
    costs = fes_pipeline.run(
        1, tmp_path / "run", tmp_path / "records" / "seed1.json", True, fes_pipeline.CONFIG
    )
    assert set(costs) == {"sysid", "ppo", "pid", "evaluate"} and all(c["cpu_s"] > 0 for c in costs.values())
    rec = record.check(json.loads((tmp_path / "records" / "seed1.json").read_text()), "seed1.json")
    assert rec["seed"] == 1 and rec["costs"] == costs
    forms = rec["surrogates"]["s6"]["forms"]
    assert set(forms) == {"absolute", "increment", "refined"} and rec["surrogates"]["s6"]["form"] == "refined"
    for f in forms.values():
        assert f["heldout_rollout"]["horizon"] == 50 and set(f["step_rollout"]) == {"biceps", "triceps"}
    assert set(rec["pid"]) == set(rec["ppo"]) == {"s6-low", "s6-high"}
    assert len(rec["trials"]) == 2 * 2 * 2 and set(rec["trajectories"]) == {"s6-low", "s6-high"}
    doc = tmp_path / "docs" / "results-fes.md"
    assert main(["evaluate", "fes", "--from", str(tmp_path / "records"), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert text == page.page(page.load_runs(tmp_path / "records"), "img")
    assert "A reduced budget (not the papers')" in text and "| s6-high | RL |" in text
    for png in ("fes_004_fig2_s6_high.png", "fes_004_fig3_s6_low.png"):
        assert (doc.parent / "img" / png).read_bytes()[:4] == b"\x89PNG"
    assert main(["evaluate", "fes", "--from", str(tmp_path / "none"), "--doc", str(doc)]) == 2
