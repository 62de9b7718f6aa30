"""What the policy loader checks and reports, to the figure: the observations a step is timed on and the
ticks it is given, the worst step kept, the budget and its refusal's wording, the signature rules a rig's
own `[policy]` section sets, and every refusal's exact reason. These are the mutants of policy_loader.py
the rest of the suite let through (`make mutation MODULES=policy_loader`)."""

from __future__ import annotations

import hashlib
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from bundles import default_bytes, with_manifest
from conftest import FINGER_CONFIG

from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.policy_loader import (
    PROBE_STEPS,
    LoadedPolicy,
    PolicyRejected,
    TrustPolicy,
    check_trust,
    load_for_rig,
    load_policy,
    probe_observations,
    rig_trust,
    time_step,
)
from spinal.firmware_host.policy_runner import step_budget_ns
from spinal.firmware_host.rig import PolicyConfig
from spinal.policies.bundle import unpack_bundle
from spinal.policies.signing import generate_keypair, load_private_key, load_public_key, sign_bundle

ROOT = Path(__file__).resolve().parents[1]


def finger() -> DaemonConfig:
    return replace(load_config(FINGER_CONFIG), store_dir=None, control=ControlConfig(enabled=False))


def both() -> DaemonConfig:
    cfg = load_config(ROOT / "configs" / "finger_fes.toml")
    return replace(cfg, store_dir=None, control=ControlConfig(enabled=False))


class Recorder:
    """A policy that records each step's observation, tick and output buffer, and burns `burn_ns` of CPU
    on the tick given."""

    def __init__(self, burn_tick: int = -1, burn_ns: int = 0, typical: np.ndarray | None = None) -> None:
        self.calls: list[tuple[np.ndarray, int, np.ndarray]] = []
        self.burn_tick, self.burn_ns = burn_tick, burn_ns
        if typical is not None:
            self.typical_observations = lambda: typical

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        self.calls.append((observation.copy(), tick, out.copy()))
        if tick == self.burn_tick:
            end = time.thread_time_ns() + self.burn_ns
            while time.thread_time_ns() < end:
                pass


class Raiser:
    def __init__(self, on_tick: int) -> None:
        self.on_tick = on_tick

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        if tick == self.on_tick:
            raise ArithmeticError(f"tick {tick}")


def test_probe_observations_are_zeros_ones_and_two_seeded_rows() -> None:
    rows = probe_observations(Recorder(), 3)
    assert rows.shape == (4, 3)
    assert rows[0].tolist() == [0.0, 0.0, 0.0] and rows[1].tolist() == [1.0, 1.0, 1.0]
    seeded = np.random.default_rng(0).uniform(-100.0, 100.0, (2, 3))
    assert rows[2:].tolist() == seeded.tolist()
    assert (rows[2:] < 0).any() and (rows[2:] > 1).any(), "either sign, beyond one"


def test_probe_observations_add_the_executors_typical_ones() -> None:
    typical = np.array([[5.0, 6.0], [7.0, 8.0], [9.0, 10.0]])
    rows = probe_observations(Recorder(typical=typical), 2)
    assert rows.shape == (7, 2)
    assert rows[4:].tolist() == typical.tolist()
    assert rows[:2].tolist() == [[0.0, 0.0], [1.0, 1.0]]


def test_a_step_is_warmed_up_then_timed_on_every_row_in_turn_with_its_tick() -> None:
    p = Recorder(typical=np.array([[3.0, 3.0]]))
    rows = probe_observations(p, 2)  # 5 rows
    worst = time_step(p, 2, 4, 10**12)
    assert [tick for _, tick, _ in p.calls] == list(range(PROBE_STEPS + 1)) and PROBE_STEPS == 12
    assert p.calls[0][0].tolist() == rows[0].tolist()
    for k in range(PROBE_STEPS):
        assert p.calls[k + 1][0].tolist() == rows[k % len(rows)].tolist(), k
    assert all(out.shape == (4,) for _, _, out in p.calls)
    assert p.calls[0][2].tolist() == [0.0] * 4
    assert 0 < worst < 1_000_000_000


def test_the_worst_timed_step_is_kept_and_the_warm_up_is_not_timed() -> None:
    slow = Recorder(burn_tick=4, burn_ns=20_000_000)
    worst = time_step(slow, 2, 1, 10**12)
    assert 20_000_000 <= worst < 1_000_000_000
    warm = Recorder(burn_tick=0, burn_ns=20_000_000)
    assert time_step(warm, 2, 1, 10**12) < 20_000_000, "the untimed warm-up step is not counted"


def test_timing_stops_at_the_first_step_over_the_budget() -> None:
    p = Recorder()
    worst = time_step(p, 2, 1, -1)  # every step is over a budget below zero
    assert [tick for _, tick, _ in p.calls] == [0, 1]
    assert worst > -1
    over = Recorder(burn_tick=3, burn_ns=5_000_000)
    assert time_step(over, 2, 1, 4_000_000) >= 5_000_000
    assert [tick for _, tick, _ in over.calls] == [0, 1, 2, 3]


@pytest.mark.parametrize("tick", [0, 1, 7])
def test_a_step_that_raises_is_refused_with_its_exception(tick: int) -> None:
    with pytest.raises(PolicyRejected) as err:
        time_step(Raiser(tick), 2, 1, 10**12)
    assert str(err.value) == (
        f"policy step raised ArithmeticError on a representative observation: tick {tick}"
    )
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_a_loaded_policy_describes_itself() -> None:
    data = default_bytes()
    loaded = load_policy(data, finger())
    described = loaded.describe()
    assert described == {
        "rig": "finger",
        "name": "finger-demo-playback",
        "version": "1",
        "kind": "schedule",
        "sha256": hashlib.sha256(data).hexdigest(),
        "payload_sha256": unpack_bundle(data).payload_sha256,
        "signed_by": None,
        "step_ms_at_load": round(loaded.step_ns / 1e6, 4),
    }
    assert loaded.sha256 == hashlib.sha256(data).hexdigest()
    assert 0 < loaded.step_ns <= loaded.budget_ns == step_budget_ns(200.0, 1)
    a = LoadedPolicy(loaded.bundle, loaded.policy, loaded.binding, loaded.limits, "x", 0, 123_456_789)
    assert a.describe()["step_ms_at_load"] == 123.4568


def test_a_signed_policy_names_its_key(tmp_path: Path) -> None:
    key, _ = generate_keypair(tmp_path / "k.key")
    signed = sign_bundle(unpack_bundle(default_bytes()), load_private_key(key))
    loaded = load_policy(signed, finger())
    assert loaded.describe()["signed_by"] == unpack_bundle(signed).signature.key_id  # type: ignore[union-attr]


def test_the_loaded_limits_binding_and_rig_are_the_manifests(tmp_path: Path) -> None:
    cfg = finger()
    data = with_manifest(envelope={"cap_ma": 1200.0, "floor_ma": 300.0})
    loaded = load_for_rig(data, cfg.rig(), 200.0)
    expected = cfg.rig().envelope_limits({"cap_ma": 1200.0, "floor_ma": 300.0})
    assert loaded.limits.hi.tolist() == expected.hi.tolist() == [1200.0] * 6
    assert loaded.limits.lo.tolist() == [300.0] * 6
    assert loaded.rig == "finger" and loaded.bundle.file_sha256 == hashlib.sha256(data).hexdigest()
    assert loaded.binding.action_index.tolist() == list(range(6))
    assert loaded.policy is not None and loaded.policy.contract.rig == "finger"


def test_the_budget_is_the_share_of_the_loops_tick_among_its_rigs() -> None:
    cfg = both()
    loaded = load_policy(default_bytes(), cfg)
    assert loaded.budget_ns == step_budget_ns(200.0, 2) == 1_000_000
    alone = load_for_rig(default_bytes(), cfg.rig("finger"), 200.0)
    assert alone.budget_ns == step_budget_ns(200.0, 1) == 2_000_000
    faster = load_for_rig(default_bytes(), cfg.rig("finger"), 400.0, rigs_in_loop=3)
    assert faster.budget_ns == step_budget_ns(400.0, 3)


@pytest.mark.parametrize(("rigs", "words"), [(1, "1 rig in the loop"), (2, "2 rigs in the loop")])
def test_a_step_over_its_share_is_refused_with_the_figures(rigs: int, words: str) -> None:
    """At a base rate of 5 MHz a policy's share of the 0.0002 ms tick is below a microsecond."""
    with pytest.raises(PolicyRejected) as err:
        load_for_rig(default_bytes(), finger().rig(), 5e6, rigs_in_loop=rigs)
    budget = step_budget_ns(5e6, rigs)
    m = re.fullmatch(
        r"policy step takes (\S+) ms of CPU \(the worst of up to 12 steps on representative "
        r"observations\); its share of the 0\.0002 ms tick with (.+) is (\S+) ms",
        str(err.value),
    )
    assert m is not None, str(err.value)
    assert budget < float(m.group(1)) * 1e6 < 1e9 and m.group(2) == words, "a step under a second"
    assert m.group(3) == f"{budget / 1e6:.3g}"
    assert err.value.__cause__ is None


def test_a_rigs_own_signature_rules_apply_when_no_trust_is_given(tmp_path: Path) -> None:
    key, _ = generate_keypair(tmp_path / "k.key")
    spec = replace(
        finger().rig(),
        policy=PolicyConfig(
            finger().rig().policy.path, require_signature=True, trusted_keys=(Path(f"{key}.pub"),)
        ),
    )
    trust = rig_trust(spec)
    assert trust == TrustPolicy(True, frozenset({load_public_key(Path(f"{key}.pub"))}))
    with pytest.raises(PolicyRejected) as err:
        load_for_rig(default_bytes(), spec, 200.0)
    assert str(err.value) == (
        "unsigned policy refused: this daemon accepts only bundles signed by a trusted key"
    )
    signed = sign_bundle(unpack_bundle(default_bytes()), load_private_key(key))
    assert load_for_rig(signed, spec, 200.0).bundle.signature is not None
    # A trust given explicitly replaces the rig's.
    assert load_for_rig(default_bytes(), spec, 200.0, TrustPolicy()).bundle.signature is None
    assert rig_trust(finger().rig()) == TrustPolicy(False, frozenset())


def test_signature_refusals_name_the_key(tmp_path: Path) -> None:
    key, _ = generate_keypair(tmp_path / "k.key")
    other, _ = generate_keypair(tmp_path / "o.key")
    b = unpack_bundle(sign_bundle(unpack_bundle(default_bytes()), load_private_key(other)))
    trust = TrustPolicy(True, frozenset({load_public_key(Path(f"{key}.pub"))}))
    with pytest.raises(PolicyRejected) as err:
        check_trust(b, trust)
    assert str(err.value) == f"signed by untrusted key {b.signature.key_id}"  # type: ignore[union-attr]
    check_trust(b, TrustPolicy())  # a valid signature of any key, where none is required
    check_trust(unpack_bundle(default_bytes()), TrustPolicy())
    forged = replace(b, manifest=replace(b.manifest, name="forged"))
    for t in (TrustPolicy(), trust):
        with pytest.raises(PolicyRejected) as err:
            check_trust(forged, t)
        assert str(err.value) == (
            f"bad signature: does not verify for key {b.signature.key_id}"  # type: ignore[union-attr]
        )


def test_every_refusal_is_the_reason_alone() -> None:
    cfg = finger()
    with pytest.raises(PolicyRejected) as err:
        load_policy(b"not a policy", cfg)
    assert err.value.__cause__ is None and str(err.value) != ""
    with pytest.raises(PolicyRejected) as again:
        load_for_rig(b"not a policy", cfg.rig(), 200.0)
    assert str(again.value) == str(err.value)
    with pytest.raises(PolicyRejected) as env:
        load_policy(with_manifest(envelope={"cap_ma": 1e9}), cfg)
    assert str(env.value).startswith("envelope wider than the rig's limits: ")
    assert "cap" in str(env.value) or "max" in str(env.value)
    with pytest.raises(PolicyRejected) as rig:
        load_policy(with_manifest(rig="soft_arm"), cfg)
    assert str(rig.value) == "policy is for rig 'soft_arm'; this daemon drives [('finger', 'finger')]"


class Clock:
    """A thread CPU clock that moves `step_ns` between one reading and the next."""

    def __init__(self, step_ns: int) -> None:
        self.t, self.step_ns = 0, step_ns

    def __call__(self) -> int:
        self.t += self.step_ns
        return self.t


def test_a_step_exactly_at_the_budget_fits(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every step reads 1,000 ns on this clock: a budget of 1,000 ns holds all twelve, one less stops."""
    monkeypatch.setattr(time, "thread_time_ns", Clock(1000))
    p = Recorder()
    assert time_step(p, 2, 1, 1000) == 1000
    assert len(p.calls) == PROBE_STEPS + 1
    q = Recorder()
    assert time_step(q, 2, 1, 999) == 1000
    assert len(q.calls) == 2


def test_the_refusal_gives_both_figures_in_ms_to_three_digits(monkeypatch: pytest.MonkeyPatch) -> None:
    """A step of 2,005,001 ns is 2.01 ms and a budget of 1,005,001 ns is 1.01 ms (one part in a million
    less and either shows as 2 or 1)."""
    import spinal.firmware_host.policy_loader as loader

    base_hz = 0.4e9 / 1_005_001
    assert step_budget_ns(base_hz, 1) == 1_005_001
    monkeypatch.setattr(loader, "time_step", lambda *args: 2_005_001)
    with pytest.raises(PolicyRejected) as err:
        load_for_rig(default_bytes(), finger().rig(), base_hz)
    assert str(err.value) == (
        "policy step takes 2.01 ms of CPU (the worst of up to 12 steps on representative observations); "
        f"its share of the {1e3 / base_hz:g} ms tick with 1 rig in the loop is 1.01 ms"
    )
