"""Our PPO against Stable-Baselines3 PPO at the papers' budget on the same surrogate environment, in one run.

Both get the papers' network (3 → 26 → 26 → 3 tanh, softmax; a critic of the same shape), the batch
I × 100 = 5000 steps, 150 iterations, γ = 0.99, ε = 0.2, and the same GAE, learning rate, epochs,
minibatch size, gradient clip, reward scale and observation normalisation; SB3 sees the horizon as
terminal, as ours does. SB3 steps 100 Gymnasium environments through its DummyVecEnv; ours steps one
batched environment. Both run torch on one thread, both are warmed up first, and both are timed by wall
clock and by this process's CPU time (the second is steadier on a shared machine). The surrogate is
trained on 35,000 samples of the synthetic elbow (tests/fes_synthetic.py), so the bench needs no
`spinal sysid fes` run and its arm-side error is measured on the same arm the surrogate learned.
Final error: |φᵗ − φ_I| of the arg-max policy after I = 50 steps, on the surrogate (from the
training start distribution) and on the synthetic arm itself (10 repetitions, with the FES metrics).

Target (issue 10): ours at least 5× faster at equal or lower final error.
    .venv/bin/python -m bench.ppo_vs_sb3 [--seeds 1] [--iterations 150] [--epochs 10]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import asdict

import gymnasium
import numpy as np
import torch

from bench.common import emit, machine
from spinal.tools.evaluate import fes_metrics
from spinal.tools.rigs.fes_elbow.envs import FesTask, SurrogateEnv, SurrogateVecEnv
from spinal.tools.sysid.surrogate import Surrogate, SurrogateConfig, train_surrogate, transitions
from spinal.tools.train.ppo import PPOConfig, train
from tests.fes_synthetic import Subject, SyntheticElbow, acquire

PAPER_MSE = {"phi_deg": 0.002, "phidot_deg_s": 0.019, "phiddot_deg_s2": 0.028}


class ForSb3(gymnasium.Wrapper):
    """What our trainer does inside, done as a wrapper for SB3: normalised observations, scaled rewards,
    and the horizon as the episode's end (terminated), not a time limit to bootstrap across."""

    def __init__(self, env: SurrogateEnv, reward_scale: float) -> None:
        super().__init__(env)
        self.mean, self.std, self.scale = env.obs_mean, env.obs_std, reward_scale
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (3,), np.float32)

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return ((obs - self.mean) / self.std).astype(np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._obs(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._obs(obs), reward * self.scale, terminated or truncated, False, info


def final_errors(act, surrogate: Surrogate, task: FesTask, subject: Subject) -> dict[str, float]:
    """The arg-max policy's error after I steps on the surrogate and on the synthetic arm."""
    env = SurrogateVecEnv(surrogate, task, num_envs=100)
    obs, _ = env.reset(seed=2024)
    for _ in range(task.horizon):
        obs, _, _, _, info = env.step(act(obs))
    surrogate_err = float(np.abs(info["final_obs"][:, 0] - task.target_deg).mean())
    arm = SyntheticElbow(subject, 10, seed=11)
    obs = arm.reset()
    phi, phidot = [obs[:, 0]], [obs[:, 1]]
    for _ in range(task.horizon):
        obs = arm.step_discrete(act(obs), width_us=350.0)
        phi.append(obs[:, 0])
        phidot.append(obs[:, 1])
    phi_a, phidot_a = np.array(phi).T, np.array(phidot).T
    reps = [
        fes_metrics.repetition(p, v, task.start_deg, task.target_deg)
        for p, v in zip(phi_a, phidot_a, strict=True)
    ]
    settled = [r.i_set_s for r in reps if r.i_set_s is not None]
    return {
        "surrogate_final_error_deg": surrogate_err,
        "arm_e_abs_deg": float(np.mean([r.e_abs_deg for r in reps])),
        "arm_smoothness": float(np.mean([r.smoothness for r in reps])),
        "arm_i_set_s": float(np.mean(settled)) if settled else float("nan"),
        "arm_settled": len(settled),
        "arm_overshoot_share": fes_metrics.overshoot_share(reps),
    }


def run_sb3(surrogate: Surrogate, task: FesTask, cfg: PPOConfig) -> tuple[object, float, float]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv(
        [lambda: ForSb3(SurrogateEnv(surrogate, task), cfg.reward_scale)] * cfg.episodes_per_batch
    )
    model = PPO(
        "MlpPolicy",
        venv,
        learning_rate=cfg.learning_rate,
        n_steps=cfg.horizon,
        batch_size=cfg.batch_size // cfg.minibatches,
        n_epochs=cfg.epochs,
        gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda,
        clip_range=cfg.clip,
        ent_coef=cfg.entropy_coef,
        vf_coef=cfg.value_coef,
        max_grad_norm=cfg.max_grad_norm,
        normalize_advantage=cfg.normalise_advantages,
        policy_kwargs={
            "net_arch": {"pi": list(cfg.hidden), "vf": list(cfg.hidden)},
            "activation_fn": torch.nn.Tanh,
        },
        seed=cfg.seed,
        device="cpu",
    )
    start, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=cfg.iterations * cfg.batch_size)
    return model, time.perf_counter() - start, time.process_time() - cpu


def run_ours(surrogate: Surrogate, task: FesTask, cfg: PPOConfig):
    env = SurrogateVecEnv(surrogate, task, cfg.episodes_per_batch)
    start, cpu = time.perf_counter(), time.process_time()
    result = train(env, cfg)
    return result, time.perf_counter() - start, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1, help="training seeds for each trainer")
    parser.add_argument("--iterations", type=int, default=150, help="PPO iterations (150: the papers')")
    parser.add_argument(
        "--epochs", type=int, default=PPOConfig.epochs, help="update epochs per batch, for both"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    subject = Subject()
    task = FesTask(start_deg=subject.rest_deg, target_deg=70.0)  # seed 004's high-range flexion
    start = time.perf_counter()
    states, actions = acquire(subject, 35_000, seed=0)
    x, y = transitions(states, actions, episode=task.horizon)
    surrogate = train_surrogate(x, y, SurrogateConfig())
    print(f"# surrogate: 35000 samples, trained in {time.perf_counter() - start:.1f} s")
    print(f"#   held-out MSE (z-scaled) {surrogate.heldout_mse_scaled}; the paper's {PAPER_MSE}")
    print(f"#   held-out MSE (physical units) {surrogate.heldout_mse}")

    # Warm both up (torch's first calls, SB3's imports) so neither run pays for them.
    run_ours(surrogate, task, PPOConfig(iterations=1))
    run_sb3(surrogate, task, PPOConfig(iterations=1))
    print(f"# load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs", flush=True)
    rows = []
    for seed in range(args.seeds):
        cfg = PPOConfig(iterations=args.iterations, epochs=args.epochs, seed=seed)
        ours, ours_wall, ours_cpu = run_ours(surrogate, task, cfg)
        ours_err = final_errors(ours.act, surrogate, task, subject)
        model, sb3_wall, sb3_cpu = run_sb3(surrogate, task, cfg)
        mean, std = surrogate.in_mean[:3], surrogate.in_std[:3]

        def sb3_act(obs: np.ndarray, model=model, mean=mean, std=std) -> np.ndarray:
            return model.predict(((obs - mean) / std).astype(np.float32), deterministic=True)[0]

        sb3_err = final_errors(sb3_act, surrogate, task, subject)
        steps = cfg.iterations * cfg.batch_size
        row = {
            "seed": seed,
            "env_steps": steps,
            "ours_wall_s": round(ours_wall, 2),
            "sb3_wall_s": round(sb3_wall, 2),
            "ours_cpu_s": round(ours_cpu, 2),
            "sb3_cpu_s": round(sb3_cpu, 2),
            "ours_steps_per_s": round(steps / ours_wall),
            "sb3_steps_per_s": round(steps / sb3_wall),
            "speedup": round(sb3_wall / ours_wall, 2),
            "speedup_cpu": round(sb3_cpu / ours_cpu, 2),
            **{f"ours_{k}": round(v, 3) for k, v in ours_err.items()},
            **{f"sb3_{k}": round(v, 3) for k, v in sb3_err.items()},
        }
        rows.append(row)
        print(
            f"seed {seed}: ours {ours_wall:.1f} s wall, {ours_cpu:.1f} s CPU "
            f"({row['ours_steps_per_s']} steps/s); "
            f"SB3 {sb3_wall:.1f} s wall, {sb3_cpu:.1f} s CPU ({row['sb3_steps_per_s']} steps/s): "
            f"{row['speedup']}× faster by wall time, {row['speedup_cpu']}× by CPU time",
            flush=True,
        )
        print(
            f"  final error on the surrogate: ours {ours_err['surrogate_final_error_deg']:.2f}°, "
            f"SB3 {sb3_err['surrogate_final_error_deg']:.2f}°; e_abs on the synthetic arm: ours "
            f"{ours_err['arm_e_abs_deg']:.2f}°, SB3 {sb3_err['arm_e_abs_deg']:.2f}°",
            flush=True,
        )
    emit(
        "ppo_vs_sb3",
        {
            "machine": machine(),
            "task": asdict(task),
            "config": asdict(PPOConfig(iterations=args.iterations, epochs=args.epochs)),
            "surrogate_heldout_mse_scaled": surrogate.heldout_mse_scaled,
            "runs": rows,
            "median_speedup": float(np.median([r["speedup"] for r in rows])),
            "median_speedup_cpu": float(np.median([r["speedup_cpu"] for r in rows])),
            "load_average_after": round(os.getloadavg()[0], 2),
        },
    )


if __name__ == "__main__":
    main()
