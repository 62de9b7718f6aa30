"""What every trainer hands a rollout function and what it gets back: the episode API's seam.

A trainer never knows what runs a rollout. It builds `RolloutTask`s (the policy payload exactly as a
policy file would carry it, plus a seed derived from the run seed, trial and rollout index), a
backend maps a picklable `fn(task) -> Rollout` over them, and the trainer reads the state costs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

EXPLORE = 0
EVALUATE = 1


@dataclass(frozen=True)
class RolloutTask:
    """One episode to run: `kind` and `payload` decode with `spinal.policies.kinds.KINDS[kind]`."""

    kind: str
    payload: bytes
    seed: int
    trial: int
    index: int
    noisy: bool


@dataclass(frozen=True)
class Rollout:
    """Per-tick state cost q(x_t) (control cost excluded: the trainer adds it), the terminal cost
    φ(x_T), whatever signals the caller wants kept for plots (switch_m, currents, lengths), and whether
    the rollout tripped (the supervisor stopped it, or it left the training window): the trainer ranks
    a tripped rollout below every clean one."""

    state_cost: np.ndarray
    terminal_cost: float
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    tripped: bool = False


RolloutFn = Callable[[RolloutTask], Rollout]


def task_seed(run_seed: int, trial: int, stream: int, index: int) -> int:
    """A 63-bit seed from (run seed, trial, explore/evaluate stream, rollout): never from a worker."""
    state = np.random.SeedSequence([run_seed, trial, stream, index]).generate_state(1, dtype=np.uint64)
    return int(state[0]) >> 1


def stack_costs(results: list[Rollout]) -> tuple[np.ndarray, np.ndarray]:
    """State costs (K, N) and terminal costs (K,) of a trial's rollouts; all must have N ticks."""
    lengths = {len(r.state_cost) for r in results}
    if len(lengths) != 1:
        raise ValueError(f"rollouts of one trial returned different lengths {sorted(lengths)}")
    return (
        np.stack([np.asarray(r.state_cost, dtype=np.float64) for r in results]),
        np.array([float(r.terminal_cost) for r in results]),
    )


def switch_costs(switch_m: np.ndarray, q_per_m: float = 20000.0, terminal_ticks: float = 300.0) -> Rollout:
    """Seed 000 Eq. 13's state terms: q(x) = 20000·x per tick (x: switch height above its bottom
    stop, m) and q_terminal = 300·q(x_T), the end state costing as much as 300 ticks."""
    x = np.asarray(switch_m, dtype=np.float64)
    return Rollout(q_per_m * x, terminal_ticks * q_per_m * float(x[-1]), {"switch_m": x})
