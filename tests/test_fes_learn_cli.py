"""`spinal sysid fes`, `spinal train ppo`, `spinal tune pid` and `spinal evaluate fes` on tiny settings,
one after the other as a person runs them, and what they leave behind read back."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import TOKEN, live_config, start_live

from spinal.policies.bundle import read_bundle
from spinal.tools.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "fes.toml")


@pytest.mark.parametrize(
    "command", [["sysid", "fes"], ["train", "ppo"], ["tune", "pid"], ["evaluate", "fes"]]
)
def test_help(command: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*command, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for option in ("--subject", "--seed", "--out"):
        assert option in text
    if command[0] in ("train", "tune"):
        assert "--upload" in text


@pytest.mark.slow
def test_the_four_commands_on_tiny_settings(tmp_path: Path, capsys) -> None:
    out = tmp_path / "fes"
    policies = out / "policies"
    common = ["--subject", "6", "--seed", "1", "--config", CONFIG]
    assert (
        main(
            [
                "sysid",
                "fes",
                *common,
                "--out",
                str(out),
                "--samples",
                "100",
                "--epochs",
                "2",
                "--step-repetitions",
                "2",
            ]
        )
        == 0
    )
    s6 = out / "s6"
    for name in (
        "acquisition.npz",
        "acquisition.json",
        "surrogate.msgpack",
        "surrogate.json",
        "step_biceps.json",
    ):
        assert (s6 / name).is_file(), name
    record = json.loads((s6 / "surrogate.json").read_text())
    assert set(record["heldout_mse_scaled"]) == {"phi_deg", "phidot_deg_s", "phiddot_deg_s2"}
    assert record["paper_mse"] == {"phi_deg": 0.002, "phidot_deg_s": 0.019, "phiddot_deg_s2": 0.028}
    with np.load(s6 / "acquisition.npz") as data:
        assert data["states"].shape == (2, 51, 3) and data["codes"].shape == (2, 50)

    assert (
        main(
            [
                "train",
                "ppo",
                *common,
                "--surrogates",
                str(out),
                "--out",
                str(policies),
                "--iterations",
                "2",
                "--backend",
                "local",
            ]
        )
        == 0
    )
    assert main(["tune", "pid", *common, "--steps", str(out), "--out", str(policies)]) == 0
    for kind in ("ppo", "pid"):
        for level in ("low", "high"):
            bundle = read_bundle(policies / f"fes_{kind}_s6-{level}.spol")
            assert bundle.manifest.rig == "fes_elbow"
            assert json.loads((policies / f"fes_{kind}_s6-{level}.json").read_text())["task"] == f"s6-{level}"
    ppo = read_bundle(policies / "fes_ppo_s6-high.spol").manifest
    assert ppo.kind == "onnx" and [s.name for s in ppo.observations] == [
        "elbow.angle_deg",
        "elbow.velocity_deg_s",
        "elbow.acceleration_deg_s2",
    ]
    norm = ppo.provenance["observation_normalisation"]
    assert [n["unit"] for n in norm] == ["deg", "deg/s", "deg/s^2"] and all(n["std"] > 0 for n in norm)
    assert ppo.provenance["hyperparameters"]["iterations"] == 2 and ppo.provenance["seed"] == 1
    pid = read_bundle(policies / "fes_pid_s6-high.spol").manifest
    assert pid.kind == "pid" and pid.provenance["subject"] == 6

    doc = tmp_path / "docs" / "results.md"
    assert (
        main(
            [
                "evaluate",
                "fes",
                *common,
                "--policies",
                str(policies),
                "--surrogates",
                str(out),
                "--out",
                str(out / "eval"),
                "--task",
                "s6-high",
                "--repetitions",
                "2",
                "--doc",
                str(doc),
            ]
        )
        == 0
    )
    trials = json.loads((out / "eval" / "trials.json").read_text())
    assert len(trials) == 4 and {t["controller"] for t in trials} == {"RL", "PID"}
    assert (out / "eval" / "trials.csv").read_text().startswith("controller,task,subject")
    run = json.loads((out / "eval" / "run.json").read_text())
    assert run["format"] == "spinal-fes-run" and run["seed"] == 1 and len(run["trials"]) == 4
    assert set(run["surrogates"]) == {"s6"} and set(run["pid"]) == set(run["ppo"]) == {"s6-low", "s6-high"}
    page = doc.read_text()  # written from the run's record alone
    assert page.startswith("# FES elbow") and "| s6-high | RL |" in page
    assert (doc.parent / "img" / "fes_004_fig2_s6_high.png").read_bytes()[:4] == b"\x89PNG"
    printed = capsys.readouterr().out
    assert "s6-high" in printed and "e_abs" in printed


def test_tune_pid_uploads_to_a_live_fes_daemon_that_activates_it(tmp_path: Path, capsys) -> None:
    """The real daemon on the emulated FES rig in real time takes the tuned file over its control
    channel, checks it against the rig and makes it the active policy."""
    token = tmp_path / "token"
    token.write_text(TOKEN + "\n")
    running = start_live(live_config(tmp_path, "fes-tune-upload", config_path=Path(CONFIG)), tmp_path)
    try:
        code = main(
            ["tune", "pid", "--task", "s6-high", "--seed", "1", "--config", CONFIG, "--steps",
             str(tmp_path / "steps"), "--out", str(tmp_path), "--upload", running.address, "--token-file",
             str(token), "--activate"]
        )  # fmt: skip
        active = running.rig.active.loaded.bundle.manifest
    finally:
        running.stop()
    assert code == 0
    policy = tmp_path / "fes_pid_s6-high.spol"
    assert active == read_bundle(policy).manifest
    sent = hashlib.sha256(policy.read_bytes()).hexdigest()
    assert f"sha256 {sent[:12]}" in capsys.readouterr().err
