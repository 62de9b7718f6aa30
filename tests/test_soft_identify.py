"""Identification of the soft arm (seed 002 V-A to V-C): the grid through the daemon and the wire agrees
with the plant's rest poses, a memory entry measured through the daemon agrees with the plant's probe,
the files read back, and `spinal identify soft` on tiny settings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from soft_lockstep_util import SOFT_CONFIG
from test_sarsa import synthetic_memory

from spinal.tools.cli import main
from spinal.tools.identify import soft_memory, soft_stiffness, soft_workspace
from spinal.tools.learn.backends import make_backend


def test_grid_through_the_daemon_agrees_with_the_plant() -> None:
    """Six points of the 2-level grid held 0.5 s each (2 Hz) through the daemon against the plant's rest
    poses: the tracker's 0.05 mm noise and 0.01 mm counts, nothing else."""
    with make_backend("local") as backend:
        daemon = soft_workspace.identify(
            soft_workspace.GridSettings(source="daemon", levels=2, limit=6, stretches=1), backend, SOFT_CONFIG
        )
        plant = soft_workspace.identify(
            soft_workspace.GridSettings(source="plant", levels=2, limit=6, stretches=1), backend, SOFT_CONFIG
        )
    assert daemon.tip_mm.shape == (6, 3)
    assert np.linalg.norm(daemon.tip_mm - plant.tip_mm, axis=1).max() < 0.3
    assert np.array_equal(daemon.servo_deg, plant.servo_deg)
    assert np.allclose(np.abs(np.diff(daemon.pressure_bar, axis=0)).sum(axis=1), 0.8)  # one actuator a step
    assert daemon.simulated_s > 6 * 0.5 and daemon.summary()["source"] == "daemon"


def test_workspace_files_read_back(tmp_path: Path) -> None:
    with make_backend("local") as backend:
        ws = soft_workspace.identify(
            soft_workspace.GridSettings(source="plant", levels=2, limit=5, stretches=2), backend, SOFT_CONFIG
        )
    js, csv = ws.save(tmp_path)
    doc = json.loads(js.read_text())
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert doc["points"] == 5 and doc["source"] == "plant"
    np.testing.assert_allclose(table[:, 6:], ws.tip_mm, atol=1e-4)
    np.testing.assert_allclose(doc["extent_mm"], ws.extent_mm, atol=0.01)
    cloud = np.array(doc["cloud_mm"])  # every CLOUD_EVERY-th point, the start first, for Fig. 6
    np.testing.assert_allclose(cloud, ws.tip_mm[:: soft_workspace.CLOUD_EVERY], atol=0.005)
    assert doc["max_offset_mm"] == pytest.approx(float(np.hypot(*ws.tip_mm[:, :2].T).max()), abs=0.005)


def test_a_memory_entry_through_the_daemon_agrees_with_the_plant() -> None:
    tasks = soft_memory.entry_tasks("daemon", SOFT_CONFIG, seed=1)
    entry = tasks[62]  # configuration I, every chamber at 1.3 bar
    tip, stiffness = soft_memory.measure_entry(entry)
    plant_tip, plant_stiffness = soft_memory.measure_entry(
        soft_memory.EntryTask("plant", *list(vars(entry).values())[1:])
    )
    assert np.linalg.norm(tip - plant_tip) < 0.3
    assert stiffness == pytest.approx(plant_stiffness, rel=0.05)
    assert (
        len(tasks) == 250
        and tasks[0].pressure_bar == (0.9, 0.9, 0.9)
        and tasks[0].servo_deg == (0.0, 50.0, 50.0)
    )


def test_memory_file_round_trip(tmp_path: Path) -> None:
    memory = synthetic_memory()
    memory.save(tmp_path / "m.json")
    back = soft_memory.Memory.load(tmp_path / "m.json")
    assert back.configs == memory.configs and back.source == "synthetic"
    np.testing.assert_allclose(back.tip_mm, memory.tip_mm, atol=1e-4)
    np.testing.assert_allclose(back.stiffness_n_per_cm, memory.stiffness_n_per_cm, atol=1e-4)
    assert back.switching_servo == 1  # T2: 50° in I, 0° in II
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["entries"][0]["pressure_bar"] == [0.9, 0.9, 0.9] and doc["entries"][0]["config"] == "I"
    check = {"tip_mm": {"median": 0.1, "max": 0.2}, "stiffness_n_per_cm": {"median": 0.01, "max": 0.1}}
    memory.save(tmp_path / "c.json", check)
    assert json.loads((tmp_path / "c.json").read_text())["plant_check"] == check
    assert soft_memory.Memory.load(tmp_path / "c.json").digest() == back.digest()


def test_the_plant_check_of_a_plant_memory_is_zero() -> None:
    """The daemon's memory is checked against the plant's; the plant's own memory against itself is exact."""
    with make_backend("local") as backend:
        memory = soft_memory.collect(backend, "plant", seed=2)
        check = soft_memory.plant_check(memory, backend)
    assert check["tip_mm"]["max"] == 0.0 and check["stiffness_n_per_cm"]["max"] == 0.0


def test_axial_stiffness_rises_with_pressure_in_the_characterisation() -> None:
    tasks = soft_stiffness.curve_tasks(1, ["II"], [30.0], [0.9, 1.7], ["axial"])
    with make_backend("local") as backend:
        curves = soft_stiffness.characterise(backend, tasks)
    low, high = (c.stiffness_n_per_cm for c in curves)
    assert high > low > 0.0
    s = soft_stiffness.summary(curves)
    assert s["axial_force_variability"]["II axial 30deg"]["paper_pct"] == 126
    assert curves[0].displacement_mm[-1] == pytest.approx(20.0)  # configurations I and II: 2 cm
    back = soft_stiffness.Curve.from_dict(json.loads(json.dumps(curves[1].as_dict())))
    assert back.task == curves[1].task and back.stiffness_n_per_cm == pytest.approx(high, rel=0.02)


def test_cli_identify_soft_on_tiny_settings(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    common = ["--config", str(SOFT_CONFIG), "--out", str(tmp_path), "--quiet"]
    assert (
        main(["identify", "soft", "workspace", "--source", "plant", "--levels", "2", "--limit", "4", *common])
        == 0
    )
    assert main(["identify", "soft", "stiffness", "--configs", "I", "--releases", "50", "--pressures", "1.3",
                 "--axes", "lateral", *common]) == 0  # fmt: skip
    out = capsys.readouterr().out
    for name in ("workspace.json", "workspace.csv", "fig6_workspace.png", "stiffness.json", "fig7_axial.png"):
        assert f"wrote {tmp_path / name}" in out
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "stiffness.json").read_text())["curves"][0]["axis"] == "lateral"


def test_cli_help_names_the_parts(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["identify", "soft", "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "46,656" in text and "--backend" in text and "--seed" in text and "--out" in text


@pytest.mark.slow
def test_the_grid_is_the_same_on_the_process_pool() -> None:
    settings = soft_workspace.GridSettings(source="plant", levels=2, limit=16, stretches=4)
    with make_backend("local") as local:
        a = soft_workspace.identify(settings, local, SOFT_CONFIG)
    with make_backend("process", workers=2) as pool:
        b = soft_workspace.identify(settings, pool, SOFT_CONFIG)
    assert np.array_equal(a.tip_mm, b.tip_mm)
