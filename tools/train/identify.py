"""The synergy Jacobian from identification data (seed 001 Eq. 13), taken on the rig through its daemon.

An identification episode drives the activation synergies with random non-negative activations, each
held for a few ticks, through the daemon's whole stack (the supervisor clamps and slew-limits them as
it would any policy's), and reads the tendon lengths back from telemetry. The synergy displacement of
each tick, δx_t = x_{t+1} − x_t with x = S(L − L̄), is regressed on that tick's activation u_t.
"""

from __future__ import annotations

import numpy as np

from spinal.device_sim.episode import run_episode
from spinal.policies import synergy
from spinal.policies.contract import Contract
from spinal.tools.train.finger_rollout import RigTask, running_window, task_config
from spinal.tools.train.identification import Identification


class ActivationPlayer:
    """A bare executor: I = bias + W u_t for a prepared activation sequence (u_t, (ticks, w))."""

    def __init__(self, contract: Contract, act: np.ndarray, bias: np.ndarray, u: np.ndarray) -> None:
        self.contract = contract
        self._currents = bias[None, :] + u @ act.T
        self._last = len(u) - 1

    def reset(self) -> None:
        """Stateless apart from the tick the daemon passes in."""

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        out[:] = self._currents[min(tick, self._last)]


def activations(ticks: int, w: int, hold: int, top: float, seed: int) -> np.ndarray:
    """Uniform random activations in [0, top], each held for `hold` ticks, (ticks, w)."""
    rng = np.random.default_rng(seed)
    draws = rng.uniform(0.0, top, (-(-ticks // hold), w))
    return np.repeat(draws, hold, axis=0)[:ticks]


def identify_jacobian(
    rig_task: RigTask,
    obs: np.ndarray,
    mean: np.ndarray,
    act: np.ndarray,
    bias: np.ndarray,
    ident: Identification,
) -> tuple[np.ndarray, float]:
    """J (w, s) by Eq. 13 from one identification episode, and the fit's R² on δx."""
    from spinal.policies.bundle import read_bundle

    cfg = task_config(rig_task)
    spec = cfg.rig()
    contract = read_bundle(spec.policy.path).manifest.contract  # the contract a bare executor runs under
    lengths_at = [i for i, s in enumerate(contract.observations) if s.name.endswith(".length_m")]
    if len(lengths_at) != obs.shape[1]:
        raise ValueError(
            f"the rig's policy reads {len(lengths_at)} lengths, the synergies span {obs.shape[1]} tendons"
        )
    u = activations(ident.ticks + 1, act.shape[1], ident.hold, ident.max_activation, ident.seed)
    player = ActivationPlayer(contract, act, bias, u)
    duration = cfg.warmup_s + 0.06 + (ident.ticks + 1) / spec.rate_hz
    episode = run_episode(cfg, duration, seed=ident.seed, policy=player)
    rows = episode.rows[spec.name]
    window = rows[running_window(rows, ident.ticks + 1)]
    n = obs.shape[1]
    x = synergy.synergy_positions(window["observed"][:, :n], obs, mean)  # (T + 1, s)
    dx = np.diff(x, axis=0).T  # (s, T)
    uu = u[: ident.ticks].T  # (w, T)
    jac = synergy.fit_jacobian(uu, dx)
    residual = dx - jac.T @ uu
    r2 = 1.0 - float(np.sum(residual**2)) / float(np.sum((dx - dx.mean(axis=1, keepdims=True)) ** 2))
    return jac, round(r2, 4)
