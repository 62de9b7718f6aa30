"""PI² with time averaging on DMP weights: one agent per DMP dimension (tendon or synergy).

From "Reinforcement Learning and Synergistic Control of the ACT Hand" (Table 1): each rollout runs
θ + δθ with δθ drawn once per rollout and dimension; the cost-to-go S(τ_i) of every tick weighs the
rollouts by exp(−h (S − min S)/(max S − min S)); the noise each tick could have caused is its
projection M_t δθ onto the basis functions active at t; the per-tick updates are averaged over time
(uniformly as in the seed, or weighted by remaining horizon and basis activation as in the PI² JMLR
paper) and added to θ. The maths is shared with the variable-impedance trainer (`pi2`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from spinal.policies import dmp, synergy
from spinal.tools.learn.backends import Backend
from spinal.tools.train.pi2 import (
    TrainingResult,
    TrialProgress,
    cost_to_go,
    exp_weights,
    project_noise,
    run_trials,
    time_average,
    weighted_noise,
)
from spinal.tools.train.rollout import (
    EVALUATE,
    EXPLORE,
    Rollout,
    RolloutFn,
    RolloutTask,
    stack_costs,
    task_seed,
)

ALGORITHM = "pi2-dmp"
_ENCODERS: dict[str, Callable[[Any], bytes]] = {
    dmp.KIND: dmp.encode_payload,
    synergy.KIND: synergy.encode_payload,
}


@dataclass(frozen=True)
class DmpPI2Config:
    """Seed 001's hyperparameters; this dataclass goes verbatim into the policy file's provenance."""

    seed: int = 0
    trials: int = 100
    rollouts: int = 10
    eval_every: int = 3
    eval_rollouts: int = 3
    rate_hz: float = 200.0
    h: float = 10.0
    # Exploration std of θ (no value in the seed). θ multiplies (g − y0) inside f, where a fitted
    # demonstration's θ is of order α_z·β_z ≈ 156: 50 perturbs the path by about a third of its forcing.
    sigma_theta: float = 50.0
    control_cost: float = 1e-6  # R = control_cost·I on (θ + M δθ), per tick (no value in the seed)
    # "remaining": (N − i)·ψ_j-weighted mean per kernel (the PI² JMLR paper); "uniform": the plain
    # 1/(N − 1) mean of seed 001 Table 1, which spreads each kernel's step over every tick, so with
    # 50 kernels it moves θ far less per trial for the same σ.
    time_weighting: str = "remaining"
    # Dimensions PI² leaves as they are (no exploration, so no update): seed 001's tasks 2–3 keep the
    # thumb's eight tendons at rest while the index finger learns.
    frozen: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.time_weighting not in ("uniform", "remaining"):
            raise ValueError(f"time_weighting must be uniform or remaining, got {self.time_weighting!r}")


class DmpPI2:
    """θ (D, M) of a `dmp` or `synergy` payload; ask for tasks, tell costs."""

    def __init__(self, cfg: DmpPI2Config, template: dmp.DmpPayload | synergy.SynergyPayload) -> None:
        if not isinstance(template, dmp.DmpPayload | synergy.SynergyPayload):
            raise TypeError(f"PI² on DMPs runs dmp or synergy payloads, not {type(template).__name__}")
        self.cfg, self.template = cfg, template
        self.kind = synergy.KIND if isinstance(template, synergy.SynergyPayload) else dmp.KIND
        self.theta = template.dmp.theta.copy()
        self.r_inv = np.ones(self.theta.shape[1])  # R ∝ I, and M_t does not depend on R's scale
        self._noise: np.ndarray | None = None
        self._basis: np.ndarray | None = None

    def payload(self, theta: np.ndarray | None = None) -> dmp.DmpPayload | synergy.SynergyPayload:
        params = self.template.dmp.with_theta(self.theta if theta is None else theta)
        if isinstance(self.template, synergy.SynergyPayload):
            return self.template.with_dmp(params)
        return dmp.DmpPayload(params, self.template.pid)

    def _task(self, theta: np.ndarray | None, seed: int, trial: int, index: int, noisy: bool) -> RolloutTask:
        body = _ENCODERS[self.kind](self.payload(theta))
        return RolloutTask(self.kind, body, seed, trial, index, noisy)

    def explore(self, trial: int) -> list[RolloutTask]:
        """K rollouts of θ + δθ, δθ ~ N(0, σ²) per rollout, dimension and basis function."""
        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, trial])
        self._noise = cfg.sigma_theta * rng.standard_normal(
            (self.theta.shape[0], cfg.rollouts, self.theta.shape[1])
        )
        self._noise[list(cfg.frozen)] = 0.0
        return [
            self._task(self.theta + self._noise[:, k], task_seed(cfg.seed, trial, EXPLORE, k), trial, k, True)
            for k in range(cfg.rollouts)
        ]

    def evaluate(self, trial: int) -> list[RolloutTask]:
        return [
            self._task(None, task_seed(self.cfg.seed, trial, EVALUATE, j), trial, j, False)
            for j in range(self.cfg.eval_rollouts)
        ]

    def basis(self, ticks: int) -> np.ndarray:
        """g_t (N, M) for rollouts of `ticks` ticks (cached: the phase does not depend on θ)."""
        if self._basis is None or len(self._basis) != ticks:
            self._basis = dmp.basis_activations(self.template.dmp, ticks, 1.0 / self.cfg.rate_hz)
        return self._basis

    def update(self, results: list[Rollout]) -> np.ndarray:
        """Table 1: S per tick and dimension (shared state cost + own control cost), weights, projected
        noise, time average; θ ← θ + δθ. Returns δθ (D, M)."""
        if self._noise is None:
            raise RuntimeError("update() needs the noise of a preceding explore()")
        q, phi = stack_costs(results)
        g = self.basis(q.shape[1])
        eps_t = project_noise(g, self.r_inv, self._noise[:, :, None, :])  # (D, K, N, M)
        sampled = self.theta[:, None, None, :] + eps_t
        ctrl = self.cfg.control_cost * np.sum(sampled**2, axis=-1)  # (D, K, N)
        s = cost_to_go(q[None] + ctrl, np.broadcast_to(phi, (self.theta.shape[0], len(phi))))
        dtheta_t = weighted_noise(exp_weights(s, self.cfg.h), eps_t)  # (D, N, M)
        weights = None
        if self.cfg.time_weighting == "remaining":  # (N − i) times each kernel's normalised activation
            phase = dmp.phase(self.template.dmp, len(g), 1.0 / self.cfg.rate_hz)
            weights = (len(g) - np.arange(len(g)))[:, None] * g / phase[:, None]
        dtheta = time_average(dtheta_t, weights)
        self.theta = self.theta + dtheta
        self._noise = None
        return dtheta

    def total_cost(self, r: Rollout) -> float:
        """Terminal + Σ q + Σ θᵀRθ for a noise-free rollout."""
        ctrl = self.cfg.control_cost * float(np.sum(self.theta**2)) * len(r.state_cost)
        return float(r.terminal_cost + np.sum(r.state_cost)) + ctrl


def train(
    cfg: DmpPI2Config,
    template: dmp.DmpPayload | synergy.SynergyPayload,
    rollout: RolloutFn,
    backend: Backend,
    on_trial: Callable[[TrialProgress], None] | None = None,
) -> TrainingResult:
    """`cfg.trials` PI² trials from the template's fitted θ (its kind, `dmp` or `synergy`, is the
    control space); `rollout` must be picklable for pools."""
    learner = DmpPI2(cfg, template)
    curve, count = run_trials(learner, cfg.trials, cfg.eval_every, rollout, backend, on_trial)
    provenance = {
        "algorithm": ALGORITHM,
        "hyperparameters": asdict(cfg),
        "seed": cfg.seed,
        "space": learner.kind,
        "data_sha256": hashlib.sha256(_ENCODERS[learner.kind](template)).hexdigest(),
    }
    return TrainingResult(learner.kind, learner.payload(), curve, provenance, count)
