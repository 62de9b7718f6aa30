"""The `tile_q` policy kind: payload round trip, refusals, the policy file bound to the soft arm's
signals, and the executor's decisions, on its own and through the daemon on the wire."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from soft_lockstep_util import SOFT_CONFIG, soft_config
from test_sarsa import MEMORY, START, target_of

from spinal.device_sim.episode import run_episode
from spinal.firmware_host.config import load_config
from spinal.firmware_host.policy_loader import PolicyRejected, load_for_rig
from spinal.policies import tile_q
from spinal.policies.bundle import pack_bundle, unpack_bundle
from spinal.policies.contract import Contract
from spinal.policies.kinds import KINDS, build_policy
from spinal.tools.identify import soft_rig
from spinal.tools.train import sarsa


@pytest.fixture(scope="module")
def learned() -> sarsa.SarsaResult:
    cfg = sarsa.SarsaConfig(seed=0, episodes=40)
    return sarsa.train(sarsa.make_task(MEMORY, START, target_of(237), cfg), cfg)


def contract() -> Contract:
    obs, act = sarsa.contract_signals()
    return Contract("soft_arm", 50.0, obs, act)


def test_kind_is_registered() -> None:
    assert KINDS["tile_q"].decode is tile_q.decode_payload
    assert KINDS["tile_q"].executor is tile_q.TileQPolicy


def test_payload_round_trip(learned: sarsa.SarsaResult) -> None:
    p = sarsa.payload(learned)
    back = tile_q.decode_payload(tile_q.encode_payload(p))
    for f in dataclasses.fields(p):
        a, b = getattr(p, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b), f.name
        else:
            assert a == b, f.name
    assert back.table.count == learned.table.count


def test_policy_file_binds_to_the_soft_arm_and_carries_its_provenance(learned: sarsa.SarsaResult) -> None:
    data = sarsa.export_bundle(learned, name="t")
    bundle = unpack_bundle(data)
    prov = bundle.manifest.provenance
    assert prov["algorithm"] == sarsa.ALGORITHM
    hyper = {k: tuple(v) if isinstance(v, list) else v for k, v in prov["hyperparameters"].items()}
    assert sarsa.SarsaConfig(**hyper) == learned.config  # the config verbatim (msgpack makes tuples lists)
    assert prov["data"]["memory_sha256"] == MEMORY.digest()
    cfg = load_config(SOFT_CONFIG)
    loaded = load_for_rig(data, cfg.rig(), cfg.loop.base_hz)  # names, units, rate: as the daemon checks
    assert loaded.binding.divisor == 1
    assert isinstance(build_policy(bundle), tile_q.TileQPolicy)


def test_executor_on_the_memory_follows_the_plan_then_holds(learned: sarsa.SarsaResult) -> None:
    p = sarsa.payload(learned)
    policy = tile_q.TileQPolicy(contract(), p)
    out = np.zeros(6)
    policy.step(MEMORY.flat_tip()[START], 0, out)
    assert out.tolist() == p.start.tolist()  # settling on the start configuration
    entry = START
    for k in range(len(p.plan)):
        tick = p.settle_ticks + k * p.decision_ticks
        policy.step(MEMORY.flat_tip()[entry], tick, out)
        for between in range(1, p.decision_ticks):  # no decision between decision ticks
            before = out.copy()
            policy.step(MEMORY.flat_tip()[entry], tick + between, out)
            assert np.array_equal(out, before)
        entry = sarsa._entry_of(MEMORY, out)
        assert entry == learned.greedy["path"][k + 1]
    final = p.settle_ticks + len(p.plan) * p.decision_ticks
    policy.step(MEMORY.flat_tip()[entry], final, out)
    assert policy.solved_tick == final
    held = out.copy()
    policy.step(MEMORY.flat_tip()[START], final + p.decision_ticks, out)  # a probe push moves the tip
    assert np.array_equal(out, held)
    policy.reset()
    assert policy.solved_tick is None and policy.decisions == 0


def test_no_tracker_reading_holds_and_decides_later(learned: sarsa.SarsaResult) -> None:
    p = sarsa.payload(learned)
    policy = tile_q.TileQPolicy(contract(), p)
    out = np.zeros(6)
    policy.step(np.full(3, np.nan), p.settle_ticks, out)  # no reading yet: never raises into the loop
    policy.step(p.origin_mm, p.settle_ticks + p.decision_ticks, out)  # R = 0: no direction to code
    assert policy.decisions == 0 and out.tolist() == p.start.tolist()
    policy.step(MEMORY.flat_tip()[START], p.settle_ticks + 2 * p.decision_ticks, out)
    assert policy.decisions == 1


def test_the_contract_is_the_rigs_signal_table() -> None:
    obs, act = sarsa.contract_signals()
    spec = load_config(SOFT_CONFIG).rig()
    table = spec.signals()
    assert [(s.name, s.unit) for s in act] == table.actuated_spec
    assert {(s.name, s.unit) for s in obs} <= set(table.observed_spec)


def test_greedy_columns_come_from_the_critics(learned: sarsa.SarsaResult) -> None:
    p = dataclasses.replace(sarsa.payload(learned), plan=np.zeros((0, 4), dtype=np.int64))
    policy = tile_q.TileQPolicy(contract(), p)
    out = np.zeros(6)
    policy.step(MEMORY.flat_tip()[START], p.settle_ticks, out)
    slots = learned.table.lookup(sarsa.TileCoder(p.spec).keys(learned.task.x[START][None]))[0]
    for agent in range(4):
        n = p.action_count[agent]
        q = learned.weights[agent][slots].sum(axis=0)[:n]
        assert policy.greedy_column(agent) == int(np.argmax(q))


def test_stiffness_estimate_is_the_maps(learned: sarsa.SarsaResult) -> None:
    policy = tile_q.TileQPolicy(contract(), sarsa.payload(learned))
    assert policy.stiffness_estimate() == MEMORY.flat_stiffness()[START]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"weights": np.zeros((4, 16, 3))}, "weights"),
        ({"plan": np.full((1, 4), 5)}, "plan column"),
        ({"agent_mode": np.array([0, 0, 0, 0])}, "tendon agent"),
        ({"target": np.array([np.nan, 0.0, 0.0, 1.0])}, "NaN"),
        ({"table_keys": np.full(100, -1, dtype=np.int64)}, "power of two"),
    ],
)
def test_bad_payloads_are_refused(learned: sarsa.SarsaResult, change: dict, message: str) -> None:
    with pytest.raises(tile_q.TileQError, match=message):
        dataclasses.replace(sarsa.payload(learned), **change)


@pytest.mark.parametrize("field", ["initial_weight", "action_values", "levels_bar", "lower", "tolerance"])
def test_a_nan_anywhere_the_executor_computes_is_refused_at_load(
    learned: sarsa.SarsaResult, field: str
) -> None:
    """The file as the daemon loads it: a NaN initial weight made every unseen tile's Q NaN, and the arm
    moved on column 0 without ever faulting."""
    p = sarsa.payload(learned)
    doc = msgpack.unpackb(tile_q.encode_payload(p), raw=False)
    if field == "initial_weight":
        doc[field] = float("nan")
    else:
        doc[field] = tile_q.encode_array(
            np.where(np.arange(getattr(p, field).size) == 0, np.nan, getattr(p, field).ravel()).reshape(
                getattr(p, field).shape
            )
        )
    b = unpack_bundle(sarsa.export_bundle(learned, name="nan"))
    data = pack_bundle(b.manifest, msgpack.packb(doc, use_bin_type=True))
    cfg = load_config(SOFT_CONFIG)
    with pytest.raises(PolicyRejected) as err:
        load_for_rig(data, cfg.rig(), cfg.loop.base_hz)
    assert str(err.value) == f"tile_q payload rejected: tile_q payload holds NaN or Inf in ['{field}']"


def test_a_payload_missing_a_field_or_mistyped_is_refused(learned: sarsa.SarsaResult) -> None:
    doc = msgpack.unpackb(tile_q.encode_payload(sarsa.payload(learned)), raw=False)
    del doc["plan"]
    with pytest.raises(tile_q.TileQError, match="lacks"):
        tile_q.decode_payload(msgpack.packb(doc, use_bin_type=True))
    doc = msgpack.unpackb(tile_q.encode_payload(sarsa.payload(learned)), raw=False)
    doc["position_only"] = 1
    with pytest.raises(tile_q.TileQError, match="position_only"):
        tile_q.decode_payload(msgpack.packb(doc, use_bin_type=True))


def test_wrong_observations_are_refused(learned: sarsa.SarsaResult) -> None:
    obs, act = sarsa.contract_signals()
    with pytest.raises(tile_q.TileQError, match="observes"):
        tile_q.TileQPolicy(Contract("soft_arm", 50.0, obs[::-1], act), sarsa.payload(learned))


def test_through_the_daemon_its_set_points_reach_the_wire(learned: sarsa.SarsaResult) -> None:
    """The policy file in a lockstep episode: the start configuration, then the plan's 0.2 bar steps
    every 25 ticks, are what the limiter lets through (the memory here is synthetic, so only the
    commands are checked, not where the tip goes)."""
    data = sarsa.export_bundle(learned)
    p = sarsa.payload(learned)
    seconds = (p.settle_ticks + 3 * p.decision_ticks) / 50.0
    episode = run_episode(soft_config(), soft_rig.ARMING_MARGIN_S + seconds, seed=1, policy=data)
    rows = soft_rig.running(episode)
    command = rows["command"]
    assert np.allclose(command[p.settle_ticks - 1], p.start)
    first = p.settle_ticks + 3  # the 0.1 bar/tick slew takes two ticks for 0.2 bar
    expected = p.start.copy()
    pressure_step = p.action_values[0, p.plan[0, :3]]
    expected[3:] = np.clip(expected[3:] + pressure_step, 0.9, 1.7)
    expected[1] = p.action_values[3, p.plan[0, 3]]
    assert np.allclose(command[first + 2], expected)
    assert episode.rig_summary()["final_state"] == "IDLE"
