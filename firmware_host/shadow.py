"""Shadow mode: a candidate policy runs beside the active one on the same observations, never
actuating, and the daemon reports how far their commands diverge (per action, in its unit).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from spinal.firmware_host.policy_loader import LoadedPolicy
from spinal.firmware_host.policy_runner import LATE, PolicyCall, StepTiming


class ShadowLate(RuntimeError):
    """A shadow step over its budget: the shadow is dropped (it never actuates, so nothing latches)."""


class ShadowRun:
    """Runs a candidate at its own rate and accumulates |candidate − active| per action, both clamped
    to the candidate's envelope (the limiter's slew is left out: it depends on history). Its steps are
    timed as the active policy's are (built off the loop: a threaded executor's thread starts here)."""

    def __init__(
        self, loaded: LoadedPolicy, actions: list[tuple[str, str]], timing: StepTiming | None = None
    ) -> None:
        n = len(actions)
        self.loaded = loaded
        self.lo, self.hi = loaded.limits.lo, loaded.limits.hi  # the candidate's envelope
        self.divisor = loaded.binding.divisor
        self.actions = actions
        self.since_tick = 0
        b = loaded.binding
        self.call = PolicyCall(
            loaded.policy,
            len(b.observation_index),
            len(b.action_index),
            timing or StepTiming(loaded.budget_ns),
            f"{loaded.rig}-shadow",
        )
        self.obs, self.act = self.call.obs, self.call.act
        self.requested = np.zeros(n)
        self._diff = np.zeros(n)
        self.sum_abs = np.zeros(n)
        self.max_abs = np.zeros(n)
        self.ticks = 0

    def step(self, signals: np.ndarray, policy_tick: int, active_requested: np.ndarray) -> None:
        b = self.loaded.binding
        np.take(signals, b.observation_index, out=self.obs, mode="clip")
        if self.call.run(policy_tick) == LATE:
            raise ShadowLate(f"step over its {self.call.budget_ns / 1e6:.3g} ms budget")
        self.requested[b.action_index] = self.act
        # Compare what each would command within the envelope: beyond it both mean the same.
        np.clip(self.requested, self.lo, self.hi, out=self.requested)
        np.clip(active_requested, self.lo, self.hi, out=self._diff)
        np.subtract(self.requested, self._diff, out=self._diff)
        np.abs(self._diff, out=self._diff)
        np.add(self.sum_abs, self._diff, out=self.sum_abs)
        np.maximum(self.max_abs, self._diff, out=self.max_abs)
        self.ticks += 1

    def report(self) -> dict[str, Any]:
        """The divergence so far; with no tick compared (the rig not RUNNING) its figures are None, not a
        0.0 that would read as identical."""
        if self.ticks == 0:
            return {
                **self.loaded.describe(),
                "ticks_compared": 0,
                "mean_abs_diff": None,
                "max_abs_diff": None,
                "per_action_max_abs_diff": {name: None for name, _ in self.actions},
            }
        n = self.ticks
        return {
            **self.loaded.describe(),
            "ticks_compared": self.ticks,
            "mean_abs_diff": round(float(self.sum_abs.sum() / (n * len(self.actions))), 3),
            "max_abs_diff": round(float(self.max_abs.max()), 3),
            "per_action_max_abs_diff": {
                name: round(float(v), 3) for (name, _), v in zip(self.actions, self.max_abs, strict=True)
            },
        }
