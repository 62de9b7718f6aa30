"""`spinal train pi2` and `spinal train pi2-dmp` with two trials write the policy file (which the daemon
loads), the plots and the summary; `--upload` sends the result to a running daemon."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spinal.firmware_host.config import load_config
from spinal.firmware_host.policy_loader import load_for_rig
from spinal.policies.bundle import unpack_bundle
from spinal.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _check_outputs(out: Path, name: str, config: Path, kind: str, headline: str) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "initial_cost",
        "final_cost",
        f"initial_{headline}",
        f"final_{headline}",
        "rollouts",
        "wall_s",
    ):
        assert key in summary, key
    assert summary["rollouts"] == 2 * 3 + 2 * 2  # two trials of three rollouts, evaluations before and after
    assert [c["trial"] for c in summary["curve"]] == [0, 2]
    assert summary["curve"][0]["normalised_mean"] == 1.0
    for png in ("learning_curve.png", "rollouts.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = (out / f"{name}.spol").read_bytes()
    bundle = unpack_bundle(data)
    assert bundle.manifest.kind == kind and bundle.manifest.name == name
    assert bundle.manifest.provenance["demonstration_sha256"]
    cfg = load_config(config)
    load_for_rig(data, cfg.rig(), cfg.loop.base_hz)  # what the daemon would do with it
    final = (out / f"{name}-final.spol").read_bytes()
    load_for_rig(final, cfg.rig(), cfg.loop.base_hz)
    kept = bundle.manifest.provenance["policy"]
    assert kept == f"best noise-free evaluation, trial {summary['best_trial']}"
    assert unpack_bundle(final).manifest.provenance["policy"] == "final controls, after trial 2"
    assert summary["policy_file_holds"] == "best"
    return summary


def test_train_pi2_writes_its_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "exp1"
    argv = ["train", "pi2", "--experiment", "1", "--trials", "2", "--rollouts", "3", "--eval-rollouts", "2"]
    assert main([*argv, "--backend", "local", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["out"] == str(out) and "final_travel_cm" in printed
    summary = _check_outputs(out, "pi2-exp1", ROOT / "configs" / "finger.toml", "schedule", "travel_cm")
    assert summary["provenance"]["hyperparameters"]["learn_references"] is False


@pytest.mark.slow
def test_train_pi2_dmp_on_the_hand_writes_its_files(tmp_path: Path) -> None:
    out = tmp_path / "task4"
    argv = ["train", "pi2-dmp", "--task", "4", "--space", "synergy", "--trials", "2", "--rollouts", "3"]
    assert main([*argv, "--eval-rollouts", "2", "--backend", "local", "--out", str(out)]) == 0
    summary = _check_outputs(
        out, "pi2-dmp-task4-synergy", ROOT / "configs" / "hand.toml", "synergy", "rotation_deg"
    )
    assert summary["notes"]["s"] >= 1 and summary["kind"] == "synergy"


def test_train_refuses_what_it_cannot_run(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "pi2", "--experiment", "2", "--trials", "0"]) == 2
    assert "--trials" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "pi2-dmp", "--task", "5"])


def test_train_uploads_its_policy_to_a_running_daemon(tmp_path: Path) -> None:
    from conftest import TOKEN, live_config, start_live

    from spinal.firmware_host.control.protocol import ControlClient

    running = start_live(live_config(tmp_path, "train-upload"), tmp_path)
    try:
        out = tmp_path / "exp2"
        argv = [
            "train",
            "pi2",
            "--experiment",
            "2",
            "--trials",
            "1",
            "--rollouts",
            "2",
            "--eval-rollouts",
            "1",
        ]
        argv += ["--backend", "local", "--out", str(out), "--upload", running.address, "--token", TOKEN]
        assert main([*argv, "--activate"]) == 0
        sha = unpack_bundle((out / "pi2-exp2.spol").read_bytes()).file_sha256
        with ControlClient(running.address, token=TOKEN) as client:
            assert client.call("status")["active"]["sha256"] == sha
    finally:
        running.stop()
