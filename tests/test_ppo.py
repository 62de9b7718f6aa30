"""Our PPO: a short run improves the return on the surrogate, and one seed gives one result."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fes_synthetic import small_surrogate

from spinal.tools.rigs.fes_elbow.envs import FesTask, SurrogateVecEnv
from spinal.tools.train.ppo import PPOConfig, train

SHORT = PPOConfig(iterations=12, episodes_per_batch=32, learning_rate=3e-3, epochs=4, minibatches=2)


def _env() -> SurrogateVecEnv:
    return SurrogateVecEnv(small_surrogate(), FesTask(), num_envs=SHORT.episodes_per_batch)


def _greedy_return(result, env: SurrogateVecEnv) -> float:
    obs, _ = env.reset(seed=123)
    total = np.zeros(env.num_envs)
    for _ in range(env.task.horizon):
        obs, reward, *_ = env.step(result.act(obs))
        total += reward
    return float(total.mean())


def test_short_run_improves_the_return() -> None:
    result = train(_env(), SHORT)
    returns = [h["mean_return"] for h in result.history]
    assert len(returns) == SHORT.iterations
    # The sampled policy's return over the last iterations beats the first (the untrained, near-uniform one).
    assert np.mean(returns[-3:]) > returns[0] + 0.25 * abs(returns[0])
    # And the trained arg-max policy beats never stimulating (the arm stays 22° from the target).
    idle = SHORT.horizon * -(22.0**2)
    assert _greedy_return(result, _env()) > 0.5 * idle
    assert result.env_steps == SHORT.iterations * SHORT.batch_size
    assert result.provenance()["hyperparameters"]["clip"] == 0.2


def test_same_seed_same_result_other_seed_other_result() -> None:
    config = PPOConfig(iterations=3, episodes_per_batch=16, epochs=2, minibatches=2, seed=7)
    env = SurrogateVecEnv(small_surrogate(), FesTask(), num_envs=16)
    a, b = train(env, config), train(env, config)
    for pa, pb in zip(a.actor.state_dict().values(), b.actor.state_dict().values(), strict=True):
        assert torch.equal(pa, pb)
    assert a.history == b.history
    c = train(env, PPOConfig(iterations=3, episodes_per_batch=16, epochs=2, minibatches=2, seed=8))
    assert not torch.equal(a.actor[0].weight, c.actor[0].weight)


def test_papers_budget_is_the_default() -> None:
    c = PPOConfig()
    assert (c.horizon, c.episodes_per_batch, c.iterations, c.gamma, c.clip) == (50, 100, 150, 0.99, 0.2)
    assert c.batch_size == 5000 and c.hidden == (26, 26)


def test_batch_must_match_the_environment() -> None:
    with pytest.raises(ValueError, match="episodes per step"):
        train(_env(), PPOConfig(episodes_per_batch=100))


@pytest.mark.parametrize("entropy_coef", [0.0, 0.01])
def test_hand_written_gradient_is_autograds(entropy_coef: float) -> None:
    """The loss's gradient by hand equals autograd's on the same loss, clipped ratios included."""
    from dataclasses import replace

    from spinal.tools.train.ppo import loss_gradient, mlp

    config = replace(PPOConfig(), entropy_coef=entropy_coef)
    torch.manual_seed(3)
    actor, critic = mlp((3, 26, 26, 3), out_gain=1.0), mlp((3, 26, 26, 1), out_gain=1.0)
    m = 200
    obs, adv, ret = torch.randn(m, 3), torch.randn(m), torch.randn(m)
    act = torch.randint(0, 3, (m,))
    with torch.no_grad():  # old log-probabilities half a nat off, so many ratios leave [1 − ε, 1 + ε]
        old = torch.log_softmax(actor(obs), -1).gather(1, act[:, None]).squeeze(1) + 0.5 * torch.randn(m)
    logp_all = torch.log_softmax(actor(obs), -1)
    ratio = torch.exp(logp_all.gather(1, act[:, None]).squeeze(1) - old)
    assert ((ratio < 1 - config.clip) | (ratio > 1 + config.clip)).float().mean() > 0.3
    clipped = torch.clamp(ratio, 1 - config.clip, 1 + config.clip)
    loss = -torch.min(ratio * adv, clipped * adv).mean()
    loss = loss + config.value_coef * ((critic(obs).squeeze(-1) - ret) ** 2).mean()
    loss = loss + entropy_coef * (logp_all.exp() * logp_all).sum(-1).mean()
    loss.backward()

    def weights(net: torch.nn.Sequential) -> list[torch.Tensor]:
        return [p.detach() for p in net.parameters()]

    grads = ([torch.empty_like(w) for w in weights(actor)], [torch.empty_like(w) for w in weights(critic)])
    loss_gradient(weights(actor), weights(critic), (obs, act, old, adv, ret), config, grads)
    for net, mine in zip((actor, critic), grads, strict=True):
        for p, g in zip(net.parameters(), mine, strict=True):
            torch.testing.assert_close(g, p.grad, rtol=1e-4, atol=1e-6)


def test_flat_adam_is_torchs_adam() -> None:
    from spinal.tools.train.ppo import FlatAdam

    torch.manual_seed(5)
    mine = torch.randn(50)
    theirs = mine.clone().requires_grad_(True)
    reference = torch.optim.Adam([theirs], lr=3e-4, eps=1e-5)
    adam = FlatAdam(mine, 3e-4, 1e-5)
    for _ in range(20):
        grad = torch.randn(50)
        theirs.grad = grad.clone()
        reference.step()
        adam.step(grad)
    torch.testing.assert_close(mine, theirs.detach(), rtol=1e-5, atol=1e-7)
