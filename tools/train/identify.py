"""The synergy Jacobian from identification data (seed 001 Eq. 13), taken on the rig through its daemon.

An identification episode drives the activation synergies with random non-negative activations, each
held for a few ticks, over the whole current range the controller may command (up to the cap at a
synergy's peak tendon), through the daemon's whole stack (the supervisor clamps and slew-limits them as
it would any policy's), and reads the tendon lengths back from telemetry. The player keeps the finger
inside the supervisor's window: while a tendon is beyond a guard band inside it, every activation is
dropped until the next draw (the currents take 8 ticks to fall and the finger coasts, so the band is
wider than training's margin), so the episodes run without SAFE and spend their time where the task
does, in contact; only ticks before any fault are used. J is
fitted to the displacement the controller asks of it: δx = (x_{t+k} − x_t)/k, the mean per-tick
displacement over its lookahead k, with x = S(L − L̄), against the mean activation over those k ticks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spinal.device_sim.episode import run_episode
from spinal.firmware_host.supervisor import RUNNING
from spinal.policies import synergy
from spinal.policies.contract import Contract
from spinal.tools.train.finger_rollout import RigTask, running_window, task_config, training_window
from spinal.tools.train.identification import Identification

LOOK_AHEAD = 5


class ActivationPlayer:
    """I = bias + W u_t for a prepared activation sequence (u_t, (ticks, w)), dropped to u = 0 from a tick
    where a tendon is (or is headed) outside `window_m` to the end of the next draw's hold; `applied`
    records what ran."""

    def __init__(
        self,
        contract: Contract,
        act: np.ndarray,
        bias: np.ndarray,
        u: np.ndarray,
        lengths_at: list[int],
        window_m: tuple[float, float],
        hold: int,
    ) -> None:
        self.contract = contract
        self._u = u
        self._currents = bias[None, :] + u @ act.T
        self._bias = bias
        self._lengths_at = np.array(lengths_at)
        self._lengths = np.empty(len(lengths_at))
        self._previous = np.zeros(len(lengths_at))
        self._ahead = np.empty(len(lengths_at))
        self._lo, self._hi = window_m
        self._hold = hold
        self.applied = np.zeros_like(u)
        self.played = np.zeros(len(u), dtype=bool)
        self._dropped_until = -1

    def reset(self) -> None:
        self.applied[:] = 0.0
        self.played[:] = False
        self._dropped_until = -1

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        row = min(tick, len(self._u) - 1)
        np.take(observation, self._lengths_at, out=self._lengths)
        if tick == 0:
            self._previous[:] = self._lengths
        # Where the lengths are headed LOOK_AHEAD ticks on at their present rate: a finger that snaps
        # flexes 2 mm a tick, faster than the currents fall.
        np.subtract(self._lengths, self._previous, out=self._ahead)
        np.multiply(self._ahead, LOOK_AHEAD, out=self._ahead)
        np.add(self._ahead, self._lengths, out=self._ahead)
        self._previous[:] = self._lengths
        if (
            min(self._ahead.min(), self._lengths.min()) < self._lo
            or max(self._ahead.max(), self._lengths.max()) > self._hi
        ):
            self._dropped_until = (row // self._hold + 2) * self._hold
        self.played[row] = row >= self._dropped_until
        if self.played[row]:
            self.applied[row] = self._u[row]
            out[:] = self._currents[row]
        else:
            self.applied[row] = 0.0
            out[:] = self._bias


def activations(ticks: int, w: int, hold: int, top: float, seed: int) -> np.ndarray:
    """Random activations in [0, top], each held for `hold` ticks, (ticks, w): every draw is uniform
    up to its own scale, itself uniform up to `top`, so weak pushes are drawn as often as strong ones
    (independent uniforms up to `top` mostly pit one strong synergy against another and fling the
    finger to the guard)."""
    rng = np.random.default_rng(seed)
    windows = -(-ticks // hold)
    draws = rng.uniform(0.0, 1.0, (windows, w)) * rng.uniform(0.0, top, (windows, 1))
    return np.repeat(draws, hold, axis=0)[:ticks]


@dataclass(frozen=True)
class JacobianFit:
    """The fitted J (w, s) and how well δx = Jᵀu explains the horizon's displacements."""

    jacobian: np.ndarray
    r2: float
    samples: int
    dropped_share: float  # ticks the player spent with its activations dropped (outside the window)
    peak_command_ma: float  # the largest current the identification commanded


def identify_jacobian(
    rig_task: RigTask,
    obs: np.ndarray,
    mean: np.ndarray,
    act: np.ndarray,
    bias: np.ndarray,
    ident: Identification,
    horizon: int,
) -> JacobianFit:
    """J by Eq. 13 from `ident.episodes` identification episodes, fitted `horizon` ticks ahead."""
    from spinal.policies.bundle import read_bundle

    cfg = task_config(rig_task)
    spec = cfg.rig()
    contract = read_bundle(spec.policy.path).manifest.contract  # the contract a bare executor runs under
    lengths_at = [i for i, s in enumerate(contract.observations) if s.name.endswith(".length_m")]
    if len(lengths_at) != obs.shape[1]:
        raise ValueError(
            f"the rig's policy reads {len(lengths_at)} lengths, the synergies span {obs.shape[1]} tendons"
        )
    window = training_window(cfg, ident.guard_margin_m)
    n, ticks = obs.shape[1], ident.ticks + 1
    us: list[np.ndarray] = []
    dxs: list[np.ndarray] = []
    dropped, total, peak = 0, 0, 0.0
    for episode_index in range(ident.episodes):
        seed = ident.seed + episode_index
        u = activations(ticks, act.shape[1], ident.hold, ident.max_activation, seed)
        player = ActivationPlayer(contract, act, bias, u, lengths_at, window, ident.hold)
        duration = cfg.warmup_s + 0.06 + ticks / spec.rate_hz
        episode = run_episode(cfg, duration, seed=seed, policy=player)
        rows = episode.rows[spec.name][running_window(episode.rows[spec.name], ticks)]
        stopped = np.flatnonzero(rows["state"] != RUNNING)
        rows = rows[: stopped[0] if len(stopped) else len(rows)]  # nothing after a fault
        valid = len(rows)
        if valid <= horizon:
            continue
        x = synergy.synergy_positions(rows["observed"][:, :n], obs, mean)  # (T', s)
        applied = player.applied[: valid - 1]
        dropped += int(np.sum(~applied.any(axis=1) & u[: valid - 1].any(axis=1)))
        total += valid - 1
        peak = max(peak, float(rows["command"].max()))
        windows = np.lib.stride_tricks.sliding_window_view(applied, horizon, axis=0)
        played = np.lib.stride_tricks.sliding_window_view(player.played[: valid - 1], horizon).all(axis=-1)
        us.append(windows.mean(axis=-1)[played])  # (T' − k, w): the mean activation over each k ticks
        dxs.append(((x[horizon:] - x[:-horizon]) / horizon)[played])  # (T' − k, s)
    uu, dx = np.concatenate(us).T, np.concatenate(dxs).T  # (w, N), (s, N)
    jac = synergy.fit_jacobian(uu, dx)
    residual = dx - jac.T @ uu
    r2 = 1.0 - float(np.sum(residual**2)) / float(np.sum((dx - dx.mean(axis=1, keepdims=True)) ** 2))
    return JacobianFit(jac, round(r2, 4), uu.shape[1], round(dropped / total, 4), peak)
