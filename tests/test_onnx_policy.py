"""The `onnx` kind and the exporter: ONNX matches torch, the executor picks torch's arg-max on the
normalised observation, writes the chosen channel only, and refuses payloads that do not fit."""

from __future__ import annotations

import math

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from torch import nn

from spinal.policies.bundle import BundleError, Manifest, pack_bundle, unpack_bundle
from spinal.policies.contract import Contract
from spinal.policies.fes_signals import ACTIONS, OBSERVATIONS, RATE_HZ, RIG
from spinal.policies.kinds import build_policy
from spinal.policies.onnx_policy import (
    ContinuousMap,
    DiscreteStim,
    OnnxPayload,
    OnnxPolicy,
    OnnxPolicyError,
    decode_payload,
    encode_payload,
)
from spinal.tools.export.onnx_export import OPSET, fes_discrete_policy, softmax_policy, to_onnx
from spinal.tools.train.ppo import mlp

MEAN = np.array([95.0, 0.0, 0.0])
STD = np.array([12.0, 15.0, 60.0])
CURRENT = {"biceps": 8.0, "triceps": 10.0}
WIDTH = {"biceps": 350.0, "triceps": 350.0}
CONTRACT = Contract(RIG, RATE_HZ, OBSERVATIONS, ACTIONS)


def _actor(seed: int = 0) -> nn.Sequential:
    torch.manual_seed(seed)
    actor = mlp((3, 26, 26, 3), out_gain=3.0)  # a large output gain: confident, varied choices
    return actor.eval()


def _observations(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return MEAN + STD * rng.standard_normal((n, 3)) * 1.5


def test_export_matches_torch_and_declares_opset_17() -> None:
    net = softmax_policy(_actor())
    data = to_onnx(net, 3)
    model = onnx.load_from_string(data)
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= OPSET
    sess = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).standard_normal((64, 3)).astype(np.float32)
    (onnx_out,) = sess.run(None, {"obs": x})
    with torch.no_grad():
        torch_out = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(onnx_out, torch_out, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(onnx_out.sum(axis=1), 1.0, atol=1e-6)


def test_executor_takes_torchs_argmax_of_the_normalised_observation() -> None:
    actor = _actor()
    bundle = unpack_bundle(
        fes_discrete_policy(
            to_onnx(softmax_policy(actor), 3), MEAN, STD, CURRENT, WIDTH, "t", {"algorithm": "test"}
        )
    )
    policy = build_policy(bundle)
    assert isinstance(policy, OnnxPolicy)
    obs = _observations(300)
    with torch.no_grad():
        normalised = actor(torch.from_numpy(((obs - MEAN) / STD).astype(np.float32))).argmax(-1).numpy()
        raw = actor(torch.from_numpy(obs.astype(np.float32))).argmax(-1).numpy()
    assert len(set(normalised.tolist())) == 3  # every choice occurs, so the mapping is exercised
    assert (normalised != raw).mean() > 0.2  # normalisation changes the choice: the test can tell
    out = np.zeros(len(ACTIONS))
    for o, k in zip(obs, normalised, strict=True):
        policy.step(o, 0, out)
        expected = {0: [0, 0, 0, 0], 1: [8.0, 350.0, 0, 0], 2: [0, 0, 10.0, 350.0]}[int(k)]
        assert out.tolist() == expected


def test_manifest_names_signals_units_and_normalisation() -> None:
    m = unpack_bundle(
        fes_discrete_policy(to_onnx(softmax_policy(_actor()), 3), MEAN, STD, CURRENT, WIDTH, "t", {})
    ).manifest
    assert (m.rig, m.rate_hz, m.kind) == ("fes_elbow", 25.0, "onnx")
    assert [(s.name, s.unit) for s in m.observations] == [
        ("elbow.angle_deg", "deg"),
        ("elbow.velocity_deg_s", "deg/s"),
        ("elbow.acceleration_deg_s2", "deg/s^2"),
    ]
    assert [s.name for s in m.actions] == [
        "biceps.current_mA",
        "biceps.pulse_width_us",
        "triceps.current_mA",
        "triceps.pulse_width_us",
    ]
    norm = m.provenance["observation_normalisation"]
    assert [(n["name"], n["mean"], n["std"]) for n in norm] == [
        (s.name, float(a), float(b)) for s, a, b in zip(OBSERVATIONS, MEAN, STD, strict=True)
    ]


def test_one_thread_sequential_session_and_nan_stimulates_nothing() -> None:
    payload = OnnxPayload(
        onnx=to_onnx(softmax_policy(_actor()), 3),
        obs_mean=tuple(MEAN),
        obs_std=tuple(STD),
        discrete=DiscreteStim("probabilities", ("none", "biceps", "triceps"), CURRENT, WIDTH),
    )
    policy = OnnxPolicy(CONTRACT, decode_payload(encode_payload(payload)))
    opts = policy.session.get_session_options()
    assert (opts.intra_op_num_threads, opts.inter_op_num_threads) == (1, 1)
    assert opts.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    out = np.full(len(ACTIONS), 7.0)
    policy.step(np.array([math.nan, 0.0, 0.0]), 3, out)
    np.testing.assert_array_equal(out, 0.0)


def test_logit_output_and_continuous_mode() -> None:
    actor = _actor(2)
    logits = OnnxPayload(
        onnx=to_onnx(actor, 3, output_name="logits"),
        obs_mean=tuple(MEAN),
        obs_std=tuple(STD),
        output="logits",
        discrete=DiscreteStim("logits", ("none", "biceps", "triceps"), CURRENT, WIDTH),
    )
    policy = OnnxPolicy(CONTRACT, logits)
    obs = _observations(50, seed=5)
    with torch.no_grad():
        want = actor(torch.from_numpy(((obs - MEAN) / STD).astype(np.float32))).argmax(-1).numpy()
    assert [policy.choose(o) for o in obs] == want.tolist()

    torch.manual_seed(3)
    linear = nn.Linear(3, 4).eval()
    scale, offset = (10.0, 100.0, 10.0, 100.0), (5.0, 300.0, 5.0, 300.0)
    low, high = (0.0, 0.0, 0.0, 0.0), (12.0, 500.0, 12.0, 500.0)
    cont = OnnxPayload(
        onnx=to_onnx(linear, 3, output_name="u"),
        obs_mean=tuple(MEAN),
        obs_std=tuple(STD),
        mode="continuous",
        continuous=ContinuousMap(scale, offset, low, high),
    )
    policy = OnnxPolicy(CONTRACT, decode_payload(encode_payload(cont)))
    out = np.zeros(4)
    for o in obs[:10]:
        policy.step(o, 0, out)
        with torch.no_grad():
            y = linear(torch.from_numpy(((o - MEAN) / STD).astype(np.float32)[None])).numpy()[0]
        np.testing.assert_allclose(
            out, np.clip(y * scale + np.array(offset), low, high), rtol=1e-5, atol=1e-4
        )


def test_payloads_that_do_not_fit_are_refused() -> None:
    good = to_onnx(softmax_policy(_actor()), 3)
    stim = DiscreteStim("probabilities", ("none", "biceps", "triceps"), CURRENT, WIDTH)
    with pytest.raises(OnnxPolicyError, match="std > 0"):
        OnnxPayload(onnx=good, obs_mean=(0.0, 0.0, 0.0), obs_std=(1.0, 0.0, 1.0), discrete=stim)
    with pytest.raises(OnnxPolicyError, match="needs a current"):
        OnnxPayload(
            good, (0.0,) * 3, (1.0,) * 3, discrete=DiscreteStim("probabilities", ("none", "biceps"), {}, {})
        )
    with pytest.raises(OnnxPolicyError, match="2 choices"):
        two = DiscreteStim("probabilities", ("none", "biceps"), CURRENT, WIDTH)
        OnnxPolicy(CONTRACT, OnnxPayload(good, tuple(MEAN), tuple(STD), discrete=two))
    with pytest.raises(OnnxPolicyError, match="do not fit"):
        idx = DiscreteStim("index", ("none", "biceps", "triceps"), CURRENT, WIDTH)
        OnnxPolicy(CONTRACT, OnnxPayload(good, tuple(MEAN), tuple(STD), discrete=idx))
    with pytest.raises(OnnxPolicyError, match="2 entries for 3"):
        OnnxPolicy(CONTRACT, OnnxPayload(good, (0.0, 0.0), (1.0, 1.0), discrete=stim))
    manifest = Manifest("bad", "1", RIG, RATE_HZ, "onnx", OBSERVATIONS, ACTIONS)
    corrupt = encode_payload(OnnxPayload(b"not an onnx model", tuple(MEAN), tuple(STD), discrete=stim))
    with pytest.raises(BundleError, match="onnx payload rejected: model refused: not an ONNX model"):
        build_policy(unpack_bundle(pack_bundle(manifest, corrupt)))
