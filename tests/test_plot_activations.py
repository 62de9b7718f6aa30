"""A run with a policy swap: the text summary names every activation (not only the last policy), and
the plot marks each swap where the telemetry's policy_seq steps, named from the summary, and shades each
safety state its own way (issue 17)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from fes_lockstep_util import fes_config
from onnx_models import chain, policy_file

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.daemon import RunOptions
from spinal.firmware_host.policy_loader import load_for_rig
from spinal.tools import plot
from spinal.tools.report import format_summary
from spinal.tools.telemetry import read

SWAP_AT_NS = 1_000_000_000


def swapped_run(tmp: Path) -> tuple[dict[str, Any], Path]:
    """FES in lockstep on its config's policy, swapped to `late-policy` once the clock passes 1 s."""
    cfg = fes_config()
    spec = cfg.rig("fes")
    later = load_for_rig(policy_file(chain(1, n=8), name="late-policy"), spec, cfg.loop.base_hz)
    tlm = tmp / "run.tlm"
    h = Lockstep(cfg, RunOptions(duration_s=2.0, lockstep=True, telemetry_path=tlm))
    done: list[int] = []

    def swap_once(now_ns: int) -> None:  # a clock listener: between ticks, on the loop's thread
        if now_ns >= SWAP_AT_NS and not done:
            r = h.daemon.rig("fes")
            r.swap(r.new_slot(later), later.describe())
            done.append(now_ns)

    h.clock.add_listener(swap_once)
    summary = h.run()
    return summary, tlm


def test_the_summary_names_every_activation_and_the_plot_marks_each(tmp_path: Path) -> None:
    summary, tlm = swapped_run(tmp_path)
    rig = summary["rigs"]["fes"]
    first, second = rig["activations"]
    assert second["name"] == "late-policy" and first["name"] != "late-policy"
    text = format_summary(summary)
    assert f"{first['name']} v{first['version']}" in text, "the policy the run started on is named"
    assert "activations  2:" in text and "late-policy" in text

    rows = read(tlm).rows
    t = (rows["t_ns"] - rows["t_ns"][0]) / 1e9
    marks = plot.activation_marks(t, rows["policy_seq"], rig["activations"])
    assert [label for _, label in marks] == [f"late-policy v{second['version']}"]
    assert abs(marks[0][0] - second["tick"] / rig["rate_hz"]) < 1 / rig["rate_hz"] + 1e-9
    assert plot.activation_marks(t, rows["policy_seq"], None) == [(marks[0][0], "policy #1")]

    (tmp_path / "run.tlm.stats.json").write_text(json.dumps({"summary": summary}))
    out = plot.plot_run(tlm, tmp_path / "run.png")  # names from the stats file beside the telemetry
    assert out.stat().st_size > 10_000


def test_each_safety_state_is_its_own_span() -> None:
    t = np.arange(8) / 10
    state = np.array([0, 1, 1, 2, 2, 3, 4, 4], dtype=np.uint8)
    assert plot.state_spans(t, state) == [
        (0, 0.0, 0.1),
        (1, 0.1, 0.3),
        (2, 0.3, 0.5),
        (3, 0.5, 0.6),
        (4, 0.6, 0.7),
    ]
    assert len({plot.STATE_SHADES[c][1] for c in (0, 1, 3, 4)}) == 4, "SAFE and ESTOP shaded apart"
