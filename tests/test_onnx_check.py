"""A model is read at the protobuf level before onnxruntime sees it, and refused with one line naming the
node or tensor when it would allocate or compute more than a policy may: tiny files that ask for
gigabytes (ConstantOfShape, Expand, Tile, Range, a Concat chain doubling a tensor), data held outside
the file, operators beyond feed-forward networks, shapes known only at run time."""

from __future__ import annotations

import resource

import numpy as np
import onnx
import pytest
from fes_lockstep_util import fes_config
from onnx import TensorProto, helper, numpy_helper
from onnx_models import chain, model, policy_file
from torch import nn

from spinal.firmware_host.policy_loader import PolicyRejected, load_for_rig
from spinal.policies import onnx_check
from spinal.policies.onnx_check import MAX_TENSOR_ELEMENTS, OnnxModelRefused, check_model
from spinal.tools.export.onnx_export import softmax_policy, to_onnx
from spinal.tools.train.ppo import mlp


def const(name: str, values: list[int]) -> onnx.NodeProto:
    return helper.make_node(
        "Constant", [], [name], value=numpy_helper.from_array(np.array(values, dtype=np.int64))
    )


def out_of(nodes: list[onnx.NodeProto], last: str, inits: list[onnx.TensorProto] | None = None) -> bytes:
    """`nodes`, then probabilities (1, 3) = ReduceMean(last) + 0: the bomb feeds the output."""
    tail = [
        helper.make_node("ReduceMean", [last], ["m"], keepdims=0),
        helper.make_node("Add", ["m", "zero"], ["probabilities"]),
    ]
    return model(
        nodes + tail, [numpy_helper.from_array(np.zeros((1, 3), np.float32), "zero"), *(inits or [])]
    )


BOMBS = {
    "constant-of-shape": (
        out_of(
            [const("shape", [1 << 15, 1 << 15]), helper.make_node("ConstantOfShape", ["shape"], ["big"])],
            "big",
        ),
        "node 1 (ConstantOfShape): a tensor of shape [32768, 32768] (1073741824 elements), over the",
    ),
    "expand": (
        out_of(
            [const("shape", [1 << 20, 1 << 12, 3]), helper.make_node("Expand", ["obs", "shape"], ["big"])],
            "big",
        ),
        "node 1 (Expand): a tensor of shape [1048576, 4096, 3]",
    ),
    "tile": (
        out_of(
            [const("reps", [1 << 20, 1 << 10]), helper.make_node("Tile", ["obs", "reps"], ["big"])], "big"
        ),
        "over the 4194304 cap",
    ),
    "concat-doubling": (
        out_of(
            [const("shape", [1024, 3]), helper.make_node("Expand", ["obs", "shape"], ["x0"])]
            + [helper.make_node("Concat", [f"x{i}", f"x{i}"], [f"x{i + 1}"], axis=0) for i in range(24)],
            "x24",
        ),
        "(Concat) output x",
    ),
    "range": (
        out_of(
            [
                helper.make_node("Constant", [], ["a"], value_float=0.0),
                helper.make_node("Constant", [], ["b"], value_float=1e9),
                helper.make_node("Constant", [], ["d"], value_float=1.0),
                helper.make_node("Range", ["a", "b", "d"], ["big"]),
            ],
            "big",
        ),
        "node 3 (Range): a tensor of shape [1000000000]",
    ),
    "declared-initializer": (
        out_of(
            [helper.make_node("Add", ["obs", "W"], ["y"])],
            "y",
            [TensorProto(name="W", data_type=TensorProto.FLOAT, dims=[1 << 16, 1 << 16])],
        ),
        "initializer W: 4294967296 elements [65536, 65536], over the 4194304 cap",
    ),
}


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_a_tiny_file_that_asks_for_gigabytes_is_refused_before_onnxruntime_sees_it(name: str) -> None:
    data, words = BOMBS[name]
    assert len(data) < 1300, "a file the size of the issue's 1,225 bytes"
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(OnnxModelRefused) as err:
        check_model(data)
    assert words in str(err.value) and "\n" not in str(err.value)
    # Through the loader, as the daemon and the verification worker see it: one line, nothing allocated.
    cfg = fes_config()
    with pytest.raises(PolicyRejected) as err:
        load_for_rig(policy_file(data), cfg.rig(), cfg.loop.base_hz)
    assert str(err.value).startswith("onnx payload rejected: model refused: ") and words in str(err.value)
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kib < 64 * 1024


def refusal(data: bytes) -> str:
    with pytest.raises(OnnxModelRefused) as err:
        check_model(data)
    return str(err.value)


def test_what_is_not_a_feed_forward_network_held_in_the_file_is_refused() -> None:
    loop_body = helper.make_graph([], "body", [], [])
    looped = out_of(
        [
            helper.make_node("Constant", [], ["n"], value=numpy_helper.from_array(np.array(10**9, np.int64))),
            helper.make_node("Loop", ["n", ""], [], body=loop_body),
            helper.make_node("Identity", ["obs"], ["y"]),
        ],
        "y",
    )
    assert "node 1 (Loop): operator Loop is not allowed" in refusal(looped)
    custom = out_of([helper.make_node("Foo", ["obs"], ["y"], domain="com.example")], "y")
    assert "operator com.example.Foo is not allowed" in refusal(custom)
    m = onnx.load_from_string(chain(1, n=8))
    m.opset_import.append(helper.make_opsetid("com.example", 1))
    assert "operator domains ['com.example'] are not allowed" in refusal(m.SerializeToString())
    m = onnx.load_from_string(chain(1, n=8))
    m.opset_import[0].version = 7
    assert "opset 7 is not one of 9..23" in refusal(m.SerializeToString())
    m = onnx.load_from_string(chain(1, n=8))
    w = m.graph.initializer[0]
    w.ClearField("raw_data")
    w.data_location = TensorProto.EXTERNAL
    w.external_data.add(key="location", value="/etc/passwd")
    assert "initializer W: data outside the model file is not allowed" in refusal(m.SerializeToString())
    m = onnx.load_from_string(chain(1, n=8))
    m.graph.input.append(helper.make_tensor_value_info("other", TensorProto.FLOAT, [1, 3]))
    assert "need exactly one input, model has ['obs', 'other']" in refusal(m.SerializeToString())
    runtime_shape = out_of(
        [
            helper.make_node("Cast", ["obs"], ["i"], to=TensorProto.INT64),
            helper.make_node("Reshape", ["obs", "i"], ["y"]),
        ],
        "y",
    )
    assert "node 1 (Reshape): its shape is computed at run time" in refusal(runtime_shape)
    assert "not an ONNX model: the protobuf does not parse" in refusal(b"\x0a\xff\xff\xff\xff\x0f")


def test_work_and_total_size_are_capped() -> None:
    assert "a step needs over 1074 MFLOP" in refusal(chain(4))  # four 512 × 512 products
    wide = out_of(
        [const("shape", [2048, 2048])]
        + [helper.make_node("ConstantOfShape", ["shape"], [f"c{i}"]) for i in range(5)]
        + [helper.make_node("Sum", [f"c{i}" for i in range(5)], ["s"])],
        "s",
    )
    assert "the model's tensors reach" in refusal(wide) and "over the 16777216 cap" in refusal(wide)
    assert check_model(chain(3)).flop < onnx_check.MAX_STEP_FLOP


def test_the_exported_networks_pass_with_their_shapes_worked_out() -> None:
    softmax = check_model(to_onnx(softmax_policy(mlp((3, 26, 26, 3), 1.0)), 3))
    assert softmax.input_shape == (1, 3) and softmax.outputs == {"probabilities": (1, (1, 3))}
    linear = check_model(to_onnx(nn.Linear(3, 4), 3, output_name="u"))
    assert linear.outputs == {"u": (1, (1, 4))} and linear.flop == 2 * 3 * 4 + 4
    report = check_model(chain(2, n=64))
    assert report.outputs["probabilities"] == (1, (1, 3)) and report.elements > 3 * 64 * 64
    assert MAX_TENSOR_ELEMENTS == 1 << 22


def test_the_messages_read_are_onnxs_own_field_for_field() -> None:
    """The protobuf subset declared in onnx_check has onnx.proto's field numbers (the `onnx` package is
    a test dependency: its generated descriptors are the reference)."""
    from onnx import onnx_ml_pb2 as pb

    reference = {
        "ModelProto": pb.ModelProto,
        "OperatorSetIdProto": pb.OperatorSetIdProto,
        "GraphProto": pb.GraphProto,
        "NodeProto": pb.NodeProto,
        "AttributeProto": pb.AttributeProto,
        "TensorProto": pb.TensorProto,
        "ValueInfoProto": pb.ValueInfoProto,
        "TypeProto": pb.TypeProto,
        "TypeProtoTensor": pb.TypeProto.Tensor,
        "TensorShapeProto": pb.TensorShapeProto,
        "Dimension": pb.TensorShapeProto.Dimension,
    }
    for message, fields in onnx_check.SCHEMA.items():
        theirs = reference[message].DESCRIPTOR.fields_by_name
        for name, number, _, repeated in fields:
            assert theirs[name].number == number, (message, name)
            assert theirs[name].is_repeated == repeated, (message, name)
