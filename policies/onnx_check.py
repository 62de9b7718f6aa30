"""What an ONNX model may allocate and compute, checked on its protobuf before onnxruntime sees it.

A model file of a kilobyte can ask onnxruntime for gigabytes (a `ConstantOfShape` of a large shape, an
`Expand`, a chain of `Concat`s doubling a tensor), and a policy's size caps bound only the file. So the
model is read here at the protobuf level (the `onnx` package is a training-side dependency; this uses
the protobuf runtime onnxruntime itself depends on, with the few ONNX messages it needs declared below),
and it loads only if:

- its operators are all in `ALLOWED_OPS` (the feed-forward networks the trainers export: no control
  flow, no subgraphs, no custom domains, no functions) and its opset is one `OPSETS` covers;
- every initializer and constant is a numeric tensor held in the file (no external data) and within
  `MAX_TENSOR_ELEMENTS`;
- with its one input at the shape the executor binds (any symbolic dimension fixed to 1), every
  intermediate tensor's shape follows at load time — shape arithmetic (`Shape` → `Gather` → `Concat` →
  `Reshape`, …) is evaluated on known values, and a shape that would depend on a value computed at run
  time is refused — each within `MAX_TENSOR_ELEMENTS`, all of them together within
  `MAX_TOTAL_ELEMENTS`, and the whole step within `MAX_STEP_FLOP` floating-point operations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

MAX_TENSOR_ELEMENTS = 1 << 22  # 16 MiB of float32: far above any policy network's widest layer
MAX_TOTAL_ELEMENTS = 1 << 24  # every initializer and intermediate together: 64 MiB of float32
MAX_STEP_FLOP = 1 << 30  # ~1 GFLOP a step: 5 ms to 1 s on one core, above any rig's budget either way
MAX_NODES = 4096
MAX_VALUE_ELEMENTS = 64  # small integer tensors (shapes, axes, indices) are evaluated at load
OPSETS = range(9, 24)

# TensorProto.DataType values this checker accepts, with their element size in bytes.
ELEMENT_BYTES = {1: 4, 6: 4, 7: 8, 9: 1, 10: 2, 11: 8}
TYPE_NAMES = {1: "float", 6: "int32", 7: "int64", 9: "bool", 10: "float16", 11: "double"}
_NUMPY = {1: np.float32, 6: np.int32, 7: np.int64, 9: np.bool_, 10: np.float16, 11: np.float64}
INT64, BOOL, FLOAT = 7, 9, 1

_UNARY = [
    "Identity",
    "Relu",
    "LeakyRelu",
    "Elu",
    "Selu",
    "Celu",
    "Tanh",
    "Sigmoid",
    "HardSigmoid",
    "HardSwish",
    "Softplus",
    "Softsign",
    "Mish",
    "Gelu",
    "Exp",
    "Log",
    "Abs",
    "Neg",
    "Sqrt",
    "Reciprocal",
    "Erf",
    "Floor",
    "Ceil",
    "Round",
    "Sign",
    "Sin",
    "Cos",
    "Not",
    "IsNaN",
    "IsInf",
    "Softmax",
    "LogSoftmax",
    "Hardmax",
    "ThresholdedRelu",
]
_BROADCAST = [
    "Add",
    "Sub",
    "Mul",
    "Div",
    "Pow",
    "PRelu",
    "Equal",
    "Less",
    "Greater",
    "LessOrEqual",
    "GreaterOrEqual",
    "And",
    "Or",
    "Xor",
    "Mod",
]
_VARIADIC = ["Max", "Min", "Sum", "Mean"]
_REDUCE = [
    "ReduceSum",
    "ReduceMean",
    "ReduceMax",
    "ReduceMin",
    "ReduceProd",
    "ReduceLogSumExp",
    "ReduceLogSum",
    "ReduceL1",
    "ReduceL2",
    "ReduceSumSquare",
]
_SHAPES = [
    "Cast",
    "Clip",
    "Where",
    "MatMul",
    "Gemm",
    "Flatten",
    "Reshape",
    "Squeeze",
    "Unsqueeze",
    "Transpose",
    "Concat",
    "Slice",
    "Gather",
    "GatherElements",
    "Shape",
    "Size",
    "Constant",
    "ConstantOfShape",
    "Expand",
    "Tile",
    "Range",
    "ArgMax",
    "ArgMin",
    "Dropout",
]
ALLOWED_OPS = frozenset(_UNARY + _BROADCAST + _VARIADIC + _REDUCE + _SHAPES)


class OnnxModelRefused(ValueError):
    """A model this daemon will not hand to onnxruntime; the message says which node or tensor, and why."""


# -- the ONNX messages read here (field numbers as in onnx/onnx.proto) -------------------------------

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {
    "int64": _F.TYPE_INT64,
    "int32": _F.TYPE_INT32,
    "uint64": _F.TYPE_UINT64,
    "float": _F.TYPE_FLOAT,
    "double": _F.TYPE_DOUBLE,
    "bytes": _F.TYPE_BYTES,
}
# message: (field, number, type, repeated); a type that is not a scalar is another message here.
SCHEMA: dict[str, tuple[tuple[str, int, str, bool], ...]] = {
    "ModelProto": (
        ("ir_version", 1, "int64", False),
        ("opset_import", 8, "OperatorSetIdProto", True),
        ("graph", 7, "GraphProto", False),
        ("training_info", 20, "bytes", True),
        ("functions", 25, "bytes", True),
    ),
    "OperatorSetIdProto": (("domain", 1, "bytes", False), ("version", 2, "int64", False)),
    "GraphProto": (
        ("node", 1, "NodeProto", True),
        ("initializer", 5, "TensorProto", True),
        ("sparse_initializer", 15, "bytes", True),
        ("input", 11, "ValueInfoProto", True),
        ("output", 12, "ValueInfoProto", True),
    ),
    "NodeProto": (
        ("input", 1, "bytes", True),
        ("output", 2, "bytes", True),
        ("name", 3, "bytes", False),
        ("op_type", 4, "bytes", False),
        ("domain", 7, "bytes", False),
        ("attribute", 5, "AttributeProto", True),
    ),
    "AttributeProto": (
        ("name", 1, "bytes", False),
        ("f", 2, "float", False),
        ("i", 3, "int64", False),
        ("s", 4, "bytes", False),
        ("t", 5, "TensorProto", False),
        ("g", 6, "bytes", False),
        ("floats", 7, "float", True),
        ("ints", 8, "int64", True),
        ("tensors", 10, "TensorProto", True),
        ("graphs", 11, "bytes", True),
        ("type", 20, "int32", False),
        ("ref_attr_name", 21, "bytes", False),
        ("sparse_tensor", 22, "bytes", False),
        ("sparse_tensors", 23, "bytes", True),
    ),
    "TensorProto": (
        ("dims", 1, "int64", True),
        ("data_type", 2, "int32", False),
        ("segment", 3, "bytes", False),
        ("float_data", 4, "float", True),
        ("int32_data", 5, "int32", True),
        ("string_data", 6, "bytes", True),
        ("int64_data", 7, "int64", True),
        ("name", 8, "bytes", False),
        ("raw_data", 9, "bytes", False),
        ("double_data", 10, "double", True),
        ("uint64_data", 11, "uint64", True),
        ("external_data", 13, "bytes", True),
        ("data_location", 14, "int32", False),
    ),
    "ValueInfoProto": (("name", 1, "bytes", False), ("type", 2, "TypeProto", False)),
    "TypeProto": (("tensor_type", 1, "TypeProtoTensor", False),),
    "TypeProtoTensor": (("elem_type", 1, "int32", False), ("shape", 2, "TensorShapeProto", False)),
    "TensorShapeProto": (("dim", 1, "Dimension", True),),
    "Dimension": (("dim_value", 1, "int64", False), ("dim_param", 2, "bytes", False)),
}


@cache
def _model_class() -> Any:
    """ModelProto's class, built once from SCHEMA in a private descriptor pool."""
    f = descriptor_pb2.FileDescriptorProto(name="spinal_onnx_subset.proto", package="spinal_onnx")
    for message, fields in SCHEMA.items():
        m = f.message_type.add(name=message)
        for name, number, kind, repeated in fields:
            field = m.field.add(name=name, number=number)
            field.label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
            if kind in _SCALARS:
                field.type = _SCALARS[kind]
            else:
                field.type = _F.TYPE_MESSAGE
                field.type_name = f".spinal_onnx.{kind}"
    pool = descriptor_pool.DescriptorPool()
    pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("spinal_onnx.ModelProto"))


# -- tensors as the checker tracks them ---------------------------------------------------------------


@dataclass(frozen=True)
class Info:
    """A tensor's element type and shape, and its values when it is small and known at load."""

    dtype: int
    shape: tuple[int, ...]
    value: np.ndarray | None = None

    @property
    def size(self) -> int:
        return math.prod(self.shape)


@dataclass(frozen=True)
class ModelReport:
    """What a model that passed asks for: its input and output shapes, its tensors and its work."""

    input: str
    input_shape: tuple[int, ...]
    outputs: dict[str, tuple[int, tuple[int, ...]]]
    nodes: int
    elements: int
    flop: int


def _text(raw: bytes) -> str:
    return raw.decode("utf-8", "replace")


def _decode_tensor(t: Any, where: str) -> Info:
    """An initializer or constant: numeric, held in the file, within the element cap."""
    dtype = int(t.data_type)
    if dtype not in ELEMENT_BYTES:
        raise OnnxModelRefused(f"{where}: element type {dtype} is not one of {sorted(TYPE_NAMES.values())}")
    if t.data_location == 1 or len(t.external_data) or t.HasField("segment"):
        raise OnnxModelRefused(f"{where}: data outside the model file is not allowed")
    dims = tuple(int(d) for d in t.dims)
    if any(d < 0 for d in dims):
        raise OnnxModelRefused(f"{where}: negative dimension in {list(dims)}")
    n = math.prod(dims)
    if n > MAX_TENSOR_ELEMENTS:
        raise OnnxModelRefused(f"{where}: {n} elements {list(dims)}, over the {MAX_TENSOR_ELEMENTS} cap")
    if t.HasField("raw_data"):
        if len(t.raw_data) != n * ELEMENT_BYTES[dtype]:
            raise OnnxModelRefused(
                f"{where}: {len(t.raw_data)} bytes of data for {n} {TYPE_NAMES[dtype]} elements"
            )
    else:
        typed = {1: t.float_data, 6: t.int32_data, 7: t.int64_data, 9: t.int32_data, 10: t.int32_data}
        held = len(typed.get(dtype, t.double_data))
        if held != n:
            raise OnnxModelRefused(f"{where}: {held} values for {n} elements {list(dims)}")
    value = None
    if n <= MAX_VALUE_ELEMENTS and dtype != 10:  # float16 values are never needed for a shape
        np_type = np.dtype(_NUMPY[dtype])
        if t.HasField("raw_data"):
            flat = np.frombuffer(t.raw_data, dtype=np_type.newbyteorder("<")).astype(np_type)
        else:
            flat = np.asarray(typed.get(dtype, t.double_data)).astype(np_type)
        value = flat.reshape(dims)
    return Info(dtype, dims, value)


def _attrs(node: Any, where: str) -> dict[str, Any]:
    """A node's attributes by name; subgraphs, sparse tensors and references are refused."""
    out: dict[str, Any] = {}
    for a in node.attribute:
        name = _text(a.name)
        if a.HasField("g") or len(a.graphs) or a.HasField("sparse_tensor") or len(a.sparse_tensors):
            raise OnnxModelRefused(f"{where}: attribute {name} holds a graph or a sparse tensor")
        if a.ref_attr_name:
            raise OnnxModelRefused(f"{where}: attribute {name} refers to a function's attribute")
        kind = int(a.type)
        if kind == 1:
            out[name] = float(a.f)
        elif kind == 2:
            out[name] = int(a.i)
        elif kind == 3:
            out[name] = bytes(a.s)
        elif kind == 4:
            out[name] = _decode_tensor(a.t, f"{where} attribute {name}")
        elif kind == 6:
            out[name] = [float(v) for v in a.floats]
        elif kind == 7:
            if len(a.ints) > MAX_VALUE_ELEMENTS * 4:
                raise OnnxModelRefused(f"{where}: attribute {name} has {len(a.ints)} integers")
            out[name] = [int(v) for v in a.ints]
        else:
            raise OnnxModelRefused(f"{where}: attribute {name} of type {kind} is not allowed")
    return out


# -- shape functions ----------------------------------------------------------------------------------


def _broadcast(where: str, *shapes: tuple[int, ...]) -> tuple[int, ...]:
    rank = max(len(s) for s in shapes)
    out = []
    for i in range(rank):
        dims = {s[len(s) - rank + i] for s in shapes if len(s) - rank + i >= 0} - {1}
        if len(dims) > 1:
            raise OnnxModelRefused(f"{where}: shapes {[list(s) for s in shapes]} do not broadcast")
        out.append(dims.pop() if dims else 1)
    return tuple(out)


def _axis(where: str, axis: int, rank: int) -> int:
    if not -rank <= axis < max(rank, 1):
        raise OnnxModelRefused(f"{where}: axis {axis} is outside a rank-{rank} tensor")
    return axis % rank if rank else 0


def _ints(where: str, info: Info | None, what: str) -> list[int]:
    """The values of a shape-like input, which must be known at load."""
    if info is None or info.value is None:
        raise OnnxModelRefused(
            f"{where}: its {what} is computed at run time; only shapes known at load are allowed"
        )
    return [int(v) for v in np.asarray(info.value).reshape(-1)]


def _known(*infos: Info) -> bool:
    return all(i.value is not None for i in infos)


def _small(dtype: int, shape: tuple[int, ...], value: Any) -> Info:
    """An output with its value kept if it is small enough to track."""
    keep = value is not None and math.prod(shape) <= MAX_VALUE_ELEMENTS
    return Info(dtype, shape, np.asarray(value).astype(_NUMPY[dtype]).reshape(shape) if keep else None)


@dataclass
class _Node:
    op: str
    where: str
    opset: int
    inputs: list[Info | None]
    attrs: dict[str, Any]

    def x(self, i: int = 0) -> Info:
        if i >= len(self.inputs) or self.inputs[i] is None:
            raise OnnxModelRefused(f"{self.where}: input {i} is missing")
        info = self.inputs[i]
        assert info is not None
        return info

    def opt(self, i: int) -> Info | None:
        return self.inputs[i] if i < len(self.inputs) else None


_NUMPY_BINARY: dict[str, Callable[[Any, Any], Any]] = {
    "Add": np.add,
    "Sub": np.subtract,
    "Mul": np.multiply,
    "Equal": np.equal,
    "Less": np.less,
    "Greater": np.greater,
}


def _infer(n: _Node) -> tuple[list[Info], int]:
    """Output infos and floating-point work of one node; refuses what cannot be known at load."""
    op, w = n.op, n.where
    if op in _UNARY:
        a = n.x()
        return [
            Info(
                BOOL if op in ("IsNaN", "IsInf") else a.dtype, a.shape, a.value if op == "Identity" else None
            )
        ], 4 * a.size
    if op == "Dropout":
        a = n.x()
        return [Info(a.dtype, a.shape), Info(BOOL, a.shape)], a.size
    if op in _BROADCAST or op in _VARIADIC or op == "Where":
        ins = [n.x(i) for i in range(len(n.inputs))]
        shape = _broadcast(w, *(i.shape for i in ins))
        dtype = ins[1].dtype if op == "Where" else ins[0].dtype
        if op in ("Equal", "Less", "Greater", "LessOrEqual", "GreaterOrEqual", "And", "Or", "Xor"):
            dtype = BOOL
        value = None
        if op in _NUMPY_BINARY and _known(*ins) and len(ins) == 2:
            value = _NUMPY_BINARY[op](ins[0].value, ins[1].value)
        return [_small(dtype, shape, value)], math.prod(shape) * len(ins)
    if op == "Cast":
        a, to = n.x(), int(n.attrs.get("to", 0))
        if to not in ELEMENT_BYTES:
            raise OnnxModelRefused(f"{w}: cast to element type {to} is not allowed")
        return [_small(to, a.shape, a.value)], a.size
    if op == "Clip":
        a = n.x()
        return [Info(a.dtype, a.shape)], 2 * a.size
    if op == "MatMul":
        a, b = n.x(0), n.x(1)
        sa, sb = list(a.shape), list(b.shape)
        if not sa or not sb:
            raise OnnxModelRefused(f"{w}: MatMul of a scalar")
        va, vb = len(sa) == 1, len(sb) == 1
        sa, sb = ([1, *sa] if va else sa), ([*sb, 1] if vb else sb)
        if sa[-1] != sb[-2]:
            raise OnnxModelRefused(f"{w}: MatMul of {list(a.shape)} by {list(b.shape)}")
        batch = _broadcast(w, tuple(sa[:-2]), tuple(sb[:-2]))
        shape = (*batch, *([] if va else [sa[-2]]), *([] if vb else [sb[-1]]))
        return [Info(a.dtype, tuple(shape))], 2 * math.prod(batch) * sa[-2] * sa[-1] * sb[-1]
    if op == "Gemm":
        a, b = n.x(0), n.x(1)
        if len(a.shape) != 2 or len(b.shape) != 2:
            raise OnnxModelRefused(f"{w}: Gemm needs matrices, got {list(a.shape)} and {list(b.shape)}")
        m, k = a.shape[::-1] if n.attrs.get("transA") else a.shape
        k2, cols = b.shape[::-1] if n.attrs.get("transB") else b.shape
        if k != k2:
            raise OnnxModelRefused(f"{w}: Gemm of {list(a.shape)} by {list(b.shape)}")
        c = n.opt(2)
        if c is not None:
            _broadcast(w, (m, cols), c.shape)
        return [Info(a.dtype, (m, cols))], 2 * m * k * cols + m * cols
    if op == "Flatten":
        a = n.x()
        axis = _axis(w, int(n.attrs.get("axis", 1)), len(a.shape) + 1)
        return [Info(a.dtype, (math.prod(a.shape[:axis]), math.prod(a.shape[axis:])))], 0
    if op == "Reshape":
        a, target = n.x(), _ints(w, n.opt(1), "shape")
        allowzero = bool(n.attrs.get("allowzero", 0))
        shape = [
            a.shape[i] if d == 0 and not allowzero and i < len(a.shape) else d for i, d in enumerate(target)
        ]
        if shape.count(-1) > 1 or any(d < -1 for d in shape):
            raise OnnxModelRefused(f"{w}: reshape to {target}")
        if -1 in shape:
            known = math.prod(d for d in shape if d != -1)
            if known == 0 or a.size % known:
                raise OnnxModelRefused(f"{w}: cannot reshape {list(a.shape)} to {target}")
            shape[shape.index(-1)] = a.size // known
        if math.prod(shape) != a.size:
            raise OnnxModelRefused(f"{w}: cannot reshape {list(a.shape)} to {target}")
        return [_small(a.dtype, tuple(shape), a.value)], 0
    if op in ("Squeeze", "Unsqueeze"):
        a = n.x()
        if n.opset >= 13:
            axes = _ints(w, n.opt(1), "axes") if n.opt(1) is not None else None
        else:
            axes = n.attrs.get("axes")
        if op == "Squeeze":
            rank = len(a.shape)
            drop = (
                {_axis(w, ax, rank) for ax in axes}
                if axes is not None
                else {i for i, d in enumerate(a.shape) if d == 1}
            )
            if any(a.shape[i] != 1 for i in drop):
                raise OnnxModelRefused(f"{w}: squeezes a dimension that is not 1 in {list(a.shape)}")
            shape = tuple(d for i, d in enumerate(a.shape) if i not in drop)
        else:
            if axes is None:
                raise OnnxModelRefused(f"{w}: Unsqueeze needs axes")
            rank = len(a.shape) + len(axes)
            put = sorted({_axis(w, ax, rank) for ax in axes})
            dims = list(a.shape)
            for ax in put:
                dims.insert(ax, 1)
            shape = tuple(dims)
        return [_small(a.dtype, shape, a.value)], 0
    if op == "Transpose":
        a = n.x()
        perm = n.attrs.get("perm", list(range(len(a.shape)))[::-1])
        if sorted(perm) != list(range(len(a.shape))):
            raise OnnxModelRefused(f"{w}: perm {perm} for a rank-{len(a.shape)} tensor")
        return [Info(a.dtype, tuple(a.shape[p] for p in perm))], a.size
    if op == "Concat":
        ins = [n.x(i) for i in range(len(n.inputs))]
        rank = len(ins[0].shape)
        axis = _axis(w, int(n.attrs.get("axis", 0)), rank)
        if any(
            len(i.shape) != rank
            or i.shape[:axis] + i.shape[axis + 1 :] != ins[0].shape[:axis] + ins[0].shape[axis + 1 :]
            for i in ins
        ):
            raise OnnxModelRefused(f"{w}: concatenates {[list(i.shape) for i in ins]} along {axis}")
        shape = (*ins[0].shape[:axis], sum(i.shape[axis] for i in ins), *ins[0].shape[axis + 1 :])
        value = np.concatenate([i.value for i in ins], axis=axis) if _known(*ins) else None  # type: ignore[misc]
        return [_small(ins[0].dtype, shape, value)], math.prod(shape)
    if op == "Slice":
        a = n.x()
        if n.opset >= 10:
            starts, ends = _ints(w, n.opt(1), "starts"), _ints(w, n.opt(2), "ends")
            axes = _ints(w, n.opt(3), "axes") if n.opt(3) is not None else list(range(len(starts)))
            steps = _ints(w, n.opt(4), "steps") if n.opt(4) is not None else [1] * len(starts)
        else:
            starts, ends = n.attrs.get("starts", []), n.attrs.get("ends", [])
            axes = n.attrs.get("axes", list(range(len(starts))))
            steps = [1] * len(starts)
        if not len(starts) == len(ends) == len(axes) == len(steps) or 0 in steps:
            raise OnnxModelRefused(f"{w}: slice starts {starts}, ends {ends}, axes {axes}, steps {steps}")
        dims, index = list(a.shape), [slice(None)] * len(a.shape)
        for s, e, ax, st in zip(starts, ends, axes, steps, strict=True):
            ax = _axis(w, ax, len(dims))
            index[ax] = slice(s, e, st)
            dims[ax] = len(range(*index[ax].indices(a.shape[ax])))
        value = a.value[tuple(index)] if a.value is not None else None
        return [_small(a.dtype, tuple(dims), value)], 0
    if op == "Gather":
        a, idx = n.x(0), n.x(1)
        axis = _axis(w, int(n.attrs.get("axis", 0)), len(a.shape))
        shape = (*a.shape[:axis], *idx.shape, *a.shape[axis + 1 :])
        value = None
        if _known(a, idx):
            i = np.asarray(idx.value, dtype=np.int64)
            if ((i < -a.shape[axis]) | (i >= a.shape[axis])).any():
                raise OnnxModelRefused(f"{w}: gathers index {i.tolist()} of {a.shape[axis]}")
            value = np.take(a.value, i, axis=axis)
        return [_small(a.dtype, shape, value)], 0
    if op == "GatherElements":
        a, idx = n.x(0), n.x(1)
        if len(a.shape) != len(idx.shape):
            raise OnnxModelRefused(f"{w}: indices {list(idx.shape)} for data {list(a.shape)}")
        return [Info(a.dtype, idx.shape)], 0
    if op == "Shape":
        a = n.x()
        rank = len(a.shape)
        start, end = int(n.attrs.get("start", 0)), int(n.attrs.get("end", rank))
        dims = list(a.shape)[slice(start, end)]
        return [Info(INT64, (len(dims),), np.array(dims, dtype=np.int64))], 0
    if op == "Size":
        return [Info(INT64, (), np.array(n.x().size, dtype=np.int64))], 0
    if op == "Constant":
        return [_constant(n)], 0
    if op == "ConstantOfShape":
        shape = tuple(_ints(w, n.opt(0), "shape"))
        fill = n.attrs.get("value")
        dtype = fill.dtype if isinstance(fill, Info) else FLOAT
        fill_value = fill.value.reshape(-1)[0] if isinstance(fill, Info) and fill.value is not None else 0
        _check_shape(w, shape)
        value = np.full(shape, fill_value) if math.prod(shape) <= MAX_VALUE_ELEMENTS else None
        return [_small(dtype, shape, value)], 0
    if op == "Expand":
        a, target = n.x(), tuple(_ints(w, n.opt(1), "shape"))
        _check_shape(w, target)
        shape = _broadcast(w, a.shape, target)
        value = np.broadcast_to(a.value, shape) if a.value is not None else None
        return [_small(a.dtype, shape, value)], 0
    if op == "Tile":
        a, reps = n.x(), _ints(w, n.opt(1), "repeats")
        if len(reps) != len(a.shape) or any(r < 0 for r in reps):
            raise OnnxModelRefused(f"{w}: repeats {reps} for {list(a.shape)}")
        return [Info(a.dtype, tuple(d * r for d, r in zip(a.shape, reps, strict=True)))], 0
    if op == "Range":
        start, limit, delta = (
            _ints(w, n.opt(i), what)[0] for i, what in enumerate(("start", "limit", "delta"))
        )
        if delta == 0:
            raise OnnxModelRefused(f"{w}: range with delta 0")
        count = max(math.ceil((limit - start) / delta), 0)
        _check_shape(w, (count,))
        value = np.arange(start, limit, delta) if count <= MAX_VALUE_ELEMENTS else None
        return [_small(n.x(0).dtype, (count,), value)], 0
    if op in ("ArgMax", "ArgMin"):
        a = n.x()
        axis = _axis(w, int(n.attrs.get("axis", 0)), len(a.shape))
        keep = bool(n.attrs.get("keepdims", 1))
        shape = tuple(1 if i == axis else d for i, d in enumerate(a.shape) if keep or i != axis)
        return [Info(INT64, shape)], a.size
    if op in _REDUCE:
        a = n.x()
        axes_from_input = n.opset >= 18 or (op == "ReduceSum" and n.opset >= 13)
        if axes_from_input:
            axes = _ints(w, n.opt(1), "axes") if n.opt(1) is not None and n.inputs[1] is not None else None
        else:
            axes = n.attrs.get("axes")
        keep = bool(n.attrs.get("keepdims", 1))
        rank = len(a.shape)
        if not axes and n.attrs.get("noop_with_empty_axes", 0):
            return [Info(a.dtype, a.shape)], a.size
        reduced = set(range(rank)) if not axes else {_axis(w, ax, rank) for ax in axes}
        shape = tuple(1 if i in reduced else d for i, d in enumerate(a.shape) if keep or i not in reduced)
        return [Info(a.dtype, shape)], 2 * a.size
    raise OnnxModelRefused(f"{w}: operator {op} is not allowed")  # pragma: no cover - ALLOWED_OPS guards


def _constant(n: _Node) -> Info:
    a = n.attrs
    if "value" in a and isinstance(a["value"], Info):
        return a["value"]
    if "value_float" in a:
        return Info(FLOAT, (), np.array(a["value_float"], dtype=np.float32))
    if "value_int" in a:
        return Info(INT64, (), np.array(a["value_int"], dtype=np.int64))
    if "value_ints" in a:
        v = np.array(a["value_ints"], dtype=np.int64)
        return _small(INT64, v.shape, v)
    if "value_floats" in a:
        v = np.array(a["value_floats"], dtype=np.float32)
        return _small(FLOAT, v.shape, v)
    raise OnnxModelRefused(f"{n.where}: Constant needs a numeric value, has {sorted(a)}")


def _check_shape(where: str, shape: tuple[int, ...]) -> None:
    if any(d < 0 for d in shape):
        raise OnnxModelRefused(f"{where}: negative dimension in {list(shape)}")
    if math.prod(shape) > MAX_TENSOR_ELEMENTS:
        raise OnnxModelRefused(
            f"{where}: a tensor of shape {list(shape)} ({math.prod(shape)} elements), over the "
            f"{MAX_TENSOR_ELEMENTS} cap"
        )


# -- the model ----------------------------------------------------------------------------------------


def _input_shape(v: Any) -> tuple[int, tuple[int, ...]]:
    t = v.type.tensor_type
    dims = tuple(int(d.dim_value) if d.dim_value > 0 else 1 for d in t.shape.dim)
    return int(t.elem_type), dims


def check_model(data: bytes) -> ModelReport:
    """Read `data` as an ONNX model and check it against the caps above; OnnxModelRefused says why."""
    model = _model_class()()
    try:
        model.ParseFromString(data)
    except MemoryError:
        raise
    except Exception as exc:  # protobuf's DecodeError, or a recursion limit on nested messages
        reason = str(exc).rpartition(": ")[2] or type(exc).__name__
        raise OnnxModelRefused(f"not an ONNX model: the protobuf does not parse ({reason})") from None
    if not model.HasField("graph"):
        raise OnnxModelRefused("not an ONNX model: no graph")
    if len(model.functions) or len(model.training_info):
        raise OnnxModelRefused("model functions and training information are not allowed")
    opsets = {_text(o.domain): int(o.version) for o in model.opset_import}
    opset = opsets.pop("", None) or opsets.pop("ai.onnx", None)
    if opsets:
        raise OnnxModelRefused(f"operator domains {sorted(opsets)} are not allowed: only the ONNX standard")
    if opset is None or opset not in OPSETS:
        raise OnnxModelRefused(f"opset {opset} is not one of {OPSETS.start}..{OPSETS.stop - 1}")
    g = model.graph
    if len(g.sparse_initializer):
        raise OnnxModelRefused("sparse initializers are not allowed")
    if len(g.node) > MAX_NODES:
        raise OnnxModelRefused(f"{len(g.node)} nodes, over the {MAX_NODES} cap")
    env: dict[bytes, Info] = {}
    total = 0
    for t in g.initializer:
        info = _decode_tensor(t, f"initializer {_text(t.name)}")
        env[bytes(t.name)] = info
        total += info.size
    inputs = [v for v in g.input if bytes(v.name) not in env]
    if len(inputs) != 1:
        raise OnnxModelRefused(f"need exactly one input, model has {[_text(v.name) for v in inputs]}")
    dtype, shape = _input_shape(inputs[0])
    _check_shape(f"input {_text(inputs[0].name)}", shape)
    env[bytes(inputs[0].name)] = Info(dtype, shape)
    flop = 0
    for k, node in enumerate(g.node):
        op, domain = _text(node.op_type), _text(node.domain)
        where = f"node {k} ({op}{' ' + _text(node.name) if node.name else ''})"
        if domain not in ("", "ai.onnx") or op not in ALLOWED_OPS:
            raise OnnxModelRefused(f"{where}: operator {domain + '.' if domain else ''}{op} is not allowed")
        ins: list[Info | None] = []
        for name in node.input:
            if not name:
                ins.append(None)
                continue
            if bytes(name) not in env:
                raise OnnxModelRefused(f"{where}: input {_text(name)} is not computed before it")
            ins.append(env[bytes(name)])
        outs, work = _infer(_Node(op, where, opset, ins, _attrs(node, where)))
        flop += work
        for name, info in zip(node.output, outs, strict=False):
            if not name:
                continue
            _check_shape(f"{where} output {_text(name)}", info.shape)
            total += info.size
            env[bytes(name)] = info
        if total > MAX_TOTAL_ELEMENTS:
            raise OnnxModelRefused(
                f"{where}: the model's tensors reach {total} elements, over the {MAX_TOTAL_ELEMENTS} cap"
            )
        if flop > MAX_STEP_FLOP:
            raise OnnxModelRefused(
                f"{where}: a step needs over {flop / 1e6:.0f} MFLOP, above the {MAX_STEP_FLOP / 1e6:.0f} cap"
            )
    outputs: dict[str, tuple[int, tuple[int, ...]]] = {}
    for v in g.output:
        if bytes(v.name) not in env:
            raise OnnxModelRefused(f"output {_text(v.name)} is not computed by the graph")
        info = env[bytes(v.name)]
        outputs[_text(v.name)] = (info.dtype, info.shape)
    return ModelReport(_text(inputs[0].name), shape, outputs, len(g.node), total, flop)
