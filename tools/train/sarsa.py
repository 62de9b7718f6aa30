"""Cooperative multi-agent SARSA(λ) with tile coding, for position and stiffness at once (seed 002 IV, V-E).

Four independent learners share one environment and one scalar reward: three pneumatic agents (each
adds −0.2, 0 or +0.2 bar to its chamber, kept in 0.9–1.7 bar) and one tendon agent (it sets the
switching servo to one configuration's angle: 50° for I, 0° for II). Each agent has its own Q over the
tile-coded state (R, φ, θ, S): Q_i(s, a) = Σ_t w_i[slot_t(s), a], with the slots from one open-addressed
index table. The environment is the memory (V-C, IV-F synthetic roll-outs): the joint action moves the
actuation by one grid step, and the memory says where the tip is and how stiff it is. The reward is
the multi-dimensional matrix of V-D (`sarsa_reward`).

Per step, for every agent at once (Eq. 3–5, γ = 1 over the finite horizon of IV-A):
    δ_i = r + Q_i(s', a'_i) − Q_i(s, a_i)        (Q_i(s', ·) = 0 when s' absorbs)
    e_i ← γλ e_i + 1[slots of s, a_i]             (accumulating traces)
    w_i ← w_i + α δ_i e_i
Each actor is ε-greedy on its own Q, ε starts at 0.1 and halves each time the goal is reached by the
learned joint policy: after an episode that reached it, the greedy critics alone are rolled out on the
memory from the start, and ε halves when they reach the goal in no more joint actions than the plan
(whose way they then become). Halving at every episode that reached the goal, where the replayed plan
reaches it every time, drove ε to 2·10⁻⁹¹ and froze the first, long plans. The weights start at 0,
optimistic since every return is ≤ 0. Intermediate goals (IV-D): whenever a joint action lands in a
region whose value beats every one met before (or the goal by a shorter way), the joint actions that led
there become the first ones taken from the next episode on, so the policy is learned in temporal order;
on the plan each actor is ε-greedy about the plan's action, so shorter ways can still be found.
300 episodes of at most 20 trials (steps) each. The greedy joint policy (plan, then argmax Q) is what
`export_bundle` writes as a `tile_q` policy file.
"""

from __future__ import annotations

import itertools
import time
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

from spinal.firmware_host.rigs.soft_arm.spec import ACTIONS  # the rig's own set points, by name
from spinal.policies import tile_q
from spinal.policies.bundle import Manifest, pack_bundle
from spinal.policies.contract import Contract, Signal
from spinal.policies.tiles import IndexTable, TileCoder, TileSpec
from spinal.tools.identify.soft_memory import TRACKER_ORIGIN_MM, Memory
from spinal.tools.train.sarsa_reward import RewardMatrix, reward_matrix

ALGORITHM = "cooperative-sarsa-lambda-tile-coding"
RIG = "soft_arm"
AGENTS = ("P1", "P2", "P3", "tendon")
COLUMNS = 3  # the most actions an agent has (the pneumatic agents' three)
EPSILON_RULES = ("greedy goal", "any goal")


@dataclass(frozen=True)
class SarsaConfig:
    """Seed 002's learning parameters (and ours where it gives none); goes verbatim into provenance."""

    seed: int = 0
    episodes: int = 300
    trials: int = 20  # steps per episode
    alpha: float = 0.16  # per weight: each of the 4 active tiles moves by α·δ·e
    trace_decay: float = 0.9  # λ
    gamma: float = 1.0  # finite horizon (IV-A)
    epsilon: float = 0.1
    epsilon_factor_on_goal: float = 0.5  # "reduced by half every time the goal is reached" ...
    epsilon_halves_on: str = "greedy goal"  # ... by the greedy critics (ours); "any goal": every episode's
    explore_on_plan: bool = True  # each actor ε-greedy about the plan's action (False: the plan replayed)
    tiles: tuple[int, ...] = (10, 10, 20, 35)  # R, φ, θ, S
    tilings: int = 4
    range_margin: float = 0.05  # tile ranges: the memory's span of each variable, widened by 5% a side
    table_bits: int = 12  # 4096 slots; 250 entries × 4 tilings use at most 1000
    initial_weight: float = 0.0  # optimistic: every return is ≤ 0
    pressure_step_bar: float = 0.2
    position_edges_mm: tuple[float, ...] = (1.5, 3.0, 6.0, 12.0)
    stiffness_edges_n_per_cm: tuple[float, ...] = (0.2, 0.4, 0.8, 1.6)
    worst_reward: float = -1e3
    position_only: bool = False  # V-F's contrast: only the position objective absorbs
    intermediate_goals: bool = True  # IV-D
    # Execution on the rig at 50 Hz: settle on the start for 1.5 s, then decide at the paper's 2 Hz.
    settle_ticks: int = 75
    decision_ticks: int = 25

    def __post_init__(self) -> None:
        if self.epsilon_halves_on not in EPSILON_RULES:
            raise ValueError(f"epsilon_halves_on = {self.epsilon_halves_on!r}: one of {EPSILON_RULES}")


@dataclass(frozen=True)
class Target:
    """Where to go: a tip position (mm, module frame) and an axial stiffness (N/cm)."""

    tip_mm: tuple[float, float, float]
    stiffness_n_per_cm: float


@dataclass
class SarsaTask:
    """The memory as an environment: rewards, absorbing states and tile inputs of every entry."""

    memory: Memory
    start: int
    target: Target
    matrix: RewardMatrix
    spec: TileSpec
    x: np.ndarray  # (N, 4) R, φ, θ, S
    reward: np.ndarray  # (N,)
    absorbing: np.ndarray  # (N,) bool
    position_error_mm: np.ndarray
    stiffness_error: np.ndarray


def make_task(memory: Memory, start: int, target: Target, cfg: SarsaConfig) -> SarsaTask:
    """The environment for one start entry and target; the tile ranges are the memory's own."""
    steps = np.diff(memory.levels_bar)
    if not np.allclose(steps, cfg.pressure_step_bar):
        raise ValueError(f"the memory's levels {memory.levels_bar} are not {cfg.pressure_step_bar} bar apart")
    x = memory.state()
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = np.maximum(hi - lo, 1e-9) * cfg.range_margin
    spec = TileSpec(tuple(lo - pad), tuple(hi + pad), cfg.tiles, cfg.tilings)
    matrix = reward_matrix(
        cfg.position_edges_mm, cfg.stiffness_edges_n_per_cm, cfg.position_only, cfg.worst_reward
    )
    pos_err = np.linalg.norm(memory.flat_tip() - np.asarray(target.tip_mm), axis=1)
    stiff_err = memory.flat_stiffness() - target.stiffness_n_per_cm
    reward, absorbing = matrix.reward(pos_err, stiff_err)
    return SarsaTask(memory, start, target, matrix, spec, x, reward, absorbing, pos_err, stiff_err)


@dataclass
class SarsaResult:
    """The learned critics and how learning went, episode by episode."""

    config: SarsaConfig
    task: SarsaTask
    weights: np.ndarray  # (4, capacity, 3)
    table: IndexTable
    plan: np.ndarray  # (P, 4) joint action columns from the start (IV-D)
    returns: np.ndarray  # (episodes,)
    steps: np.ndarray  # (episodes,)
    reached: np.ndarray  # (episodes,) bool
    epsilon: np.ndarray  # (episodes,) at the episode's start
    wall_s: float
    cpu_s: float
    first_goal_episode: int | None
    first_goal_wall_s: float | None
    lookups: int = 0
    greedy: dict = field(default_factory=dict)


class _Agents:
    """The four critics' weights and traces as (agent, slot, column) arrays, updated together."""

    def __init__(self, cfg: SarsaConfig, memory: Memory) -> None:
        self.count = np.array([3, 3, 3, len(memory.configs)])
        self.valid = np.arange(COLUMNS)[None, :] < self.count[:, None]
        cap = 1 << cfg.table_bits
        self.w = np.full((len(AGENTS), cap, COLUMNS), cfg.initial_weight)
        self.e = np.zeros_like(self.w)
        self._rows = np.arange(len(AGENTS))[:, None]

    def q(self, slots: np.ndarray) -> np.ndarray:
        """(4, 3) action values at a state's slots; invalid columns −inf."""
        return np.where(self.valid, self.w[:, slots, :].sum(axis=1), -np.inf)

    def update(self, slots: np.ndarray, columns: np.ndarray, delta: np.ndarray, cfg: SarsaConfig) -> None:
        self.e *= cfg.gamma * cfg.trace_decay
        self.e[self._rows, slots[None, :], columns[:, None]] += 1.0
        self.w += cfg.alpha * delta[:, None, None] * self.e


def _without_cycles(visited: list[int], taken: list[np.ndarray]) -> list[np.ndarray]:
    """The joint actions from the start to the last state visited, with every loop cut out: the memory is
    deterministic, so a stretch that comes back to a state it left changes nothing but the time."""
    first: dict[int, int] = {}
    keep: list[int] = []  # indices into `taken`
    states = [visited[0]]
    first[visited[0]] = 0
    for k, s in enumerate(visited[1:]):
        if s in first:
            cut = first[s]
            for dropped in states[cut + 1 :]:
                del first[dropped]
            states, keep = states[: cut + 1], keep[:cut]
        else:
            first[s] = len(states)
            states.append(s)
            keep.append(k)
    return [taken[k] for k in keep]


def _next_state(memory: Memory, s: int, columns: np.ndarray, levels: int) -> int:
    """Joint action on the memory grid: each chamber ±1 level or none (clipped), the configuration set."""
    _, lv = memory.entry(s)
    moved = np.clip(np.asarray(lv) + columns[:3] - 1, 0, levels - 1)
    return memory.index(int(columns[3]), (int(moved[0]), int(moved[1]), int(moved[2])))


def shortest_path(task: SarsaTask) -> int | None:
    """The fewest joint actions from the start to an absorbing entry on the memory (breadth-first over
    its 250 entries and 54 joint actions), the yardstick for a plan's length; None if none is reachable."""
    memory, levels = task.memory, task.memory.levels_bar.size
    columns = (range(COLUMNS),) * 3 + (range(len(memory.configs)),)
    joints = [np.array(c) for c in itertools.product(*columns)]
    depth = {task.start: 0}
    frontier = deque([task.start])
    while frontier:
        s = frontier.popleft()
        if task.absorbing[s]:
            return depth[s]
        for a in joints:
            s2 = _next_state(memory, s, a, levels)
            if s2 not in depth:
                depth[s2] = depth[s] + 1
                frontier.append(s2)
    return None


def train(task: SarsaTask, cfg: SarsaConfig) -> SarsaResult:
    """The whole schedule on one target; the same config and task give the same result. A start that
    already absorbs has nothing to learn: no episode runs, and the policy holds the start."""
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    memory = task.memory
    levels = memory.levels_bar.size
    rng = np.random.default_rng(cfg.seed)
    coder = TileCoder(task.spec)
    keys = coder.keys(task.x)  # (N, T): pure, so computed once
    table = IndexTable(cfg.table_bits)
    slot_of = np.full(keys.shape, -1, dtype=np.int64)
    agents = _Agents(cfg, memory)
    rows = np.arange(len(AGENTS))
    lookups = 0

    def slots(s: int) -> np.ndarray:
        if slot_of[s, 0] < 0:  # first visit: the state's tiles join the index table
            slot_of[s] = table.insert(keys[s])
        return slot_of[s]

    def choose(q: np.ndarray, epsilon: float, planned: np.ndarray | None = None) -> np.ndarray:
        """ε-greedy per actor; on the plan, the plan's action is the one each actor exploits."""
        if planned is not None and not cfg.explore_on_plan:
            return planned
        noisy = q + rng.random(q.shape) * 1e-9  # ties broken at random (all start equal)
        greedy = np.argmax(noisy, axis=1) if planned is None else planned
        explore = rng.random(len(AGENTS)) < epsilon
        random_col = (rng.random(len(AGENTS)) * agents.count).astype(np.int64)
        return np.where(explore, random_col, greedy)

    def greedy_way() -> list[np.ndarray] | None:
        """The critics' own way from the start to the goal on the memory (the executor's first maxima)."""
        s, way = task.start, []
        for _ in range(cfg.trials):
            a = np.argmax(agents.q(slots(s)), axis=1)
            way.append(a)
            s = _next_state(memory, s, a, levels)
            if task.absorbing[s]:
                return way
        return None

    eps = cfg.epsilon
    plan: list[np.ndarray] = []
    best = float(task.reward[task.start])
    returns = np.zeros(cfg.episodes)
    steps = np.zeros(cfg.episodes, dtype=np.int64)
    reached = np.zeros(cfg.episodes, dtype=bool)
    eps_log = np.zeros(cfg.episodes)
    first_goal: tuple[int, float] | None = None
    for ep in range(0 if task.absorbing[task.start] else cfg.episodes):
        eps_log[ep] = eps
        agents.e[:] = 0.0
        episode_plan = list(plan)
        taken: list[np.ndarray] = []
        s = task.start
        visited = [s]
        slots_s = slots(s)
        q_s = agents.q(slots_s)
        a = choose(q_s, eps, episode_plan[0] if episode_plan else None)
        lookups += 1
        total = 0.0
        for k in range(cfg.trials):
            s2 = _next_state(memory, s, a, levels)
            taken.append(a)
            r = float(task.reward[s2])
            total += r
            done = bool(task.absorbing[s2])
            visited.append(s2)
            if cfg.intermediate_goals and r >= best:
                way = _without_cycles(visited, taken)
                if r > best or len(way) < len(plan):
                    best, plan = r, way
            if done:
                delta = r - q_s[rows, a]
                agents.update(slots_s, a, delta, cfg)
                reached[ep] = True
                if cfg.epsilon_halves_on == "any goal":
                    eps *= cfg.epsilon_factor_on_goal
                if first_goal is None:
                    first_goal = (ep, time.perf_counter() - t_wall)
                break
            slots_2 = slots(s2)
            q_2 = agents.q(slots_2)
            lookups += 1
            a2 = choose(q_2, eps, episode_plan[k + 1] if k + 1 < len(episode_plan) else None)
            delta = r + cfg.gamma * q_2[rows, a2] - q_s[rows, a]
            agents.update(slots_s, a, delta, cfg)
            s, a, slots_s = s2, a2, slots_2
            q_s = agents.q(slots_s)
        returns[ep], steps[ep] = total, len(taken)
        if reached[ep] and cfg.epsilon_halves_on == "greedy goal":
            way = greedy_way()
            if way is not None and (not plan or len(way) <= len(plan) or not cfg.intermediate_goals):
                eps *= cfg.epsilon_factor_on_goal  # the critics reach the goal as fast as any way found
                if cfg.intermediate_goals:
                    plan = way  # a joint policy that reached the goal by a way no longer (IV-D)
    result = SarsaResult(
        cfg,
        task,
        agents.w,
        table,
        np.array(plan, dtype=np.int64).reshape(-1, len(AGENTS)),
        returns,
        steps,
        reached,
        eps_log,
        time.perf_counter() - t_wall,
        time.process_time() - t_cpu,
        None if first_goal is None else first_goal[0],
        None if first_goal is None else first_goal[1],
        lookups,
    )
    result.greedy = rollout_on_memory(result)
    result.greedy["critics_alone"] = rollout_on_memory(result, use_plan=False)
    return result


# --- The exported joint policy ----------------------------------------------------------------------


def payload(result: SarsaResult, use_plan: bool = True) -> tile_q.TileQPayload:
    """The greedy joint policy as the executor's payload; without the plan, the critics alone decide."""
    cfg, task, memory = result.config, result.task, result.task.memory
    switching = memory.switching_servo
    values = np.zeros((len(AGENTS), COLUMNS))
    values[:3] = (-cfg.pressure_step_bar, 0.0, cfg.pressure_step_bar)
    values[3, : len(memory.configs)] = memory.servo_deg[:, switching]
    start_servo, start_bar = memory.actuation(task.start)
    lo_bar, hi_bar = memory.levels_bar[0], memory.levels_bar[-1]
    return tile_q.TileQPayload(
        lo=np.array(task.spec.lo),
        hi=np.array(task.spec.hi),
        tiles=np.array(task.spec.tiles),
        tilings=task.spec.tilings,
        table_keys=result.table.keys.copy(),
        weights=result.weights.copy(),
        initial_weight=cfg.initial_weight,
        agent_setpoint=np.array([3, 4, 5, switching]),
        agent_mode=np.array([tile_q.ADD, tile_q.ADD, tile_q.ADD, tile_q.SET]),
        action_values=values,
        action_count=np.array([3, 3, 3, len(memory.configs)]),
        tendon_agent=3,
        stiffness_map=memory.stiffness_n_per_cm.copy(),
        levels_bar=memory.levels_bar.copy(),
        pressure_setpoints=np.array([3, 4, 5]),
        origin_mm=TRACKER_ORIGIN_MM.copy(),
        start=np.concatenate([start_servo, start_bar]),
        lower=np.array([0.0, 0.0, 0.0, lo_bar, lo_bar, lo_bar]),
        upper=np.array([90.0, 90.0, 90.0, hi_bar, hi_bar, hi_bar]),
        target=np.array([*task.target.tip_mm, task.target.stiffness_n_per_cm]),
        tolerance=np.array([cfg.position_edges_mm[0], cfg.stiffness_edges_n_per_cm[0]]),
        position_only=cfg.position_only,
        plan=result.plan.copy() if use_plan else np.zeros((0, len(AGENTS)), dtype=np.int64),
        settle_ticks=cfg.settle_ticks,
        decision_ticks=cfg.decision_ticks,
        max_decisions=cfg.trials,
    )


def contract_signals() -> tuple[tuple[Signal, ...], tuple[Signal, ...]]:
    return tuple(Signal(n, u) for n, u in tile_q.OBSERVATIONS), tuple(Signal(n, u) for n, u in ACTIONS)


def export_bundle(
    result: SarsaResult, name: str = "soft-sarsa", version: str = "1", use_plan: bool = True
) -> bytes:
    """The policy file: manifest with contract and provenance (this config verbatim), payload, hash;
    `use_plan=False` leaves the plan out (the critics alone, to see what they learned)."""
    observations, actions = contract_signals()
    task = result.task
    provenance = {
        "algorithm": ALGORITHM,
        "hyperparameters": asdict(result.config),
        "seed": result.config.seed,
        "data": {"memory_sha256": task.memory.digest(), "memory_source": task.memory.source},
        "memory_seed": task.memory.seed,
        "start_entry": task.start,
        "target": {"tip_mm": list(task.target.tip_mm), "stiffness_n_per_cm": task.target.stiffness_n_per_cm},
        "reward_matrix": task.matrix.values.tolist(),
        "learning": learning_summary(result),
        "plan_in_policy": use_plan,
    }
    manifest = Manifest(
        name=name,
        version=version,
        rig=RIG,
        rate_hz=50.0,
        kind=tile_q.KIND,
        observations=observations,
        actions=actions,
        provenance=provenance,
    )
    return pack_bundle(manifest, tile_q.encode_payload(payload(result, use_plan)))


def rollout_on_memory(
    result: SarsaResult, use_plan: bool = True, noise_mm: float = 0.0, rng: np.random.Generator | None = None
) -> dict:
    """The exported executor itself on the memory (a synthetic roll-out): tips from the table after
    each decision, as if the arm settled exactly where the memory says (plus, with `noise_mm`, a
    tracker's Gaussian noise on each reading). Without the plan, the critics alone decide from the start
    (how much of the policy the Q tables carry)."""
    rng = rng if rng is not None else np.random.default_rng(0)
    p = payload(result, use_plan)
    observations, actions = contract_signals()
    policy = tile_q.TileQPolicy(Contract(RIG, 50.0, observations, actions), p)
    memory = result.task.memory
    out = np.zeros(len(ACTIONS))
    s = result.task.start
    path = [s]
    tick = p.settle_ticks
    for _ in range(p.max_decisions + 1):
        reading = memory.flat_tip()[s] + (rng.normal(0.0, noise_mm, 3) if noise_mm > 0 else 0.0)
        policy.step(reading, tick, out)
        if policy.solved_tick is not None:
            break
        s = _entry_of(memory, out)
        path.append(s)
        tick += p.decision_ticks
    last = path[-1]
    return {
        "path": [int(v) for v in path],
        "decisions": policy.decisions,
        "solved": policy.solved_tick is not None,
        "position_error_mm": float(result.task.position_error_mm[last]),
        "stiffness_error_n_per_cm": float(result.task.stiffness_error[last]),
    }


def _entry_of(memory: Memory, setpoints: np.ndarray) -> int:
    """The memory entry the executor's set points name."""
    switching = memory.switching_servo
    config = int(np.argmin(np.abs(memory.servo_deg[:, switching] - setpoints[switching])))
    levels = np.rint((setpoints[3:6] - memory.levels_bar[0]) / (memory.levels_bar[1] - memory.levels_bar[0]))
    return memory.index(config, tuple(int(v) for v in levels))


def learning_summary(result: SarsaResult) -> dict:
    return {
        "episodes": int(result.config.episodes),
        "goal_reached_episodes": int(result.reached.sum()),
        "first_goal_episode": result.first_goal_episode,
        "first_goal_wall_s": None if result.first_goal_wall_s is None else round(result.first_goal_wall_s, 3),
        "final_epsilon": float(result.epsilon[-1]),
        "plan_length": len(result.plan),
        "shortest_path": shortest_path(result.task),
        "tiles_in_table": int(result.table.count),
        "q_evaluations": result.lookups,
        "wall_s": round(result.wall_s, 3),
        "cpu_s": round(result.cpu_s, 3),
        "greedy_on_memory": result.greedy,
    }
