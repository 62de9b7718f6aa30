"""PI² on variable impedance: gain and reference schedules for every tendon, one agent per tendon.

From "Tendon-Driven Variable Impedance Control Using Reinforcement Learning" (Sections IV–VI,
Table I): the impedance law I = k·(l − l̂) of Eq. 10, whose gains k(t) and references l̂(t) are the
diffusion processes of Eq. 11–12 driven by per-tick controls u = (u_k, u_l̂) plus exploration held for
50 ticks; each rollout is scored by the cost-to-go of Eq. 13 (state cost from the rollout, control
cost uᵀRu added here); controls are updated per tick by probability-weighted noise, with no time
averaging. The path-integral maths (cost-to-go, exponentiated weights, projected noise, update) is
written once here and reused by the DMP variant in `pi2_dmp`. Everything is vectorised over agents A,
rollouts K, ticks N and parameters P; noise is drawn here from the run seed, never in a worker.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.signal

from spinal.policies import schedule
from spinal.tools.learn.backends import Backend
from spinal.tools.train.rollout import (
    EVALUATE,
    EXPLORE,
    Rollout,
    RolloutFn,
    RolloutTask,
    stack_costs,
    task_seed,
)

ALGORITHM = "pi2-variable-impedance"
GAIN, REFERENCE = 0, 1  # the two channels of u per tendon


@dataclass(frozen=True)
class VariableImpedanceConfig:
    """Seed 000's hyperparameters; this dataclass goes verbatim into the policy file's provenance."""

    seed: int = 0
    trials: int = 100
    rollouts: int = 10
    eval_every: int = 3  # noise-free evaluation before every third trial, and after the last
    eval_rollouts: int = 3
    rate_hz: float = 200.0
    alpha: float = 180.0  # 0.9 / dt: Eq. 11–12's drift, a very slight smoothing
    hold_ticks: int = 50  # exploration noise is redrawn every 50 ticks
    h: float = 10.0  # exp(−h (S − min S)/(max S − min S))
    # Eq. 11's σ_k = 50 in our gain unit (mA/mm): σ_k·ε enters k every tick, so a draw held for 50
    # ticks moves the gain by σ_k/(α·dt) ≈ 56 mA/mm, against the 180 mA/mm demonstration playback.
    sigma_gain: float = 50.0
    # Eq. 12's σ_l̂ = 0.05 has no unit in the paper; read as cm it moves the current about as much as
    # σ_k does at the demonstration's errors (in metres it would be ten times the whole excursion).
    sigma_reference_m: float = 0.05 * 0.01
    learn_references: bool = True  # experiment 1: False (σ_l̂ = 0)
    # Eq. 13's R (no value in the paper), on u in the units of Eq. 11–12 (per second): at the
    # 180 mA/mm playback gain a tendon's control cost is ~10 per tick against ~550 for the switch at home.
    r_gain: float = 1e-8
    r_reference: float = 0.0
    gain_max_ma_per_mm: float = 2000.0
    reference_bound_m: float = 0.02


# --- The path-integral maths (Table I of both seeds) -------------------------------------------------


def cost_to_go(step_cost: np.ndarray, terminal: np.ndarray) -> np.ndarray:
    """S(τ_i) = φ(x_N) + Σ_{j≥i} L_j for every tick i: step costs (..., K, N), terminals (..., K)."""
    return np.flip(np.cumsum(np.flip(step_cost, -1), -1), -1) + terminal[..., None]


def exp_weights(s: np.ndarray, h: float = 10.0) -> np.ndarray:
    """P(τ_i,k) ∝ exp(−h (S − min_k S)/(max_k S − min_k S)) over rollouts (axis −2), per tick.

    The normalisation makes λ scale-free (h = 10 in the PI² papers); where every rollout costs the
    same, the weights are uniform.
    """
    lo = s.min(axis=-2, keepdims=True)
    span = s.max(axis=-2, keepdims=True) - lo
    x = np.divide(s - lo, span, out=np.zeros_like(s, dtype=np.float64), where=span > 0)
    e = np.exp(-h * x)
    return e / e.sum(axis=-2, keepdims=True)


def project_noise(g: np.ndarray, r_inv: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """M_t ε with M_t = R⁻¹ g_t g_tᵀ / (g_tᵀ R⁻¹ g_t): exploration projected onto the basis active at t.

    `g` (N, P) basis activations, `r_inv` (P,) the diagonal of R⁻¹, `eps` (..., N, P) noise per tick
    or (..., 1, P) held over the rollout; returns (..., N, P). Never forms the N matrices M_t.
    """
    rg = r_inv * g
    denom = np.einsum("np,np->n", g, rg)
    denom = np.where(denom > 0.0, denom, 1.0)  # a tick with no active basis projects to zero
    dots = np.sum(eps * g, axis=-1)
    return dots[..., None] * (rg / denom[:, None])


def weighted_noise(p: np.ndarray, eps_t: np.ndarray) -> np.ndarray:
    """δθ(t_i) = Σ_k P(τ_i,k) ε_{t_i,k}: weights (A, K, N), noise (A, K, N, P) -> (A, N, P)."""
    return np.einsum("akn,aknp->anp", p, eps_t)


def time_average(dtheta_t: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """One update from the per-tick ones, (A, N, P) -> (A, P).

    `weights` None: the plain mean over the N ticks (seed 001 Table 1's 1/(N − 1) Σ_{i=1}^{N−1}, whose
    N counts the instants t_1..t_N, i.e. N − 1 ticks). Otherwise (N, P), e.g. the remaining
    horizon times each basis function's activation, (N − i)·w_{j,i}, as in the PI² JMLR paper.
    """
    if weights is None:
        return dtheta_t.mean(axis=1)
    total = weights.sum(axis=0)
    return np.einsum("anp,np->ap", dtheta_t, weights) / np.where(total > 0.0, total, 1.0)


# --- The variable-impedance parameterisation (Eq. 11–12) ---------------------------------------------


def held_noise(rng: np.random.Generator, shape: tuple[int, ...], ticks: int, hold: int) -> np.ndarray:
    """Standard normal noise (*shape, ticks), each draw held for `hold` ticks along the last axis."""
    windows = -(-ticks // hold)
    draws = rng.standard_normal((*shape, windows))
    return np.repeat(draws, hold, axis=-1)[..., :ticks]


def integrate(u: np.ndarray, alpha: float, dt: float) -> np.ndarray:
    """Euler steps of dx = (−αx + u) dt along the tick axis: controls (..., N, n, C) -> states.

    Starting from the steady state of the first control, x_{−1} = u_0/α; with α·dt = 0.9 each state is
    0.1 of the last plus 0.9 of the control's target u/α.
    """
    a = 1.0 - alpha * dt
    zi = a * (u[..., :1, :, :] / alpha)
    x, _ = scipy.signal.lfilter([dt], [1.0, -a], u, axis=-3, zi=zi)
    return x


def schedule_from_states(x: np.ndarray, gain_max: float) -> schedule.SchedulePayload:
    """A schedule payload from states (N, n, 2); gains clipped to ≥ 0 (a tendon cannot push)."""
    return schedule.SchedulePayload(
        np.clip(x[:, :, GAIN], 0.0, gain_max), np.ascontiguousarray(x[:, :, REFERENCE])
    )


@dataclass
class TrialRecord:
    """A noise-free evaluation: total costs (state + terminal + control) of its rollouts."""

    trial: int
    costs: list[float]
    traces: list[dict[str, np.ndarray]] = field(default_factory=list)

    @property
    def mean(self) -> float:
        return float(np.mean(self.costs))

    @property
    def std(self) -> float:
        return float(np.std(self.costs))


@dataclass
class TrainingResult:
    """The learned policy payload, the learning curve and what goes into the policy file."""

    kind: str
    payload: Any
    curve: list[TrialRecord]
    provenance: dict[str, Any]
    rollouts: int


class VariableImpedancePI2:
    """The learner's state: u (N, n, 2) per tick, tendon and channel; ask for tasks, tell costs."""

    def __init__(
        self, cfg: VariableImpedanceConfig, gain_ma_per_mm: np.ndarray, reference_m: np.ndarray
    ) -> None:
        if gain_ma_per_mm.shape != reference_m.shape or gain_ma_per_mm.ndim != 2:
            raise ValueError("initial gains and references must both be (ticks, tendons)")
        self.cfg = cfg
        self.dt = 1.0 / cfg.rate_hz
        self.u = cfg.alpha * np.stack([gain_ma_per_mm, reference_m], axis=-1).astype(np.float64)
        sig_ref = cfg.sigma_reference_m if cfg.learn_references else 0.0
        # The paper's noise term σ·δu enters x per tick; in units of u it is σ·δu/dt.
        self.sigma_u = np.array([cfg.sigma_gain, sig_ref]) / self.dt
        self.r = np.array([cfg.r_gain, cfg.r_reference])
        self.u_min = cfg.alpha * np.array([0.0, -cfg.reference_bound_m])
        self.u_max = cfg.alpha * np.array([cfg.gain_max_ma_per_mm, cfg.reference_bound_m])
        self._noise: np.ndarray | None = None

    @property
    def ticks(self) -> int:
        return self.u.shape[0]

    def payload(self, du: np.ndarray | None = None) -> schedule.SchedulePayload:
        """The schedule the controls (plus noise du, (N, n, 2)) produce: what a rollout runs."""
        u = self.u if du is None else self.u + du
        return schedule_from_states(integrate(u, self.cfg.alpha, self.dt), self.cfg.gain_max_ma_per_mm)

    def explore(self, trial: int) -> list[RolloutTask]:
        """K noisy rollouts; the noise (K, N, n, 2) is kept for `update`."""
        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, trial])
        n = self.u.shape[1]
        eps = held_noise(rng, (cfg.rollouts, n, 2), self.ticks, cfg.hold_ticks)  # (K, n, 2, N)
        self._noise = np.moveaxis(eps, -1, 1) * self.sigma_u  # (K, N, n, 2)
        return [
            _task(self.payload(self._noise[k]), task_seed(cfg.seed, trial, EXPLORE, k), trial, k, True)
            for k in range(cfg.rollouts)
        ]

    def evaluate(self, trial: int) -> list[RolloutTask]:
        """Noise-free rollouts of the current controls; they differ only in the emulator's seed."""
        body = self.payload()
        return [
            _task(body, task_seed(self.cfg.seed, trial, EVALUATE, j), trial, j, False)
            for j in range(self.cfg.eval_rollouts)
        ]

    def control_cost(self, du: np.ndarray) -> np.ndarray:
        """(u + δu)ᵀR(u + δu) per tendon, rollout and tick: (..., N, n, 2) -> (n, ..., N)."""
        c = ((self.u + du) ** 2 * self.r).sum(axis=-1)
        return np.moveaxis(c, -1, 0)

    def update(self, results: list[Rollout]) -> None:
        """Table I: S per tick from the shared state cost plus each tendon's own control cost, weights
        over rollouts, u ← clip(u + Σ_k P δu, u_min, u_max) per tick (no time averaging)."""
        if self._noise is None:
            raise RuntimeError("update() needs the noise of a preceding explore()")
        q, phi = stack_costs(results)
        if q.shape != (self.cfg.rollouts, self.ticks):
            raise ValueError(f"rollouts returned costs {q.shape}, expected {(self.cfg.rollouts, self.ticks)}")
        s = cost_to_go(
            q[None] + self.control_cost(self._noise), np.broadcast_to(phi, (self.u.shape[1], len(phi)))
        )
        p = exp_weights(s, self.cfg.h)  # (n, K, N)
        eps = np.moveaxis(self._noise, 2, 0)  # (n, K, N, 2)
        du = np.moveaxis(weighted_noise(p, eps), 0, 1)  # (N, n, 2)
        self.u = np.clip(self.u + du, self.u_min, self.u_max)
        self._noise = None

    def total_cost(self, r: Rollout) -> float:
        """Eq. 13 for a noise-free rollout: terminal + Σ q + Σ uᵀRu over every tendon."""
        return float(r.terminal_cost + np.sum(r.state_cost) + self.control_cost(np.zeros_like(self.u)).sum())


def _task(p: schedule.SchedulePayload, seed: int, trial: int, index: int, noisy: bool) -> RolloutTask:
    return RolloutTask(schedule.KIND, schedule.encode_payload(p), seed, trial, index, noisy)


class Learner(Protocol):
    """What `run_trials` drives: both trainers' learners."""

    def explore(self, trial: int) -> list[RolloutTask]: ...

    def evaluate(self, trial: int) -> list[RolloutTask]: ...

    def update(self, results: list[Rollout]) -> object: ...

    def total_cost(self, r: Rollout) -> float: ...


@dataclass
class TrialProgress:
    """After each trial's update: its rollouts' state + terminal costs, and its evaluation if any."""

    trial: int
    rollout_costs: list[float]
    evaluation: TrialRecord | None


def run_trials(
    learner: Learner,
    trials: int,
    eval_every: int,
    rollout: RolloutFn,
    backend: Backend,
    on_trial: Callable[[TrialProgress], None] | None = None,
) -> tuple[list[TrialRecord], int]:
    """Noise-free evaluation before every `eval_every`-th trial and after the last; returns the
    learning curve and the number of rollouts run."""
    curve: list[TrialRecord] = []
    count = 0

    def evaluate(trial: int) -> TrialRecord:
        results = backend.map(rollout, learner.evaluate(trial))
        record = TrialRecord(trial, [learner.total_cost(r) for r in results], [r.trace for r in results])
        curve.append(record)
        return record

    for trial in range(trials):
        record = evaluate(trial) if trial % eval_every == 0 else None
        results = backend.map(rollout, learner.explore(trial))
        learner.update(results)
        count += len(results) + (len(record.costs) if record else 0)
        if on_trial is not None:
            costs = [float(r.terminal_cost + np.sum(r.state_cost)) for r in results]
            on_trial(TrialProgress(trial, costs, record))
    count += len(evaluate(trials).costs)
    return curve, count


def train(
    cfg: VariableImpedanceConfig,
    gain_ma_per_mm: np.ndarray,
    reference_m: np.ndarray,
    rollout: RolloutFn,
    backend: Backend,
    on_trial: Callable[[TrialProgress], None] | None = None,
) -> TrainingResult:
    """`cfg.trials` PI² trials from the initial schedule; `rollout` must be picklable for pools."""
    learner = VariableImpedancePI2(cfg, gain_ma_per_mm, reference_m)
    curve, count = run_trials(learner, cfg.trials, cfg.eval_every, rollout, backend, on_trial)
    provenance = {
        "algorithm": ALGORITHM,
        "hyperparameters": asdict(cfg),
        "seed": cfg.seed,
        "data_sha256": _sha256(gain_ma_per_mm, reference_m),
    }
    return TrainingResult(schedule.KIND, learner.payload(), curve, provenance, count)


def _sha256(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()
