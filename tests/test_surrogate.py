"""The ANN surrogate: its file round-trips, the folded numpy forward equals the network (in both forms),
the held-out MSE is reported per output, and the open-loop error over the horizon, the one PPO meets,
is measured and falls from the absolute form to the increment to the refined one."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from fes_synthetic import Subject, SyntheticElbow, acquire, small_surrogate

from spinal.tools.sysid.surrogate import (
    INPUTS,
    OUTPUTS,
    Surrogate,
    SurrogateConfig,
    fit_surrogate,
    rollout_error,
    transitions,
)


def test_file_round_trip(tmp_path) -> None:
    model = small_surrogate()
    path = tmp_path / "s1.surrogate"
    model.save(path)
    back = Surrogate.load(path)
    x = np.random.default_rng(0).standard_normal((20, 8)) * model.in_std + model.in_mean
    np.testing.assert_array_equal(back.predict(x), model.predict(x))
    assert back.config == model.config and back.heldout_mse == model.heldout_mse
    assert back.data_sha256 == model.data_sha256 and len(back.data_sha256) == 64
    doc = msgpack.unpackb(path.read_bytes(), raw=False)
    assert (doc["format"], doc["inputs"], doc["outputs"]) == (
        "spinal-fes-surrogate",
        list(INPUTS),
        list(OUTPUTS),
    )
    doc["outputs"] = ["phi_deg"]
    with pytest.raises(ValueError, match="surrogate signals"):
        Surrogate.from_bytes(msgpack.packb(doc, use_bin_type=True))


def test_folded_forward_is_the_scaled_network() -> None:
    m = small_surrogate()
    x = np.random.default_rng(1).standard_normal((5, 8)) * m.in_std + m.in_mean
    by_hand = np.tanh(((x - m.in_mean) / m.in_std) @ m.w1 + m.b1) @ m.w2 + m.b2
    present = x[:, :3] if m.target == "increment" else 0.0
    np.testing.assert_allclose(
        m.predict(x), by_hand * m.out_std + m.out_mean + present, rtol=1e-10, atol=1e-9
    )
    assert m.w1.shape == (8, 13) and m.w2.shape == (13, 3)  # the papers' 13 tanh units


def test_heldout_mse_per_output_beats_predicting_the_present_state() -> None:
    """The next angle is mostly the present one; the network must do better than that on held-out data."""
    m = small_surrogate()
    assert set(m.heldout_mse) == set(OUTPUTS) == set(m.heldout_mse_scaled)
    states, actions = acquire(Subject(), 2000, seed=9)
    x, y = transitions(states, actions, episode=50)
    persistence = ((x[:, :3] - y) ** 2).mean(axis=0)
    ours = ((m.predict(x) - y) ** 2).mean(axis=0)
    assert (ours < persistence).all()


def _repetitions(n: int, steps: int = 50, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """`n` repetitions of `steps` from rest on the synthetic arm under random pulse trains (one channel
    per repetition, a random rate), as the acquisition records them: states (n, steps + 1, 3), codes."""
    rng = np.random.default_rng(seed)
    channel = rng.integers(1, 3, size=n)
    rate = rng.uniform(0.2, 1.0, size=n)
    codes = np.where(rng.random((n, steps)) < rate[:, None], channel[:, None], 0)
    arm = SyntheticElbow(Subject(), n, seed)
    states = np.empty((n, steps + 1, 3))
    states[:, 0] = arm.reset()
    for t in range(steps):
        states[:, t + 1] = arm.step_discrete(codes[:, t])
    return states, codes


@pytest.fixture(scope="module")
def synthetic_forms() -> dict[str, Surrogate]:
    states, codes = _repetitions(200)
    quick = {"epochs": 30, "batch_size": 256, "rollout_epochs": 15, "rollout_learning_rate": 2e-3}
    return {
        "absolute": fit_surrogate(
            states, codes, SurrogateConfig(target="absolute", **{**quick, "rollout_epochs": 0})
        ),
        "increment": fit_surrogate(states, codes, SurrogateConfig(**{**quick, "rollout_epochs": 0})),
        "refined": fit_surrogate(states, codes, SurrogateConfig(**quick)),
    }


def test_the_increment_form_adds_the_network_to_the_present_state() -> None:
    m = small_surrogate()
    assert m.target == "increment"
    x = np.random.default_rng(2).standard_normal((5, 8)) * m.in_std + m.in_mean
    net = (np.tanh(((x - m.in_mean) / m.in_std) @ m.w1 + m.b1) @ m.w2 + m.b2) * m.out_std + m.out_mean
    np.testing.assert_allclose(m.predict(x), x[:, :3] + net, rtol=1e-10, atol=1e-9)


def test_a_version_1_file_is_the_absolute_form() -> None:
    doc = msgpack.unpackb(small_surrogate().to_bytes(), raw=False)
    doc["version"] = 1
    del doc["target"]
    old = Surrogate.from_bytes(msgpack.packb(doc, use_bin_type=True))
    assert old.target == "absolute"
    x = np.zeros((1, 8)) + old.in_mean
    net = (np.tanh(((x - old.in_mean) / old.in_std) @ old.w1 + old.b1) @ old.w2 + old.b2) * old.out_std
    np.testing.assert_allclose(old.predict(x), net + old.out_mean, rtol=1e-10)


def test_rollout_error_by_hand_on_a_model_that_predicts_no_change() -> None:
    """Zero output weights in the increment form: every state stays the start; the errors are the data's."""
    m = small_surrogate()
    still = Surrogate(
        m.w1, m.b1, np.zeros_like(m.w2), np.zeros(3), m.in_mean, m.in_std, np.zeros(3), m.out_std
    )
    states, codes = _repetitions(6, steps=20, seed=3)
    r = rollout_error(still, states, codes)
    err = states[:, 1:] - states[:, :1]
    assert (r["repetitions"], r["horizon"]) == (6, 20)
    assert r["phi_rmse_deg"] == pytest.approx(np.sqrt((err[..., 0] ** 2).mean()))
    assert r["phidot_rmse_deg_s"] == pytest.approx(np.sqrt((err[..., 1] ** 2).mean()))
    assert r["final_error_mean_deg"] == pytest.approx(-err[:, -1, 0].mean())
    assert r["displacement_surrogate_deg"] == 0.0
    assert r["displacement_rig_deg"] == pytest.approx(err[:, -1, 0].mean())


def test_open_loop_error_increment_beats_absolute_and_the_refinement_beats_both(synthetic_forms) -> None:
    """The bias one-step MSE cannot show: over 50 ticks open loop on held-out repetitions."""
    rmse = {k: m.heldout_rollout["phi_rmse_deg"] for k, m in synthetic_forms.items()}
    assert rmse["increment"] < 0.8 * rmse["absolute"]
    assert rmse["refined"] < 0.9 * rmse["increment"]
    for m in synthetic_forms.values():
        assert m.heldout_rollout["repetitions"] == 40 and m.heldout_rollout["horizon"] == 50
    # The refinement is scored on the repetitions it never saw, as the one-step fit is.
    states, codes = _repetitions(200)
    again = rollout_error(synthetic_forms["refined"], states[160:], codes[160:])
    assert again == synthetic_forms["refined"].heldout_rollout


def test_fit_surrogate_is_one_seed_one_result_and_round_trips(synthetic_forms, tmp_path) -> None:
    states, codes = _repetitions(60, seed=5)
    cfg = SurrogateConfig(epochs=3, rollout_epochs=2, seed=4)
    a, b = fit_surrogate(states, codes, cfg), fit_surrogate(states, codes, cfg)
    assert a.to_bytes() == b.to_bytes()
    model = synthetic_forms["refined"]
    model.save(tmp_path / "s.msgpack")
    back = Surrogate.load(tmp_path / "s.msgpack")
    assert back.heldout_rollout == model.heldout_rollout and back.target == "increment"
