"""The `tile_q` policy: the greedy joint policy of cooperative SARSA(λ) over tile-coded Q (seed 002 IV, V-E).

Every agent drives one set point: a pneumatic agent adds one of {−0.2, 0, +0.2} bar to its chamber's
pressure, the tendon agent sets its servo to one of its angles. The state is the paper's (R, φ, θ, S):
the tracker's tip position in spherical coordinates about the tracker's origin, and the axial
stiffness, which no sensor gives while the arm moves, so it is read from the memory's stiffness map
(V-C) at the executor's own set points, as in the synthetic rollouts it was learned on. Each agent's Q
is the sum over tilings of its weights at the tiles' slots in the index table saved with them.

On the rig the executor commands the start configuration, lets it settle, then decides every
`decision_ticks` (the module must come to rest between moves, as the memory's transitions assume):
first the intermediate-goal plan of IV-D, then greedily. It holds once the state is absorbing (within
the tolerances of its target) or after `max_decisions`, so a probe push that follows measures a still arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from spinal.policies.arrays import decode_array, encode_array
from spinal.policies.contract import Contract
from spinal.policies.tiles import EMPTY, IndexTable, ScalarTileCoder, TileSpec

KIND = "tile_q"
OBSERVATIONS: tuple[tuple[str, str], ...] = (("tip.x_mm", "mm"), ("tip.y_mm", "mm"), ("tip.z_mm", "mm"))
ADD, SET = 0, 1  # agent modes: add the action's value to the set point, or set the set point to it


class TileQError(ValueError):
    """A tile_q payload whose arrays do not fit each other or the contract."""


def spherical_state(tip_mm: np.ndarray, origin_mm: np.ndarray) -> np.ndarray:
    """Tip positions (…, 3) in mm, module frame → R (m), φ (deg, 0–360), θ (deg from the tracker z)."""
    v = (np.asarray(tip_mm, dtype=np.float64) - origin_mm) * 1e-3
    r = np.linalg.norm(v, axis=-1)
    phi = np.degrees(np.arctan2(v[..., 1], v[..., 0])) % 360.0
    theta = np.degrees(np.arccos(np.clip(v[..., 2] / r, -1.0, 1.0)))
    return np.stack([r, phi, theta], axis=-1)


@dataclass(frozen=True)
class TileQPayload:
    """Everything the executor needs; shapes: A agents, K action columns, C tendon configurations,
    L pressure levels, U set points (the contract's actions), capacity = 2**bits table slots."""

    lo: np.ndarray  # (4,) tile ranges of R (m), φ (deg), θ (deg), S (N/cm)
    hi: np.ndarray  # (4,)
    tiles: np.ndarray  # (4,) tiles per dimension
    tilings: int
    table_keys: np.ndarray  # (capacity,) int64, EMPTY where free
    weights: np.ndarray  # (A, capacity, K)
    initial_weight: float  # Q of a tile the table never saw
    agent_setpoint: np.ndarray  # (A,) which set point each agent drives
    agent_mode: np.ndarray  # (A,) ADD or SET
    action_values: np.ndarray  # (A, K) bar for ADD agents, deg for SET agents
    action_count: np.ndarray  # (A,) valid columns per agent (the first ones)
    tendon_agent: int  # the SET agent whose column picks the stiffness map's configuration
    stiffness_map: np.ndarray  # (C, L, L, L) N/cm, by configuration and P1, P2, P3 level
    levels_bar: np.ndarray  # (L,) the pressure levels of the map
    pressure_setpoints: np.ndarray  # (3,) which set points are P1, P2, P3
    origin_mm: np.ndarray  # (3,) tracker origin in the module frame
    start: np.ndarray  # (U,) set points of the start configuration
    lower: np.ndarray  # (U,)
    upper: np.ndarray  # (U,)
    target: np.ndarray  # (4,) x, y, z (mm), stiffness (N/cm)
    tolerance: np.ndarray  # (2,) mm, N/cm: the absorbing region
    position_only: bool
    plan: np.ndarray  # (P, A) int: joint action columns taken first (IV-D's intermediate goals)
    settle_ticks: int
    decision_ticks: int
    max_decisions: int

    def __post_init__(self) -> None:
        # Every float the executor computes with: a NaN weight or value would decide without deciding.
        floats = {name: np.asarray(getattr(self, name)) for name in _FLOATS}
        bad = [name for name, x in floats.items() if not np.isfinite(x).all()]
        if bad:
            raise TileQError(f"tile_q payload holds NaN or Inf in {bad}")
        a, k = self.action_values.shape
        cap = self.table_keys.shape[0]
        u = self.start.shape[0]
        checks = [
            (self.lo.shape == self.hi.shape == self.tiles.shape == (4,), "lo, hi, tiles must be (4,)"),
            (cap >= 16 and cap & (cap - 1) == 0, f"table of {cap} slots is not a power of two >= 16"),
            (self.weights.shape == (a, cap, k), f"weights {self.weights.shape} != ({a}, {cap}, {k})"),
            (self.agent_setpoint.shape == self.agent_mode.shape == self.action_count.shape == (a,), "agents"),
            (bool(((self.action_count >= 1) & (self.action_count <= k)).all()), "action_count out of 1..K"),
            (bool(((self.agent_setpoint >= 0) & (self.agent_setpoint < u)).all()), "agent set point index"),
            (bool(np.isin(self.agent_mode, (ADD, SET)).all()), "agent_mode must be 0 (add) or 1 (set)"),
            (0 <= self.tendon_agent < a and self.agent_mode[self.tendon_agent] == SET, "tendon agent"),
            (self.stiffness_map.ndim == 4, "stiffness_map must be (C, L, L, L)"),
            (self.stiffness_map.shape[1:] == (self.levels_bar.size,) * 3, "stiffness map levels"),
            (
                self.stiffness_map.shape[0] >= self.action_count[self.tendon_agent],
                "a configuration per column",
            ),
            (self.pressure_setpoints.shape == (3,), "pressure_setpoints must be (3,)"),
            (self.start.shape == self.lower.shape == self.upper.shape, "start, lower, upper"),
            (bool((self.lower <= self.upper).all()), "lower above upper"),
            (self.target.shape == (4,) and self.tolerance.shape == (2,), "target (4,), tolerance (2,)"),
            (self.plan.ndim == 2 and self.plan.shape[1] == a, f"plan must be (P, {a})"),
            (bool(((self.plan >= 0) & (self.plan < self.action_count)).all()), "plan column out of range"),
            (self.decision_ticks >= 1 and self.settle_ticks >= 0 and self.max_decisions >= 0, "ticks"),
            (1 <= self.tilings < 128, "tilings"),
        ]
        bad = [msg for ok, msg in checks if not ok]
        if bad:
            raise TileQError("; ".join(bad))

    @property
    def spec(self) -> TileSpec:
        return TileSpec(tuple(self.lo), tuple(self.hi), tuple(int(n) for n in self.tiles), int(self.tilings))

    @property
    def table(self) -> IndexTable:
        return IndexTable(int(self.table_keys.size).bit_length() - 1, self.table_keys)


_FLOATS = (
    "lo",
    "hi",
    "weights",
    "initial_weight",
    "action_values",
    "stiffness_map",
    "levels_bar",
    "origin_mm",
    "start",
    "lower",
    "upper",
    "target",
    "tolerance",
)
_ARRAYS = {
    "lo": np.float64,
    "hi": np.float64,
    "tiles": np.int64,
    "table_keys": np.int64,
    "weights": np.float64,
    "agent_setpoint": np.int64,
    "agent_mode": np.int64,
    "action_values": np.float64,
    "action_count": np.int64,
    "stiffness_map": np.float64,
    "levels_bar": np.float64,
    "pressure_setpoints": np.int64,
    "origin_mm": np.float64,
    "start": np.float64,
    "lower": np.float64,
    "upper": np.float64,
    "target": np.float64,
    "tolerance": np.float64,
    "plan": np.int64,
}
_SCALARS = {
    "tilings": int,
    "initial_weight": float,
    "tendon_agent": int,
    "position_only": bool,
    "settle_ticks": int,
    "decision_ticks": int,
    "max_decisions": int,
}


def encode_payload(p: TileQPayload) -> bytes:
    doc: dict[str, Any] = {
        name: encode_array(np.asarray(getattr(p, name), dtype=t)) for name, t in _ARRAYS.items()
    }
    doc.update({name: t(getattr(p, name)) for name, t in _SCALARS.items()})
    return msgpack.packb(doc, use_bin_type=True)


def decode_payload(data: bytes) -> TileQPayload:
    doc = msgpack.unpackb(data, raw=False)
    if not isinstance(doc, dict):
        raise TileQError("tile_q payload must be a map")
    missing = sorted((set(_ARRAYS) | set(_SCALARS)) - set(doc))
    if missing:
        raise TileQError(f"tile_q payload lacks {missing}")
    fields: dict[str, Any] = {n: decode_array(doc[n], n).astype(t) for n, t in _ARRAYS.items()}
    for name, t in _SCALARS.items():
        value = doc[name]
        if isinstance(value, bool) != (t is bool) or not isinstance(value, int | float):
            raise TileQError(f"{name} must be {t.__name__}, not {value!r}")
        fields[name] = t(value)
    return TileQPayload(**fields)


class TileQPolicy:
    """Plays the plan, then the greedy joint action, once every `decision_ticks`; allocation-free per tick."""

    def __init__(self, contract: Contract, payload: TileQPayload) -> None:
        obs = tuple((s.name, s.unit) for s in contract.observations)
        if obs != OBSERVATIONS:
            raise TileQError(f"tile_q observes {list(OBSERVATIONS)} in that order, contract has {list(obs)}")
        if len(contract.actions) != payload.start.size:
            raise TileQError(
                f"payload has {payload.start.size} set points, contract {len(contract.actions)} actions"
            )
        self.contract = contract
        self.payload = payload
        p = payload
        self._coder = ScalarTileCoder(p.spec)
        self._table = p.table
        self._weights = p.weights
        self._origin = [float(v) for v in p.origin_mm]
        self._start = [float(v) for v in p.start]
        self._lower = [float(v) for v in p.lower]
        self._upper = [float(v) for v in p.upper]
        self._agents = [
            (int(p.agent_setpoint[i]), int(p.agent_mode[i]), [float(v) for v in p.action_values[i]], int(n))
            for i, n in enumerate(p.action_count)
        ]
        self._plan = [[int(c) for c in row] for row in p.plan]
        self._pressure = [int(i) for i in p.pressure_setpoints]
        self._level0 = float(p.levels_bar[0])
        self._level_step = float(p.levels_bar[1] - p.levels_bar[0]) if p.levels_bar.size > 1 else 1.0
        self._levels = int(p.levels_bar.size)
        self._target = [float(v) for v in p.target]
        self._tol = [float(v) for v in p.tolerance]
        self._slots = [EMPTY] * p.tilings
        self._state = [0.0] * 4
        self._setpoints = list(self._start)
        self._columns = [0] * len(self._agents)
        self.reset()

    def reset(self) -> None:
        self._setpoints[:] = self._start
        self._columns[:] = [0] * len(self._agents)
        self._columns[self.payload.tendon_agent] = self._tendon_column(self._start)
        self.decisions = 0
        self.solved_tick: int | None = None

    def _tendon_column(self, setpoints: list[float]) -> int:
        """The tendon agent's column whose angle the set points hold (the configuration in the map)."""
        index, _, values, n = self._agents[self.payload.tendon_agent]
        angle = setpoints[index]
        return min(range(n), key=lambda c: abs(values[c] - angle))

    def stiffness_estimate(self) -> float:
        """S from the memory's map at the current set points (nearest level of each chamber)."""
        idx = []
        for i in self._pressure:
            level = round((self._setpoints[i] - self._level0) / self._level_step)
            idx.append(min(max(level, 0), self._levels - 1))
        column = self._columns[self.payload.tendon_agent]
        return float(self.payload.stiffness_map[column, idx[0], idx[1], idx[2]])

    def _observe(self, observation: np.ndarray) -> float:
        """Fill the state (R, φ, θ, S); returns the tip's distance to the target (mm), or NaN (and leaves
        the state alone) when the tracker has no reading."""
        v = [float(observation[j]) - self._origin[j] for j in range(3)]
        r_mm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if not r_mm > 0.0 or math.isinf(r_mm):
            return math.nan
        s = self._state
        s[0] = r_mm * 1e-3
        s[1] = math.degrees(math.atan2(v[1], v[0])) % 360.0
        s[2] = math.degrees(math.acos(min(max(v[2] / r_mm, -1.0), 1.0)))
        s[3] = self.stiffness_estimate()
        t = self._target
        return math.dist((float(observation[0]), float(observation[1]), float(observation[2])), t[:3])

    def greedy_column(self, agent: int) -> int:
        """argmax over the agent's valid actions of Σ_tilings w[agent, slot, action] at the state's slots
        (first maximum)."""
        _, _, _, n = self._agents[agent]
        w = self._weights[agent]
        best, best_q = 0, -math.inf
        for col in range(n):
            q = 0.0
            for slot in self._slots:
                q += self.payload.initial_weight if slot == EMPTY else float(w[slot, col])
            if q > best_q:
                best, best_q = col, q
        return best

    def _decide(self, observation: np.ndarray, tick: int) -> None:
        distance = self._observe(observation)
        if math.isnan(distance):
            return  # no reading this time: hold, and decide at the next decision tick
        stiff_ok = self.payload.position_only or abs(self._state[3] - self._target[3]) <= self._tol[1]
        if distance <= self._tol[0] and stiff_ok:
            self.solved_tick = tick
            return
        if self.decisions >= self.payload.max_decisions:
            return
        if self.decisions < len(self._plan):
            self._columns[:] = self._plan[self.decisions]
        else:
            for t in range(len(self._slots)):
                self._slots[t] = self._table.find(self._coder.key(self._state, t))
            for a in range(len(self._agents)):
                self._columns[a] = self.greedy_column(a)
        for a, (index, mode, values, _) in enumerate(self._agents):
            value = values[self._columns[a]]
            target = self._setpoints[index] + value if mode == ADD else value
            self._setpoints[index] = min(max(target, self._lower[index]), self._upper[index])
        self.decisions += 1

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        since = tick - self.payload.settle_ticks
        if since >= 0 and since % self.payload.decision_ticks == 0 and self.solved_tick is None:
            self._decide(observation, tick)
        for i, v in enumerate(self._setpoints):
            out[i] = v
