"""The `onnx` kind and the exporter: ONNX matches torch, the executor picks torch's arg-max on the
normalised observation, writes the chosen channel only, and refuses payloads that do not fit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from bundles import default_bytes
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


def test_a_nan_observation_never_reaches_the_network() -> None:
    """Choice 0 fires biceps here, so a NaN that reached the network (whose every score is then NaN,
    and arg-max of NaNs is 0) would stimulate; the bound input keeps the last finite observation."""
    payload = OnnxPayload(
        onnx=to_onnx(softmax_policy(_actor()), 3),
        obs_mean=tuple(MEAN),
        obs_std=tuple(STD),
        discrete=DiscreteStim("probabilities", ("biceps", "none", "triceps"), CURRENT, WIDTH),
    )
    policy = OnnxPolicy(CONTRACT, payload)
    firing = next(o for o in _observations(200) if policy.choose(o) != 1)  # a choice that stimulates
    out = np.zeros(len(ACTIONS))
    policy.step(firing, 0, out)
    assert out.any()
    seen = policy._x.copy()
    for bad in ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, -math.inf]):
        out[:] = 7.0
        policy.step(np.array(bad), 1, out)
        np.testing.assert_array_equal(out, 0.0)
        np.testing.assert_array_equal(policy._x, seen)
    cont = OnnxPolicy(
        CONTRACT,
        OnnxPayload(
            onnx=to_onnx(nn.Linear(3, 4), 3, output_name="u"),
            obs_mean=tuple(MEAN),
            obs_std=tuple(STD),
            mode="continuous",
            continuous=ContinuousMap((1.0,) * 4, (5.0,) * 4, (1.0,) * 4, (9.0,) * 4),
        ),
    )
    out[:] = 7.0
    cont.step(np.array([math.nan, 0.0, 0.0]), 0, out)
    np.testing.assert_array_equal(out, 0.0)  # nothing, not the clip's floor of 1


def index_model(value: float, n: int = 1) -> bytes:
    """An index output (int64, n values) that is always `value`, whatever the observation."""
    from onnx import TensorProto, helper, numpy_helper

    nodes = [
        helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=1),
        helper.make_node("Mul", ["s", "zero"], ["z"]),
        helper.make_node("Add", ["z", "k"], ["f"]),
        helper.make_node("Reshape", ["f", "shape"], ["r"]),
        helper.make_node("Cast", ["r"], ["index"], to=TensorProto.INT64),
    ]
    inits = [
        numpy_helper.from_array(np.zeros((1, 1), np.float32), "zero"),
        numpy_helper.from_array(np.full((1, n), value, np.float32), "k"),
        numpy_helper.from_array(np.array([n], np.int64), "shape"),
    ]
    graph = helper.make_graph(
        nodes,
        "index",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 3])],
        [helper.make_tensor_value_info("index", TensorProto.INT64, [n])],
        inits,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


@pytest.mark.parametrize(
    ("value", "expected"), [(-1, [0, 0, 0, 0]), (3, [0, 0, 0, 0]), (2, [0, 0, 10.0, 350.0])]
)
def test_an_index_outside_the_choices_stimulates_nothing(value: int, expected: list[float]) -> None:
    """−1 must not wrap to the last choice (triceps), nor 3 run past the end."""
    stim = DiscreteStim("index", ("none", "biceps", "triceps"), CURRENT, WIDTH)
    policy = OnnxPolicy(CONTRACT, OnnxPayload(index_model(value), tuple(MEAN), tuple(STD), discrete=stim))
    out = np.full(len(ACTIONS), 7.0)
    policy.step(MEAN, 0, out)
    assert out.tolist() == expected
    assert policy.choose(MEAN) == (value if 0 <= value < 3 else -1)


def test_input_and_output_sizes_must_fit_the_contract() -> None:
    stim = DiscreteStim("probabilities", ("none", "biceps", "triceps"), CURRENT, WIDTH)
    four_in = to_onnx(nn.Linear(4, 3), 4)
    with pytest.raises(OnnxPolicyError, match=r"input obs is tensor\(float\) \['batch', 4\]; need float × 3"):
        OnnxPolicy(CONTRACT, OnnxPayload(four_in, tuple(MEAN), tuple(STD), discrete=stim))
    four_scores = to_onnx(nn.Linear(3, 4), 3)
    with pytest.raises(OnnxPolicyError, match="4 scores for 3 choices"):
        OnnxPolicy(CONTRACT, OnnxPayload(four_scores, tuple(MEAN), tuple(STD), discrete=stim))
    index = DiscreteStim("index", ("none", "biceps", "triceps"), CURRENT, WIDTH)
    with pytest.raises(OnnxPolicyError, match="an index output must hold one value, has 2"):
        OnnxPolicy(CONTRACT, OnnxPayload(index_model(1, n=2), tuple(MEAN), tuple(STD), discrete=index))
    three_out = OnnxPayload(
        to_onnx(nn.Linear(3, 3), 3, output_name="u"),
        tuple(MEAN),
        tuple(STD),
        mode="continuous",
        continuous=ContinuousMap((1.0,) * 3, (0.0,) * 3, (0.0,) * 3, (1.0,) * 3),
    )
    with pytest.raises(OnnxPolicyError, match="continuous output 3 and map 3 ≠ 4 actions"):
        OnnxPolicy(CONTRACT, three_out)
    four_map = replace(three_out, continuous=ContinuousMap((1.0,) * 4, (0.0,) * 4, (0.0,) * 4, (1.0,) * 4))
    with pytest.raises(OnnxPolicyError, match="continuous output 3 and map 4 ≠ 4 actions"):
        OnnxPolicy(CONTRACT, four_map)


def test_a_deeply_nested_payload_is_refused_with_its_reason() -> None:
    """msgpack's own error has no text: the refusal still says what is wrong."""
    from conftest import FINGER_CONFIG

    from spinal.firmware_host.config import load_config
    from spinal.firmware_host.policy_loader import PolicyRejected, load_policy

    b = unpack_bundle(default_bytes())
    nested = b"\x91" * 5000 + b"\x00"
    with pytest.raises(PolicyRejected) as err:
        load_policy(pack_bundle(b.manifest, nested), load_config(FINGER_CONFIG))
    assert str(err.value) == (
        "schedule payload rejected: nested deeper than msgpack decodes (more containers inside containers "
        "than its stack)"
    )
    from spinal.policies.bundle import error_reason

    assert error_reason(ValueError()) == "ValueError", "an error without text is named, never blank"
