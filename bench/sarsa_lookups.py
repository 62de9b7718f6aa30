"""Tile-coded Q lookups per second: state → 4 tile keys → index-table slots → the four critics' Q rows.

Three paths: the trainer's batch path (numpy over many states at once), the trainer's per-step path
(one state's cached slots, all four critics at once), and the executor's path inside the 50 Hz loop
(plain float and int arithmetic, one state, probing the open-addressed table key by key).
    .venv/bin/python -m bench.sarsa_lookups [--seconds 2]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from bench.common import emit, machine
from spinal.policies import tile_q
from spinal.policies.contract import Contract
from spinal.policies.tiles import IndexTable, TileCoder, TileSpec
from spinal.tools.train import sarsa

SPEC = TileSpec(lo=(0.399, 43.7, 42.4, 4.3), hi=(0.409, 48.3, 43.6, 8.1), tiles=(10, 10, 20, 35), tilings=4)


def _rate(fn, seconds: float) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Lookups per second (fn returns how many it did), per wall second and per CPU second."""
    n, wall, cpu = 0, time.perf_counter(), time.process_time()
    end = wall + seconds
    while time.perf_counter() < end:
        n += fn()
    return n / (time.perf_counter() - wall), n / (time.process_time() - cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    coder = TileCoder(SPEC)
    table = IndexTable(12)
    states = rng.uniform(SPEC.lo, SPEC.hi, (250, 4))
    slots_of = table.insert(coder.keys(states))
    weights = rng.normal(0.0, 1.0, (4, table.capacity, 3))
    batch = rng.uniform(SPEC.lo, SPEC.hi, (4096, 4))

    def batch_lookup() -> int:
        slots = table.lookup(coder.keys(batch))
        weights[:, np.maximum(slots, 0), :].sum(axis=2)
        return len(batch)

    step = {"i": 0}

    def step_lookup() -> int:
        slots = slots_of[step["i"] % 250]
        step["i"] += 1
        weights[:, slots, :].sum(axis=1)
        return 1

    obs, act = sarsa.contract_signals()
    payload = tile_q.TileQPayload(
        lo=np.array(SPEC.lo), hi=np.array(SPEC.hi), tiles=np.array(SPEC.tiles), tilings=4,
        table_keys=table.keys, weights=weights, initial_weight=0.0,
        agent_setpoint=np.array([3, 4, 5, 1]), agent_mode=np.array([0, 0, 0, 1]),
        action_values=np.array([[-0.2, 0.0, 0.2]] * 3 + [[50.0, 0.0, 0.0]]),
        action_count=np.array([3, 3, 3, 2]),
        tendon_agent=3, stiffness_map=np.full((2, 5, 5, 5), 5.0), levels_bar=np.linspace(0.9, 1.7, 5),
        pressure_setpoints=np.array([3, 4, 5]), origin_mm=np.array([-205.0, -205.0, -140.0]),
        start=np.array([0.0, 50.0, 50.0, 0.9, 0.9, 0.9]), lower=np.array([0, 0, 0, 0.9, 0.9, 0.9]),
        upper=np.array([90, 90, 90, 1.7, 1.7, 1.7]), target=np.array([0.0, 0.0, 0.0, 99.0]),
        tolerance=np.array([1.5, 0.2]), position_only=False, plan=np.zeros((0, 4), dtype=np.int64),
        settle_ticks=0, decision_ticks=1, max_decisions=1 << 30,
    )  # fmt: skip
    policy = tile_q.TileQPolicy(Contract("soft_arm", 50.0, obs, act), payload)
    tips = rng.uniform([-21, -18, 154], [-5, 1, 161], (250, 3))
    out = np.zeros(6)
    tick = {"t": 0}

    def executor_lookup() -> int:
        policy.step(tips[tick["t"] % 250], tick["t"], out)
        tick["t"] += 1
        if tick["t"] % 1000 == 0:
            policy.reset()
        return 1

    load = os.getloadavg()
    figures = {"machine": machine(), "load_average": [round(v, 2) for v in load]}
    for name, fn, unit in (
        ("batch_states_per_s", batch_lookup, "states (4 tilings, 4 critics each)"),
        ("trainer_step_lookups_per_s", step_lookup, "states, cached slots, 4 critics"),
        ("executor_decisions_per_s", executor_lookup, "decisions: keys, probing, 4 greedy critics"),
    ):
        wall_rate, cpu_rate = _rate(fn, args.seconds)
        figures[name] = {"wall": round(wall_rate), "per_cpu_s": round(cpu_rate), "unit": unit}
    emit("sarsa_lookups", figures)


if __name__ == "__main__":
    main()
