"""The testing session on one subject × one target × two repetitions through the daemon, its measures
recomputed by hand from the trajectories, the subject's fatigue carried from one repetition to the next,
the mixed model on data with a known effect, and the report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from spinal.device_sim.rigs.fes_elbow.plant import FesArmPlant
from spinal.tools.evaluate import fes_metrics
from spinal.tools.export.onnx_export import fes_discrete_policy, softmax_policy, to_onnx
from spinal.tools.fes import page, record, report, stats
from spinal.tools.fes.session import Protocol, repetition_seed, run_session, run_task, trial
from spinal.tools.fes.tasks import base_config, task_by_name, task_config
from spinal.tools.sysid.arx_iv import ArxModel
from spinal.tools.tune.pid_tune import PidTuneConfig, PidTuning, pid_policy_file

TASK = task_by_name("s1-low")


def _rl_file() -> bytes:
    """A hand-set network: a triceps pulse while the arm is more than ~8° short of 120°, else none."""
    net = nn.Sequential(nn.Linear(3, 26), nn.Tanh(), nn.Linear(26, 26), nn.Tanh(), nn.Linear(26, 3))
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net[0].weight[0, 0] = -1.0  # h = tanh(tanh(112 − φ)): positive below 112°
        net[2].weight[0, 0] = 1.0
        net[4].weight[2, 0] = 5.0  # triceps while h > 0, none above
        net[4].weight[0, 0] = -5.0
    mean, std = np.array([112.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    return fes_discrete_policy(
        to_onnx(softmax_policy(net), 3), mean, std, TASK.currents, TASK.widths, "rl", {}
    )


def _pid_file() -> bytes:
    plant = ArxModel(b1=0.001, a1=-1.92, a2=0.93)
    tuning = PidTuning(22.0, 1.25, 40.0, 45.0, 20.0, 0.4, 0.0, 1.0, 500.0, (), ("phase margin",))
    return pid_policy_file(plant, tuning, PidTuneConfig(), 120.0, {"triceps": 9.0}, ("triceps",), "pid")


@pytest.fixture(scope="module")
def results():
    config = base_config()
    return [
        run_task(config, TASK, "RL", _rl_file(), 2, seed=3),
        run_task(config, TASK, "PID", _pid_file(), 2, seed=3),
    ]


def test_measures_by_hand_from_the_trajectories(results) -> None:
    for result in results:
        for t in result.trials:
            phi, phidot = np.array(t.phi), np.array(t.phidot)
            assert phi.shape == (50,)  # 2 s at 25 Hz
            assert t.e_abs_deg == pytest.approx(abs(TASK.target_deg - phi[-1]), abs=1e-3)  # Eq. 10
            k = fes_metrics.setting_index(phi, phidot, TASK.target_deg)
            if t.i_set_s is None:
                assert k is None
            else:
                assert t.i_set_s == pytest.approx((k + 1) * 0.04)  # the brake fired on that reading
                assert np.all(phidot[k + 2 :] == 0.0)  # and the brake held the elbow from the next sample on
            speed = np.abs(phidot[: (k + 1) if k is not None else None])
            assert t.smoothness == pytest.approx(speed.mean() / speed.max())  # Eq. 11
            beyond = (phi - TASK.target_deg).max()
            assert t.overshoot == (beyond > 2.0)
        phis = np.array([t.phi for t in result.trials])
        assert result.dissimilarity_deg == pytest.approx(np.mean(np.std(phis, axis=0, ddof=1)))  # Eq. 12
    rl, pid = results
    # Both controllers meet the same repetitions of the subject: the same relaxed arm at the start.
    assert [t.phi[0] for t in rl.trials] == [t.phi[0] for t in pid.trials]
    assert rl.trials[0].phi[0] != rl.trials[1].phi[0]
    assert sum(rl.trials[0].codes) > 0 and set(rl.trials[0].codes) <= {0, 2}


def test_fatigue_is_carried_and_recovers_by_the_plants_own_rule() -> None:
    """A fitness left by one repetition, after a rest, is 1 − (1 − f)·e^(−rest/τ_recovery) at the next one's
    start, and a pulse then recruits that share of what it would rested (same seed: same gain draw)."""
    rested, tired = FesArmPlant(1, seed=4), FesArmPlant(1, seed=4)
    tau = rested.subject.triceps.recovery_tau_s
    tired.carry_fatigue({"triceps": 0.6}, rest_s=30.0)
    expected = 1.0 - 0.4 * math.exp(-30.0 / tau)
    assert tired.fitness("triceps") == pytest.approx(expected, rel=1e-12)
    assert tired.fitness("biceps") == rested.fitness("biceps") == 1.0
    for plant in (rested, tired):
        plant.step(10)
    at_pulse = tired.fitness("triceps")  # recovered a little further over the 10 steps
    assert at_pulse == pytest.approx(1.0 - 0.4 * math.exp(-(30.0 + 10 * tired.timestep_s) / tau), rel=1e-12)
    for plant in (rested, tired):
        plant.pulse("triceps", 9.0, 400.0)
    a, b = rested.muscles["triceps"]._twitch[0], tired.muscles["triceps"]._twitch[0]
    assert b / a == pytest.approx(at_pulse, rel=1e-9)
    tired.step(1)
    with pytest.raises(RuntimeError, match="before it starts"):
        tired.carry_fatigue({"triceps": 0.6}, 0.0)


def test_repetitions_run_on_one_subject_whose_fatigue_builds() -> None:
    """The PID stimulates every tick: over three repetitions 10 s apart the triceps' fitness at each start
    falls; with an endless rest between them every repetition starts rested again."""
    config = base_config()
    tired = run_task(config, TASK, "PID", _pid_file(), 3, seed=3, rest_s=10.0)
    fitness = [t.agonist_fitness for t in tired.trials]
    assert fitness[0] == 1.0 and fitness[2] < fitness[1] < 1.0
    assert tired.fitness_end["triceps"] < fitness[2] and tired.fitness_end["biceps"] == 1.0
    fresh = run_task(config, TASK, "PID", _pid_file(), 3, seed=3, rest_s=1e6)
    assert [t.agonist_fitness for t in fresh.trials] == pytest.approx([1.0] * 3, abs=1e-12)
    # The same relaxed arms and gain draws, so only fatigue tells them apart; fully rested, a repetition is
    # the one a fresh subject gives.
    assert [t.phi[0] for t in tired.trials] == [t.phi[0] for t in fresh.trials]
    assert tired.trials[2].phi != fresh.trials[2].phi
    rested, _ = trial(task_config(config, TASK), _pid_file(), TASK, "PID", 2, repetition_seed(3, 1, 2))
    assert fresh.trials[2].phi == rested.phi


def test_a_session_runs_the_papers_blocks_in_order_with_the_recovery_between() -> None:
    config = base_config()
    high = task_by_name("s1-high")
    protocol = Protocol(repetitions=1, rest_s=10.0, recovery_s=0.0)
    policies = {("low", "PID"): _pid_file(), ("high", "PID"): _pid_file(), ("low", "RL"): _rl_file()}
    blocks = run_session(config, 1, {"low": TASK, "high": high}, policies, protocol, seed=3)
    assert [(b.task.level, b.controller) for b in blocks] == [("low", "RL"), ("low", "PID"), ("high", "PID")]
    # No recovery between blocks: each block starts as the one before it ended.
    assert blocks[1].trials[0].agonist_fitness == pytest.approx(blocks[0].fitness_end["triceps"], rel=1e-12)
    assert blocks[2].trials[0].agonist_fitness == pytest.approx(blocks[1].fitness_end["triceps"], rel=1e-12)
    with pytest.raises(ValueError, match="not subject 2"):
        run_session(config, 2, {"low": TASK}, policies, protocol)


def test_the_record_and_the_page_from_it(results, tmp_path) -> None:
    """The run's record keeps the measures (and the reward's two terms, recomputed here by hand), and the
    page and figures are written from it alone."""
    t3 = report.table_003(results)
    assert t3["metrics"]["e_abs_deg"]["cells"]["RL low"][2] == 2
    assert math.isnan(t3["metrics"]["e_abs_deg"]["p"]["controller"])  # one subject: no random effect to fit
    run = record.run_record(3, tmp_path / "none", tmp_path / "none", results, {"repetitions": 2})
    json.dumps(run)  # plain JSON, NaN-free
    assert len(run["trials"]) == 4 and set(run["dissimilarity"]["s1-low"]) == {"RL", "PID"}
    for row, t in zip(run["trials"], [t for r in results for t in r.trials], strict=True):
        tracking = -sum((TASK.target_deg - phi) ** 2 for phi in t.phi[1:])
        assert row["reward_tracking"] == pytest.approx(tracking, rel=1e-5)
        acc = -10.0 * 0.04**2 * sum(t.phiddot[1:])
        assert row["reward_acceleration"] == pytest.approx(acc, rel=1e-5, abs=1e-9)
        # Σ φ̈·dt² telescopes to dt·(φ̇_I − φ̇_0), φ̈ being the board's velocity difference.
        assert row["reward_acceleration"] == pytest.approx(row["reward_acceleration_telescoped"], abs=0.05)
    text = page.page([page.Run(run)], "img")
    assert "| e_abs [°] ours |" in text and "0.677 ± 0.119" in text and "s1-low" in text
    assert page.figures(page.Run(run), tmp_path) == []  # s1 is not one of the papers' figure tasks


def test_mixed_model_finds_a_known_controller_effect() -> None:
    rng = np.random.default_rng(0)
    rows = []
    for subject in range(1, 6):
        offset = rng.normal(0.0, 0.3)
        for controller, effect in (("RL", 0.0), ("PID", 0.5)):
            for level in ("low", "high"):
                for _ in range(10):
                    y = 1.0 + offset + effect + rng.normal(0.0, 0.1)
                    rows.append({"subject": subject, "controller": controller, "level": level, "y": y})
    p = stats.mixed_model(rows, "y")
    assert p["controller"] < 1e-6 and p["task"] > 0.01 and p["interaction"] > 0.01
    assert p["subject_variance"] > 0.01
    null = [{**r, "y": 1.0 + rng.normal(0.0, 0.1)} for r in rows]
    assert stats.mixed_model(null, "y")["controller"] > 0.01
