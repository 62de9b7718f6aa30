"""What the store hands the daemon is what was stored, under the rig's trust rules of today.

A blob swapped for another valid policy file is refused naming the file (by the store, so by the daemon
at start, the control side and `kind_of` alike), and the daemon starts on the config's file instead of
running the other policy under the activated one's name. A policy activated before the rig required
signatures is refused at the next start once it does.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import pytest
from bundles import default_bytes, variant

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.daemon import RunOptions
from spinal.firmware_host.policy_store import PolicyStore, StoreError
from spinal.policies.bundle import unpack_bundle
from spinal.policies.signing import generate_keypair, load_private_key, sign_bundle


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def store_with_active(root: Path, data: bytes) -> PolicyStore:
    store = PolicyStore(root)
    store.put(sha(data), data)
    store.set_active(sha(data))
    return store


def start(config: DaemonConfig, store: PolicyStore) -> dict:
    """A short lockstep run that starts on the store as a real-time one does; its summary's rig."""
    runner = Lockstep(config, RunOptions(duration_s=0.5, use_store=True), store=store)
    return runner.run()["rigs"]["finger"]


def test_a_blob_swapped_for_another_valid_policy_is_refused(tmp_path: Path) -> None:
    stored, other = variant(gain=90.0, name="stored"), variant(gain=150.0, name="other")
    store = store_with_active(tmp_path, stored)
    blob = store.blob_path(sha(stored))
    blob.write_bytes(other)  # damaged but valid: it unpacks, verifies and binds
    reopened = PolicyStore(tmp_path)
    for read in (store.get, reopened.get, reopened.kind_of):
        with pytest.raises(StoreError, match="damaged") as caught:
            read(sha(stored))
        message = str(caught.value)
        assert str(blob) in message and sha(other)[:12] in message and sha(stored)[:12] in message
    assert reopened.active("finger") == sha(stored), "the state still reads: the blob is refused when read"


def test_the_daemon_does_not_run_a_swapped_blob_under_its_name(
    finger_config: DaemonConfig, tmp_path: Path
) -> None:
    stored, other = variant(gain=90.0, name="stored"), variant(gain=150.0, name="other")
    store = store_with_active(tmp_path, stored)
    store.blob_path(sha(stored)).write_bytes(other)
    rig = start(finger_config, store)
    config_file = finger_config.rigs[0].policy.path.read_bytes()
    assert rig["policy"]["sha256"] == sha(config_file) != sha(other), "the summary names what ran"
    assert rig["policy"]["name"] == unpack_bundle(config_file).manifest.name
    assert "is refused" in rig["started_on"] and "damaged" in rig["started_on"]


def test_start_up_applies_the_rigs_signature_rules_of_today(
    finger_config: DaemonConfig, tmp_path: Path
) -> None:
    """Activated while signatures were optional; the rig now requires them: refused at the next start,
    and the config's signed file runs instead."""
    unsigned = variant(gain=90.0, name="activated-unsigned")
    store = store_with_active(tmp_path / "store", unsigned)
    assert start(finger_config, store)["policy"]["sha256"] == sha(unsigned), "accepted while optional"

    key, _ = generate_keypair(tmp_path / "lab.key")
    signed = sign_bundle(unpack_bundle(default_bytes()), load_private_key(key))
    (tmp_path / "signed.spol").write_bytes(signed)
    spec = finger_config.rigs[0]
    policy = replace(
        spec.policy,
        path=tmp_path / "signed.spol",
        require_signature=True,
        trusted_keys=(Path(f"{key}.pub"),),
    )
    strict = finger_config.with_rig(replace(spec, policy=policy))
    rig = start(strict, PolicyStore(tmp_path / "store"))
    assert rig["policy"]["sha256"] == sha(signed) and rig["policy"]["signed_by"] is not None
    assert "is refused (unsigned policy refused" in rig["started_on"], rig["started_on"]
