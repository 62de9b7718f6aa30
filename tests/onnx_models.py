"""ONNX models built in the tests with the `onnx` package: slow FES policies (chains of n × n products
that every step must compute), and the FES policy files and executors around them."""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from spinal.policies.contract import Contract
from spinal.policies.fes_signals import ACTIONS, OBSERVATIONS, RATE_HZ, RIG
from spinal.policies.onnx_policy import DiscreteStim, OnnxPayload, OnnxPolicy
from spinal.tools.export.onnx_export import fes_discrete_policy

CURRENT = {"biceps": 8.0, "triceps": 9.0}
WIDTH = {"biceps": 250.0, "triceps": 350.0}
MEAN = (120.0, 0.0, 0.0)
STD = (10.0, 60.0, 1500.0)
CONTRACT = Contract(RIG, RATE_HZ, OBSERVATIONS, ACTIONS)
OPSET = 17


def model(
    nodes: list[onnx.NodeProto],
    inits: list[onnx.TensorProto],
    out: str = "probabilities",
    out_type: int = TensorProto.FLOAT,
    out_shape: list[int] | None = None,
    n_obs: int = 3,
    opset: int = OPSET,
) -> bytes:
    """A one-input graph over `nodes`, its input `obs` (batch, n_obs)."""
    g = helper.make_graph(
        nodes,
        "test",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", n_obs])],
        [helper.make_tensor_value_info(out, out_type, out_shape or [1, 3])],
        inits,
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 8
    return m.SerializeToString()


def chain(products: int, n: int = 512, choice: int = 1) -> bytes:
    """Probabilities over {none, biceps, triceps} that always pick `choice`, after `products` n × n matrix
    products that depend on the observation (so nothing is folded at load): y₀ = W · Σobs, yᵢ₊₁ = yᵢ W."""
    w = np.full((n, n), 1.0 / n, dtype=np.float32)
    p = np.full((1, 3), 0.1, dtype=np.float32)
    p[0, choice] = 0.8
    nodes = [
        helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=1),
        helper.make_node("Mul", ["W", "s"], ["y0"]),
    ]
    nodes += [helper.make_node("MatMul", [f"y{i}", "W"], [f"y{i + 1}"]) for i in range(products)]
    nodes += [
        helper.make_node("ReduceMean", [f"y{products}"], ["z"], keepdims=1),
        helper.make_node("Mul", ["z", "zero"], ["z0"]),
        helper.make_node("Add", ["z0", "P"], ["probabilities"]),
    ]
    inits = [
        numpy_helper.from_array(w, "W"),
        numpy_helper.from_array(np.zeros((1, 3), np.float32), "zero"),
        numpy_helper.from_array(p, "P"),
    ]
    return model(nodes, inits)


def one_product(n: int = 2048, choice: int = 1) -> bytes:
    """Like `chain`, but the work is one node, y = W W + Σobs (a Gemm whose bias depends on the
    observation, so nothing is folded at load), started at once: no abort between nodes can cut it short."""
    w = np.full((n, n), 1.0 / n, dtype=np.float32)
    p = np.full((1, 3), 0.1, dtype=np.float32)
    p[0, choice] = 0.8
    nodes = [
        helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=1),
        helper.make_node("Gemm", ["W", "W", "s"], ["y"]),
        helper.make_node("ReduceMean", ["y"], ["z"], keepdims=1),
        helper.make_node("Mul", ["z", "zero"], ["z0"]),
        helper.make_node("Add", ["z0", "P"], ["probabilities"]),
    ]
    inits = [
        numpy_helper.from_array(w, "W"),
        numpy_helper.from_array(np.zeros((1, 3), np.float32), "zero"),
        numpy_helper.from_array(p, "P"),
    ]
    return model(nodes, inits)


def weights(n: int) -> bytes:
    """Probabilities that pick biceps, after one scaling of n × n weights by Σobs: n² floats held, little
    work done."""
    w = np.full((n, n), 1.0 / n, dtype=np.float32)
    nodes = [
        helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=1),
        helper.make_node("Mul", ["W", "s"], ["y"]),
        helper.make_node("ReduceMean", ["y"], ["z"], keepdims=1),
        helper.make_node("Add", ["z", "P"], ["probabilities"]),
    ]
    p = np.array([[0.1, 0.8, 0.1]], dtype=np.float32)
    return model(nodes, [numpy_helper.from_array(w, "W"), numpy_helper.from_array(p, "P")])


def many_nodes(k: int = 4000) -> bytes:
    """Probabilities that pick biceps after k additions on (1, 3): cheap to run, slow to load (onnxruntime
    builds and optimises a graph of k nodes, twice at verification: about a second here)."""
    nodes = [helper.make_node("Identity", ["obs"], ["x0"])]
    nodes += [helper.make_node("Add", [f"x{i}", "one"], [f"x{i + 1}"]) for i in range(k)]
    nodes += [
        helper.make_node("ReduceMean", [f"x{k}"], ["z"], keepdims=1),
        helper.make_node("Add", ["z", "P"], ["probabilities"]),
    ]
    p = np.array([[0.1, 0.8, 0.1]], dtype=np.float32)
    return model(
        nodes, [numpy_helper.from_array(np.ones((1, 3), np.float32), "one"), numpy_helper.from_array(p, "P")]
    )


def payload(onnx_bytes: bytes) -> OnnxPayload:
    return OnnxPayload(
        onnx=onnx_bytes,
        obs_mean=MEAN,
        obs_std=STD,
        input="obs",
        output="probabilities",
        discrete=DiscreteStim("probabilities", ("none", "biceps", "triceps"), CURRENT, WIDTH),
    )


def policy_file(onnx_bytes: bytes, name: str = "slow") -> bytes:
    """An unsigned FES policy file for the model (the exporter's own layout)."""
    return fes_discrete_policy(
        onnx_bytes, np.array(MEAN), np.array(STD), CURRENT, WIDTH, name, {"trainer": "test"}
    )


def executor(onnx_bytes: bytes) -> OnnxPolicy:
    return OnnxPolicy(CONTRACT, payload(onnx_bytes))
