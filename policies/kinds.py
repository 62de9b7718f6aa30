"""Payload kinds: each one is a codec and an executor; nothing else changes when a kind is added."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from spinal.policies import dmp, onnx_policy, pid, pulse_train, schedule, setpoints, synergy, tile_q
from spinal.policies.base import Policy
from spinal.policies.bundle import Bundle, BundleError, error_reason
from spinal.policies.contract import Contract


@dataclass(frozen=True)
class PolicyKind:
    """How to turn a payload's bytes into an object, and that object into a runnable policy."""

    name: str
    decode: Callable[[bytes], Any]
    executor: Callable[[Contract, Any], Policy]


KINDS: dict[str, PolicyKind] = {
    schedule.KIND: PolicyKind(schedule.KIND, schedule.decode_payload, schedule.SchedulePolicy),
    dmp.KIND: PolicyKind(dmp.KIND, dmp.decode_payload, dmp.DmpPolicy),
    synergy.KIND: PolicyKind(synergy.KIND, synergy.decode_payload, synergy.SynergyPolicy),
    onnx_policy.KIND: PolicyKind(onnx_policy.KIND, onnx_policy.decode_payload, onnx_policy.OnnxPolicy),
    pid.KIND: PolicyKind(pid.KIND, pid.decode_payload, pid.PidPolicy),
    pulse_train.KIND: PolicyKind(pulse_train.KIND, pulse_train.decode_payload, pulse_train.PulseTrainPolicy),
    setpoints.KIND: PolicyKind(setpoints.KIND, setpoints.decode_payload, setpoints.SetpointsPolicy),
    tile_q.KIND: PolicyKind(tile_q.KIND, tile_q.decode_payload, tile_q.TileQPolicy),
}


def build_policy(bundle: Bundle) -> Policy:
    """The executor for a verified bundle; an unknown kind or a payload that does not fit is refused."""
    kind = KINDS.get(bundle.manifest.kind)
    if kind is None:
        raise BundleError(f"unknown payload kind {bundle.manifest.kind!r}; known: {sorted(KINDS)}")
    try:
        payload = kind.decode(bundle.payload)
        return kind.executor(bundle.manifest.contract, payload)
    except (BundleError, MemoryError):  # out of memory is the process's state, not the payload's reason
        raise
    except Exception as exc:  # a payload codec's own error types vary by kind
        raise BundleError(f"{kind.name} payload rejected: {error_reason(exc)}") from None
