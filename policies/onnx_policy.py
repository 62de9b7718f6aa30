"""The `onnx` policy: a network run by onnxruntime on one thread, its input and output buffers bound once.

The payload carries the ONNX bytes, the observation normalisation (x = (obs − mean) / std, per contract
observation in order) and how the output becomes actions:
- `discrete`: the output is either scores over the choices (probabilities or logits; the arg-max picks)
  or the chosen index itself (as a Stable-Baselines3 export gives it). The choices name a stimulation
  channel or "none" (the FES papers' {none, biceps pulse, triceps pulse}); the chosen channel gets the
  payload's current and pulse width, every other channel zero.
- `continuous`: one output per contract action, written as clip(y · scale + offset, low, high).

The model is checked at the protobuf level before onnxruntime sees it (`onnx_check`: operators, sizes,
shapes and work bounded). onnxruntime releases the GIL for the whole run, so the daemon steps this
executor on a thread of its own with a deadline (`releases_gil`), and a step given up at its deadline
is abandoned between nodes (`abort_step`).

Payload layout (msgpack map): `{"onnx": bytes, "input": str, "output": str | None (first output),
"obs_mean": [float], "obs_std": [float], "mode": "discrete" | "continuous",
"discrete": {"scores": "probabilities" | "logits" | "index", "choices": [str],
"current_ma": {channel: float}, "pulse_width_us": {channel: float}},
"continuous": {"scale": [float], "offset": [float], "low": [float], "high": [float]}}`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import onnxruntime as ort

from spinal.policies.contract import Contract
from spinal.policies.fes_signals import CHANNELS, channel_signals, index_of
from spinal.policies.onnx_check import OnnxModelRefused, check_model

KIND = "onnx"
SCORE_KINDS = ("probabilities", "logits", "index")
_ONNX_TYPES = {"tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(int64)": np.int64}


class OnnxPolicyError(ValueError):
    """An ONNX payload that does not fit its contract or cannot run."""


@dataclass(frozen=True)
class DiscreteStim:
    """How a discrete choice becomes stimulation: the channel each index fires, its current and width."""

    scores: str = "probabilities"
    choices: tuple[str, ...] = ("none", *CHANNELS)
    current_ma: dict[str, float] = field(default_factory=dict)
    pulse_width_us: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ContinuousMap:
    """Per contract action: clip(y · scale + offset, low, high)."""

    scale: tuple[float, ...]
    offset: tuple[float, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]


@dataclass(frozen=True)
class OnnxPayload:
    onnx: bytes
    obs_mean: tuple[float, ...]
    obs_std: tuple[float, ...]
    mode: str = "discrete"
    input: str | None = None
    output: str | None = None
    discrete: DiscreteStim | None = None
    continuous: ContinuousMap | None = None

    def __post_init__(self) -> None:
        if len(self.obs_mean) != len(self.obs_std) or not self.obs_mean:
            raise OnnxPolicyError("obs_mean and obs_std must be equal-length and non-empty")
        if not all(math.isfinite(v) for v in (*self.obs_mean, *self.obs_std)) or min(self.obs_std) <= 0:
            raise OnnxPolicyError("normalisation must be finite with std > 0")
        if self.mode == "discrete":
            d = self.discrete
            if d is None or d.scores not in SCORE_KINDS:
                raise OnnxPolicyError(f"discrete mode needs a discrete map with scores in {SCORE_KINDS}")
            fired = [c for c in d.choices if c != "none"]
            bad = [c for c in fired if c not in CHANNELS]
            if bad:
                raise OnnxPolicyError(f"choices {bad} are not stimulation channels {CHANNELS} or 'none'")
            for c in fired:
                if c not in d.current_ma or c not in d.pulse_width_us:
                    raise OnnxPolicyError(f"choice {c!r} needs a current and a pulse width")
                if not (d.current_ma[c] >= 0 and d.pulse_width_us[c] >= 0):
                    raise OnnxPolicyError(f"choice {c!r}: current and pulse width must be ≥ 0")
        elif self.mode == "continuous":
            m = self.continuous
            if m is None or not (len(m.scale) == len(m.offset) == len(m.low) == len(m.high)):
                raise OnnxPolicyError("continuous mode needs scale, offset, low, high of one length")
        else:
            raise OnnxPolicyError(f"mode must be 'discrete' or 'continuous', got {self.mode!r}")


def encode_payload(p: OnnxPayload) -> bytes:
    doc: dict[str, Any] = {
        "onnx": p.onnx,
        "input": p.input,
        "output": p.output,
        "obs_mean": list(p.obs_mean),
        "obs_std": list(p.obs_std),
        "mode": p.mode,
    }
    if p.discrete is not None:
        d = p.discrete
        doc["discrete"] = {
            "scores": d.scores,
            "choices": list(d.choices),
            "current_ma": dict(d.current_ma),
            "pulse_width_us": dict(d.pulse_width_us),
        }
    if p.continuous is not None:
        m = p.continuous
        doc["continuous"] = {k: list(getattr(m, k)) for k in ("scale", "offset", "low", "high")}
    return msgpack.packb(doc, use_bin_type=True)


def _floats(raw: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in raw)


def decode_payload(data: bytes) -> OnnxPayload:
    doc = msgpack.unpackb(data, raw=False)
    if not isinstance(doc, dict) or not isinstance(doc.get("onnx"), bytes):
        raise OnnxPolicyError("ONNX payload must be a map holding the model bytes under 'onnx'")
    try:
        d = doc.get("discrete")
        m = doc.get("continuous")
        return OnnxPayload(
            onnx=doc["onnx"],
            obs_mean=_floats(doc["obs_mean"]),
            obs_std=_floats(doc["obs_std"]),
            mode=str(doc.get("mode", "discrete")),
            input=None if doc.get("input") is None else str(doc["input"]),
            output=None if doc.get("output") is None else str(doc["output"]),
            discrete=None
            if d is None
            else DiscreteStim(
                scores=str(d["scores"]),
                choices=tuple(str(c) for c in d["choices"]),
                current_ma={str(k): float(v) for k, v in dict(d["current_ma"]).items()},
                pulse_width_us={str(k): float(v) for k, v in dict(d["pulse_width_us"]).items()},
            ),
            continuous=None
            if m is None
            else ContinuousMap(*(_floats(m[k]) for k in ("scale", "offset", "low", "high"))),
        )
    except (KeyError, TypeError) as exc:
        raise OnnxPolicyError(f"ONNX payload malformed: {exc}") from None


def session_options() -> ort.SessionOptions:
    """One intra-op and one inter-op thread, sequential: the loop's core is the only one the policy gets."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return so


def _concrete(shape: list[Any]) -> tuple[int, ...]:
    """A model's declared shape with the batch (and any symbolic) dimension fixed to 1."""
    return tuple(d if isinstance(d, int) and d > 0 else 1 for d in shape)


class OnnxPolicy:
    """Normalise into the bound input buffer, run, read the bound output buffer, map it to actions."""

    releases_gil = True  # onnxruntime computes without the GIL: the loop can wait on a step with a deadline

    def __init__(self, contract: Contract, payload: OnnxPayload) -> None:
        n_obs, n_act = len(contract.observations), len(contract.actions)
        if len(payload.obs_mean) != n_obs:
            raise OnnxPolicyError(
                f"normalisation has {len(payload.obs_mean)} entries for {n_obs} observations"
            )
        try:
            report = check_model(payload.onnx)
        except OnnxModelRefused as exc:
            raise OnnxPolicyError(f"model refused: {exc}") from None
        try:
            self.session = ort.InferenceSession(
                payload.onnx, session_options(), providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own exception types for unreadable models
            raise OnnxPolicyError(f"onnxruntime cannot load the model: {exc}") from None
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        meta_in = next((i for i in inputs if i.name == payload.input), None) if payload.input else inputs[0]
        meta_out = (
            next((o for o in outputs if o.name == payload.output), None) if payload.output else outputs[0]
        )
        if meta_in is None or meta_out is None or len(inputs) != 1:
            raise OnnxPolicyError(
                f"need one input and the named output; model has inputs {[i.name for i in inputs]}, "
                f"outputs {[o.name for o in outputs]}; payload names {payload.input!r}, {payload.output!r}"
            )
        in_shape, out_shape = _concrete(meta_in.shape), _concrete(meta_out.shape)
        if meta_in.type != "tensor(float)" or int(np.prod(in_shape)) != n_obs:
            raise OnnxPolicyError(
                f"input {meta_in.name} is {meta_in.type} {meta_in.shape}; need float × {n_obs}"
            )
        out_type = _ONNX_TYPES.get(meta_out.type)
        if out_type is None:
            raise OnnxPolicyError(f"output {meta_out.name} has type {meta_out.type}")
        computed = report.outputs.get(meta_out.name, (0, ()))[1]
        if computed != out_shape:
            raise OnnxPolicyError(
                f"output {meta_out.name} is declared {list(out_shape)}, the graph computes {list(computed)}"
            )

        self.contract = contract
        self.payload = payload
        self._mean = np.asarray(payload.obs_mean, dtype=np.float64)
        self._inv_std = 1.0 / np.asarray(payload.obs_std, dtype=np.float64)
        self._scratch = np.zeros(n_obs)
        self._x = np.zeros(in_shape, dtype=np.float32)
        self._x_flat = self._x.reshape(-1)
        self._y = np.zeros(out_shape, dtype=out_type)
        self._y_flat = self._y.reshape(-1)
        self._binding = self.session.io_binding()
        self._binding.bind_input(meta_in.name, "cpu", 0, np.float32, in_shape, self._x.ctypes.data)
        self._binding.bind_output(meta_out.name, "cpu", 0, out_type, out_shape, self._y.ctypes.data)
        self._run_options = ort.RunOptions()

        if payload.mode == "discrete":
            self._setup_discrete(contract, payload, out_type)
        else:
            m = payload.continuous
            assert m is not None
            if self._y_flat.size != n_act or len(m.scale) != n_act:
                raise OnnxPolicyError(
                    f"continuous output {self._y_flat.size} and map {len(m.scale)} ≠ {n_act} actions"
                )
            self._scale, self._offset = np.asarray(m.scale), np.asarray(m.offset)
            self._low, self._high = np.asarray(m.low), np.asarray(m.high)
        self._run()  # a model that cannot run fails at load, not on the first tick

    def _setup_discrete(self, contract: Contract, payload: OnnxPayload, out_type: type) -> None:
        d = payload.discrete
        assert d is not None
        self._by_index = d.scores == "index"
        if self._by_index != (out_type is np.int64):
            raise OnnxPolicyError(f"scores {d.scores!r} do not fit an output of {np.dtype(out_type).name}")
        if self._by_index and self._y_flat.size != 1:
            raise OnnxPolicyError(f"an index output must hold one value, has {self._y_flat.size}")
        if not self._by_index and self._y_flat.size != len(d.choices):
            raise OnnxPolicyError(f"{self._y_flat.size} scores for {len(d.choices)} choices {d.choices}")
        try:
            slots = {
                c: [index_of(contract.actions, s, "action") for s in channel_signals(c)] for c in CHANNELS
            }
        except ValueError as exc:
            raise OnnxPolicyError(str(exc)) from None
        # Per choice, the (index, value) pairs it writes; out is zeroed first, so "none" writes nothing.
        self._writes: list[tuple[tuple[int, float], ...]] = []
        for c in d.choices:
            if c == "none":
                self._writes.append(())
            else:
                cur, width = slots[c]
                self._writes.append(((cur, d.current_ma[c]), (width, d.pulse_width_us[c])))

    def _normalise(self, observation: np.ndarray) -> bool:
        """(obs − mean) / std into the bound input; False (input untouched) when it is not finite."""
        np.subtract(observation, self._mean, out=self._scratch)
        np.multiply(self._scratch, self._inv_std, out=self._scratch)
        if not math.isfinite(self._scratch @ self._scratch):
            return False
        self._x_flat[:] = self._scratch
        return True

    def _run(self) -> None:
        self.session.run_with_iobinding(self._binding, self._run_options)

    def abort_step(self) -> None:
        """Make the step running now (on another thread) end at its next node, with an error."""
        self._run_options.terminate = True

    def clear_abort(self) -> None:
        """Let the next step run (call only while no step runs)."""
        self._run_options.terminate = False

    def typical_observations(self) -> np.ndarray:
        """Observations like those the network was trained on, from its normalisation: the mean, ±3σ."""
        mean, std = self._mean, 1.0 / self._inv_std
        return np.array([mean, mean + 3.0 * std, mean - 3.0 * std])

    def reset(self) -> None:
        """Stateless: the network sees only the current observation."""

    def choose(self, observation: np.ndarray) -> int:
        """The discrete choice for one observation (−1 when the observation is not finite)."""
        if not self._normalise(observation):
            return -1
        self._run()
        if self._by_index:
            k = int(self._y_flat[0])
            return k if 0 <= k < len(self._writes) else -1
        return int(np.argmax(self._y_flat))

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        if self.payload.mode == "continuous":
            if not self._normalise(observation):
                out[:] = 0.0
                return
            self._run()
            np.multiply(self._y_flat, self._scale, out=out)
            np.add(out, self._offset, out=out)
            np.clip(out, self._low, self._high, out=out)
            return
        k = self.choose(observation)
        out[:] = 0.0
        if k >= 0:
            for i, v in self._writes[k]:
                out[i] = v
