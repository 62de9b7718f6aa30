"""Cooperative SARSA(λ) on a memory (seed 002 IV, V-D, V-E): the reward matrix by hand, learning that
improves the return, the same result for the same seed, and the intermediate-goal plan.

The memory here is synthetic (labelled so): the plant's own V-C table is nearly linear in the three
pressures in each configuration (fitted to the emulator's table, seed 1, residuals ≤ 0.5 mm and 0.04 N/cm),
so these tests use that linear fit and need no MuJoCo.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spinal.tools.identify.soft_memory import CONFIG_SERVO_DEG, LEVELS_BAR, Memory
from spinal.tools.train import sarsa
from spinal.tools.train.sarsa_reward import region_values, reward_matrix

# Per configuration: [offset; ∂/∂P1; ∂/∂P2; ∂/∂P3] of (x mm, y mm, z mm, S N/cm), from the emulator's table.
LINEAR_FIT = {
    "I": [
        [-21.50, 0.18, 159.41, 4.34],
        [0.01, 0.00, 0.36, 1.17],
        [1.08, -1.44, 0.64, 1.25],
        [1.08, 1.42, 0.63, 1.26],
    ],
    "II": [
        [-8.72, -14.79, 154.38, 4.91],
        [-3.14, -3.83, 0.75, 1.15],
        [-0.62, -3.21, 0.70, 1.21],
        [3.26, 6.16, 0.48, 1.59],
    ],
}


def synthetic_memory() -> Memory:
    """The V-C table from the linear fit of the emulator's (no physics run)."""
    n = LEVELS_BAR.size
    grid = np.stack(np.meshgrid(LEVELS_BAR, LEVELS_BAR, LEVELS_BAR, indexing="ij"), -1) - 0.9
    tips, stiff = [], []
    for c in ("I", "II"):
        fit = np.array(LINEAR_FIT[c])
        values = fit[0] + grid.reshape(-1, 3) @ fit[1:]
        tips.append(values[:, :3].reshape(n, n, n, 3))
        stiff.append(values[:, 3].reshape(n, n, n))
    servo = np.array([CONFIG_SERVO_DEG[c] for c in ("I", "II")])
    return Memory(("I", "II"), servo, LEVELS_BAR.copy(), np.array(tips), np.array(stiff), "synthetic", 1)


MEMORY = synthetic_memory()
START = MEMORY.index(0, (0, 0, 0))


def target_of(entry: int) -> sarsa.Target:
    return sarsa.Target(tuple(MEMORY.flat_tip()[entry]), float(MEMORY.flat_stiffness()[entry]))


# --- the reward matrix --------------------------------------------------------------------------------


def test_region_values_fall_by_powers_of_ten() -> None:
    assert region_values().tolist() == [0.0, -1.0, -10.0, -100.0, -1000.0]


def test_reward_matrix_by_hand() -> None:
    m = reward_matrix()
    assert m.values[0, 0] == 0.0 and m.absorbing[0, 0]
    assert m.absorbing.sum() == 1
    assert m.values[1, 0] == -1.0 and m.values[0, 1] == -1.0
    assert m.values[2, 3] == -10.0 - 100.0
    assert m.values[4, 4] == -2000.0
    # Edges: within 1.5 mm and 0.2 N/cm absorbs (on the edge counts as inside), just outside does not.
    r, done = m.reward(np.array([1.5, 1.51, 0.0, 2.9, 13.0]), np.array([-0.2, 0.0, 0.21, 0.5, 5.0]))
    assert r.tolist() == [0.0, -1.0, -1.0, -1.0 - 10.0, -2000.0]
    assert done.tolist() == [True, False, False, False, False]


def test_position_only_matrix_absorbs_whatever_the_stiffness() -> None:
    m = reward_matrix(position_only=True)
    assert m.absorbing[0].all() and not m.absorbing[1:].any()
    r, done = m.reward(np.array([1.0, 1.0, 7.0]), np.array([0.0, 3.0, 3.0]))
    assert r.tolist() == [0.0, 0.0, -100.0] and done.tolist() == [True, True, False]


def test_bad_edges_are_refused() -> None:
    with pytest.raises(ValueError, match="increasing"):
        reward_matrix(position_edges_mm=(1.5, 1.0, 6.0, 12.0))


# --- learning -------------------------------------------------------------------------------------------


def test_make_task_takes_the_tile_ranges_from_the_memory() -> None:
    task = sarsa.make_task(MEMORY, START, target_of(200), sarsa.SarsaConfig())
    x = MEMORY.state()
    assert (np.array(task.spec.lo) < x.min(axis=0)).all() and (np.array(task.spec.hi) > x.max(axis=0)).all()
    assert task.spec.tiles == (10, 10, 20, 35) and task.spec.tilings == 4
    assert task.spec.lo[0] >= 0.36 and task.spec.hi[0] <= 0.46  # R in the paper's range after the offset
    assert task.spec.lo[2] >= 0.0 and task.spec.hi[2] <= 90.0
    assert task.absorbing[200] and task.reward[200] == 0.0


def test_learning_improves_the_return_and_the_critics_learn_the_way() -> None:
    cfg = sarsa.SarsaConfig(seed=3)
    result = sarsa.train(sarsa.make_task(MEMORY, START, target_of(237), cfg), cfg)
    assert result.returns[-10:].mean() > result.returns[:10].mean()
    assert result.epsilon[-1] < result.epsilon[0]  # halved each time the critics reached the goal
    assert result.greedy["solved"]
    assert result.greedy["critics_alone"]["solved"]  # greedy Q from the start, without the plan


@pytest.mark.parametrize("entry", [237, 116, 62, 200, 30])
def test_plans_shorten_to_at_most_twice_the_shortest_path(entry: int) -> None:
    """Each actor explores about the plan, so shorter ways are found, and ε halves only once the critics
    themselves reach the goal as fast as the plan (halving at every goal the replayed plan reached drove
    ε to 2·10⁻⁹¹ within the run, and plans up to 13 times the shortest path stayed as first found)."""
    cfg = sarsa.SarsaConfig(seed=1)
    task = sarsa.make_task(MEMORY, START, target_of(entry), cfg)
    result = sarsa.train(task, cfg)
    shortest = sarsa.shortest_path(task)
    assert shortest is not None and 1 <= len(result.plan) <= 2 * shortest
    assert result.greedy["critics_alone"]["solved"]
    assert sarsa.learning_summary(result)["shortest_path"] == shortest


def test_shortest_path_by_hand() -> None:
    """A chamber moves one level per action, all at once, and the configuration switches with them: the
    way from (I, 0, 0, 0) to (II, 2, 4, 1) takes max(2, 4, 1) = 4 joint actions."""
    goal = MEMORY.index(1, (2, 4, 1))
    task = sarsa.make_task(MEMORY, START, target_of(goal), sarsa.SarsaConfig())
    near = np.flatnonzero(task.absorbing)
    expected = min(max(MEMORY.entry(int(s))[1]) for s in near)
    assert sarsa.shortest_path(task) == expected <= 4


def test_same_seed_same_learning_other_seed_other() -> None:
    cfg = sarsa.SarsaConfig(seed=5, episodes=30)
    task = sarsa.make_task(MEMORY, START, target_of(137), cfg)
    a, b = sarsa.train(task, cfg), sarsa.train(task, cfg)
    assert np.array_equal(a.weights, b.weights) and np.array_equal(a.plan, b.plan)
    assert np.array_equal(a.returns, b.returns)
    c = sarsa.train(task, dataclasses.replace(cfg, seed=6))
    assert not np.array_equal(a.weights, c.weights)


def test_the_plan_is_the_way_to_the_best_region_without_loops() -> None:
    cfg = sarsa.SarsaConfig(seed=1, episodes=25)
    task = sarsa.make_task(MEMORY, START, target_of(116), cfg)
    result = sarsa.train(task, cfg)
    s, visited = START, [START]
    for joint in result.plan:
        s = sarsa._next_state(MEMORY, s, joint, LEVELS_BAR.size)
        visited.append(s)
    assert len(set(visited)) == len(visited)  # no state twice
    assert task.absorbing[visited[-1]]  # the goal was reached, so the plan ends on it
    assert result.greedy["path"] == visited


def test_without_intermediate_goals_there_is_no_plan() -> None:
    cfg = sarsa.SarsaConfig(seed=2, episodes=20, intermediate_goals=False)
    result = sarsa.train(sarsa.make_task(MEMORY, START, target_of(62), cfg), cfg)
    assert result.plan.shape == (0, 4)


def test_critics_update_only_the_tiles_of_visited_states() -> None:
    cfg = sarsa.SarsaConfig(seed=4, episodes=10)
    result = sarsa.train(sarsa.make_task(MEMORY, START, target_of(30), cfg), cfg)
    used = result.table.keys != -1
    assert (result.weights[:, ~used, :] == 0.0).all()
    assert (result.weights[3, :, 2] == 0.0).all()  # the tendon agent has two actions, not three
    assert result.table.count <= 4 * MEMORY.size


def test_a_start_on_the_target_learns_nothing_and_holds() -> None:
    cfg = sarsa.SarsaConfig()
    result = sarsa.train(sarsa.make_task(MEMORY, START, target_of(START), cfg), cfg)
    assert (result.weights == 0).all() and len(result.plan) == 0 and not result.reached.any()
    assert result.greedy["solved"] and result.greedy["decisions"] == 0


@pytest.mark.slow
def test_a_short_run_improves_the_return_on_the_emulators_memory() -> None:
    """The same on the V-C table measured on the plant (250 rest poses and probe pushes, ~10 s of CPU)."""
    from spinal.tools.identify import soft_memory
    from spinal.tools.learn.backends import make_backend

    with make_backend("local") as backend:
        memory = soft_memory.collect(backend, "plant", seed=1)
    start = memory.index(0, (0, 0, 0))
    target = sarsa.Target(tuple(memory.flat_tip()[237]), float(memory.flat_stiffness()[237]))
    cfg = sarsa.SarsaConfig(seed=0, episodes=40)
    result = sarsa.train(sarsa.make_task(memory, start, target, cfg), cfg)
    assert result.returns[-10:].mean() > result.returns[:10].mean()
    assert result.greedy["solved"]
