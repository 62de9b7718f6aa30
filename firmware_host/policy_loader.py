"""Full verification of a policy file against its rig, done once and off the loop.

Every path that can make a policy runnable (the config's file at start, an upload's commit, a
rollback, `spinal policy verify --config`) goes through `load_policy`, so a policy is either refused
with one specific reason or comes back ready to swap in: executor built, names bound, limits set, and
its step timed on representative observations within its share of the loop's tick.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from spinal.firmware_host.binding import Binding, BindingError, bind
from spinal.firmware_host.policy_runner import step_budget_ns
from spinal.firmware_host.rig import EnvelopeError, RigSpec
from spinal.policies.base import Policy
from spinal.policies.bundle import Bundle, BundleError, unpack_bundle
from spinal.policies.kinds import build_policy
from spinal.policies.signing import load_public_key, signature_valid

if TYPE_CHECKING:
    from spinal.firmware_host.config import DaemonConfig


class PolicyRejected(ValueError):
    """A policy that must not run here; the message says exactly why."""


@dataclass(frozen=True)
class TrustPolicy:
    """Which signatures the daemon accepts; with `require_signature`, only trusted keys' bundles load."""

    require_signature: bool = False
    trusted_keys: frozenset[bytes] = frozenset()


@dataclass(frozen=True)
class LoadedPolicy:
    """A verified policy, ready to run: its file, executor, binding, rig and the limits it runs under."""

    bundle: Bundle
    policy: Policy
    binding: Binding
    limits: Any
    rig: str
    budget_ns: int = 0  # its share of the tick
    step_ns: int = 0  # its worst step at load (CPU time)

    @property
    def sha256(self) -> str:
        return self.bundle.file_sha256

    def describe(self) -> dict[str, object]:
        m = self.bundle.manifest
        return {
            "rig": self.rig,
            "name": m.name,
            "version": m.version,
            "kind": m.kind,
            "sha256": self.sha256,
            "payload_sha256": self.bundle.payload_sha256,
            "signed_by": self.bundle.signature.key_id if self.bundle.signature else None,
            "step_ms_at_load": round(self.step_ns / 1e6, 4),
        }


def rig_trust(spec: RigSpec) -> TrustPolicy:
    """The signatures a rig's `[policy]` section accepts."""
    keys = frozenset(load_public_key(p) for p in spec.policy.trusted_keys)
    return TrustPolicy(require_signature=spec.policy.require_signature, trusted_keys=keys)


def check_trust(bundle: Bundle, trust: TrustPolicy) -> None:
    if bundle.signature is not None and not signature_valid(bundle):
        raise PolicyRejected(f"bad signature: does not verify for key {bundle.signature.key_id}")
    if not trust.require_signature:
        return
    if bundle.signature is None:
        raise PolicyRejected(
            "unsigned policy refused: this daemon accepts only bundles signed by a trusted key"
        )
    if bundle.signature.public_key not in trust.trusted_keys:
        raise PolicyRejected(f"signed by untrusted key {bundle.signature.key_id}")


# The step is timed on this many observations (after one untimed warm-up step), worst case kept.
PROBE_STEPS = 12


def probe_observations(policy: Policy, n_obs: int) -> np.ndarray:
    """Observations to time a step on: zeros, ones and seeded values of either sign up to 100, and
    whatever the executor calls typical of its input (an ONNX network's normalisation: mean and ±3σ)."""
    rng = np.random.default_rng(0)
    rows = [np.zeros(n_obs), np.ones(n_obs), *rng.uniform(-100.0, 100.0, (2, n_obs))]
    typical = getattr(policy, "typical_observations", None)
    if typical is not None:
        rows += list(typical())
    return np.array(rows)


def time_step(policy: Policy, n_obs: int, n_act: int, budget_ns: int) -> int:
    """The worst CPU time of a step over PROBE_STEPS representative observations (stopping at the first
    over `budget_ns`); CPU time, so a loaded machine does not refuse a policy that fits."""
    rows = probe_observations(policy, n_obs)
    out = np.zeros(n_act)
    worst = 0
    try:
        policy.step(rows[0], 0, out)
        for k in range(PROBE_STEPS):
            t0 = time.thread_time_ns()
            policy.step(rows[k % len(rows)], k + 1, out)
            worst = max(worst, time.thread_time_ns() - t0)
            if worst > budget_ns:
                break
    except Exception as exc:  # a step that raises on a plausible observation would latch SAFE on the rig
        raise PolicyRejected(
            f"policy step raised {type(exc).__name__} on a representative observation: {exc}"
        ) from None
    return worst


def load_for_rig(
    data: bytes,
    spec: RigSpec,
    base_hz: float,
    trust: TrustPolicy | None = None,
    *,
    rigs_in_loop: int = 1,
) -> LoadedPolicy:
    """Verify `data` completely for this rig, in a loop of `rigs_in_loop` rigs at `base_hz`; raises
    PolicyRejected with the reason."""
    try:
        bundle = unpack_bundle(data)
    except BundleError as exc:
        raise PolicyRejected(str(exc)) from None
    check_trust(bundle, trust if trust is not None else rig_trust(spec))
    try:
        limits = spec.envelope_limits(bundle.manifest.envelope)
    except EnvelopeError as exc:
        raise PolicyRejected(str(exc)) from None
    table = spec.signals()
    try:
        binding = bind(
            bundle.manifest.contract,
            rig=spec.kind,
            rig_hz=spec.rate_hz,
            observable=table.observed_spec,
            actuated=table.actuated_spec,
        )
        policy = build_policy(bundle)
        timed = build_policy(bundle)  # its own instance: timing leaves no trace in the one that runs
    except (BindingError, BundleError) as exc:
        raise PolicyRejected(str(exc)) from None
    budget = step_budget_ns(base_hz, rigs_in_loop)
    n_obs, n_act = len(binding.observation_index), len(binding.action_index)
    worst = time_step(timed, n_obs, n_act, budget)
    if worst > budget:
        raise PolicyRejected(
            f"policy step takes {worst / 1e6:.3g} ms of CPU (the worst of up to {PROBE_STEPS} steps on "
            f"representative observations); its share of the {1e3 / base_hz:g} ms tick with "
            f"{rigs_in_loop} rig{'s' if rigs_in_loop > 1 else ''} in the loop is {budget / 1e6:.3g} ms"
        )
    return LoadedPolicy(bundle, policy, binding, limits, spec.name, budget, worst)


def load_policy(data: bytes, config: DaemonConfig, trust: TrustPolicy | None = None) -> LoadedPolicy:
    """Verify `data` for the rig of the config its manifest names."""
    try:
        bundle = unpack_bundle(data)
    except BundleError as exc:
        raise PolicyRejected(str(exc)) from None
    kind = bundle.manifest.rig
    spec = config.rig_for_kind(kind)
    if spec is None:
        raise PolicyRejected(
            f"policy is for rig {kind!r}; this daemon drives {[(r.name, r.kind) for r in config.rigs]}"
        )
    return load_for_rig(data, spec, config.loop.base_hz, trust, rigs_in_loop=len(config.rigs))
