"""PI² on the emulated finger through the episode API: a short run lowers the cost with every torque on
the wire inside the limits, rollouts are what the daemon runs, and every backend gives the same run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spinal.device_sim import episode as episode_api
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.transports.can_transport import open_bus
from spinal.policies import schedule
from spinal.policies.bundle import unpack_bundle
from spinal.tools.learn.backends import make_backend
from spinal.tools.train import experiments, finger_rollout, pi2, run
from spinal.tools.train.rollout import RolloutTask

KT_NM_PER_A = 0.0276
FLOOR_MA, CAP_MA, SLEW_MA = 250.0, 1800.0, 200.0


def _short(experiment: int, trials: int, seed: int = 0, subsample: int = 4) -> experiments.Setup:
    """The switch demonstration played 4x faster in 100 ticks; six rollouts a trial, one evaluation."""
    return experiments.variable_impedance(
        experiment, seed=seed, trials=trials, subsample=subsample, rollouts=6, eval_rollouts=1, hold_ticks=12
    )


class WireSniffer:
    """Opens a passive node on every bus of each episode's fresh channels and keeps its frames."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.buses: list[object] = []
        real = episode_api.fresh_channels

        def fresh(config, tag="ep"):  # type: ignore[no-untyped-def]
            cfg = real(config, tag)
            self.buses += [open_bus(b.address) for b in cfg.buses if b.kind == "can"]
            return cfg

        monkeypatch.setattr(episode_api, "fresh_channels", fresh)

    def torques_ma(self) -> list[list[float]]:
        """Per episode, every Set_Input_Torque on the wire (mA), in send order per node."""
        episodes = []
        for bus in self.buses:
            per_node: dict[int, list[float]] = {}
            while (msg := bus.recv(0)) is not None:  # type: ignore[attr-defined]
                node, cmd = cs.split_id(msg.arbitration_id)
                if cmd == cs.Cmd.SET_INPUT_TORQUE:
                    decoded = cs.decode(msg.arbitration_id, bytes(msg.data))
                    assert isinstance(decoded, cs.Decoded)
                    per_node.setdefault(node, []).append(decoded.msg.input_torque / KT_NM_PER_A * 1000.0)
            bus.shutdown()  # type: ignore[attr-defined]
            episodes.append(per_node)
        return [t for ep in episodes for t in ep.values()]


def test_a_short_run_lowers_the_cost_with_every_torque_on_the_wire_inside_the_limits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sniffer = WireSniffer(monkeypatch)
    setup = _short(2, trials=3)
    report = run.train(setup, backend="local")
    curve = report.result.curve
    assert [r.trial for r in curve] == [0, 3]
    assert curve[-1].mean < 0.97 * curve[0].mean
    streams = sniffer.torques_ma()
    assert len(streams) == 6 * (3 * 6 + 2 * 1) + 6  # six nodes, every rollout, and the warm-up episode
    for stream in streams:
        ma = np.array(stream)
        assert ma.min() >= FLOOR_MA - 1e-3 and ma.max() <= CAP_MA + 1e-3
        step = np.diff(ma)
        # The slew limit holds while running; the shutdown's return to the floor (the safe command) is a drop.
        jumps = np.flatnonzero(np.abs(step) > SLEW_MA + 1e-3)
        assert np.allclose(ma[jumps + 1], FLOOR_MA, atol=1e-3) and (step[jumps] < 0).all()
    assert max(max(s) for s in streams) > 600.0  # the learner did push


def test_a_rollout_is_the_policy_file_the_daemon_loads_and_its_costs_come_off_the_task_board() -> None:
    setup = _short(1, trials=1)
    worker = finger_rollout.EpisodeRollout(setup.rig_task)
    body = schedule.encode_payload(setup.initial)
    bundle = unpack_bundle(worker.bundle(schedule.KIND, body))
    assert bundle.manifest.kind == "schedule" and bundle.payload == body
    assert bundle.manifest.envelope == {"floor_ma": 250.0, "cap_ma": 1800.0}
    task = RolloutTask(schedule.KIND, body, 7, 0, 0, False)
    a, b = worker(task), worker(task)
    np.testing.assert_array_equal(a.state_cost, b.state_cost)  # the same seed, the same episode
    x = a.trace["switch_m"]
    assert len(x) == 100 and not a.trace["faulted"].any()
    np.testing.assert_allclose(a.state_cost, 20000.0 * x)
    assert a.terminal_cost == pytest.approx(300.0 * 20000.0 * x[-1])
    c = worker(replace(task, seed=8))
    assert not np.array_equal(c.state_cost, a.state_cost)  # another seed, other encoder noise


def test_a_faulted_rollout_scores_the_rest_of_its_ticks_at_home() -> None:
    setup = _short(2, trials=1)
    worker = finger_rollout.EpisodeRollout(setup.rig_task)
    # References 40 mm short on both flexors drive them past the −30 mm excursion window: SAFE.
    reference = setup.initial.reference_m.copy()
    reference[30:, :2] = -0.040
    gains = setup.initial.gain_ma_per_mm.copy()
    gains[30:, :2] = 1800.0
    body = schedule.encode_payload(schedule.SchedulePayload(gains, reference))
    r = worker(RolloutTask(schedule.KIND, body, 1, 0, 0, False))
    faulted = r.trace["faulted"]
    assert faulted.any() and not faulted[:30].any()
    x = r.trace["switch_m"]
    np.testing.assert_array_equal(x[faulted], x[0])


@pytest.fixture(scope="module")
def local_run() -> pi2.TrainingResult:
    return run.train(_short(2, trials=1, seed=5, subsample=8), backend="local").result


def _same(a: pi2.TrainingResult, b: pi2.TrainingResult) -> None:
    np.testing.assert_array_equal(a.payload.gain_ma_per_mm, b.payload.gain_ma_per_mm)
    np.testing.assert_array_equal(a.payload.reference_m, b.payload.reference_m)
    assert [r.costs for r in a.curve] == [r.costs for r in b.curve]


def test_the_process_pool_gives_the_local_run(local_run: pi2.TrainingResult) -> None:
    _same(local_run, run.train(_short(2, trials=1, seed=5, subsample=8), backend="process", workers=2).result)


def test_ray_gives_the_local_run(local_run: pi2.TrainingResult) -> None:
    _same(local_run, run.train(_short(2, trials=1, seed=5, subsample=8), backend="ray", workers=2).result)


def test_the_policy_file_carries_its_provenance(local_run: pi2.TrainingResult) -> None:
    setup = _short(2, trials=1, seed=5, subsample=8)
    report = run.RunReport(setup, local_run, "local", 1, 1.0, 1.0, (0.0, 0.0, 0.0))
    manifest = unpack_bundle(run.policy_file(report)).manifest
    prov = manifest.provenance
    assert prov["algorithm"] == pi2.ALGORITHM and prov["seed"] == 5
    assert prov["hyperparameters"]["sigma_gain"] == 50.0 and prov["hyperparameters"]["alpha"] == 180.0
    assert prov["demonstration_sha256"] == setup.demonstration_sha256
    assert prov["rollouts"] == local_run.rollouts and manifest.kind == "schedule"


def test_every_backend_runs_a_rollout_on_its_own_emulator() -> None:
    setup = _short(1, trials=1, subsample=8)
    task = RolloutTask(schedule.KIND, schedule.encode_payload(setup.initial), 3, 0, 0, False)
    with make_backend(
        "process", workers=2, initializer=finger_rollout.init_worker, initargs=(setup.rig_task,)
    ) as pool:
        remote = pool.map(finger_rollout.run_in_worker, [task, task])
    here = finger_rollout.EpisodeRollout(setup.rig_task)(task)
    for r in remote:
        np.testing.assert_array_equal(r.state_cost, here.state_cost)
