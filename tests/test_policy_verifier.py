"""The control process verifies uploads in a worker process of its own: a model that needs more memory
than the worker may use is refused in one line, a verification past its timeout is killed, and either
way the next request is served by a fresh worker."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import pytest
from fes_lockstep_util import FES_CONFIG
from onnx_models import chain, many_nodes, policy_file, weights

from spinal.firmware_host.config import load_config
from spinal.firmware_host.control.verifier import Verifier
from spinal.firmware_host.policy_loader import PolicyRejected, load_policy


def started(v: Verifier) -> Verifier:
    """The worker up (a spawned interpreter importing onnxruntime can take a while on a loaded machine)."""
    end = time.monotonic() + 300.0
    while True:
        try:
            v.verify(b"")
        except PolicyRejected as exc:
            if "still starting" not in str(exc) or time.monotonic() > end:
                return v
        else:
            return v


@pytest.fixture
def verifier(request: pytest.FixtureRequest) -> Iterator[Verifier]:
    v = Verifier(load_config(FES_CONFIG), **getattr(request, "param", {}))
    v.start()
    yield started(v)
    v.close()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie still answers kill(0): it is dead all the same
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


def test_the_worker_verifies_as_the_daemon_does(verifier: Verifier) -> None:
    cfg = load_config(FES_CONFIG)
    data = policy_file(chain(1, n=8), name="worker-ok")
    found = verifier.verify(data).describe
    here = load_policy(data, cfg).describe()
    assert {k: v for k, v in found.items() if k != "step_ms_at_load"} == {
        k: v for k, v in here.items() if k != "step_ms_at_load"
    }
    with pytest.raises(PolicyRejected, match="not a msgpack policy file"):
        verifier.verify(b"not a policy")
    both = started(Verifier(load_config(FES_CONFIG.with_name("finger_fes.toml"))))
    try:
        with pytest.raises(PolicyRejected, match=r"policy step takes .* its share of the 5 ms tick"):
            both.verify(policy_file(chain(3)))  # timed in the worker too
    finally:
        both.close()


@pytest.mark.parametrize("verifier", [{"memory_bytes": 48 * 1024 * 1024}], indirect=True)
def test_a_model_that_needs_more_memory_than_allowed_is_refused_and_the_next_is_served(
    verifier: Verifier,
) -> None:
    big = policy_file(weights(2048), name="big")  # 16 MiB of weights: within the model caps
    with pytest.raises(PolicyRejected) as err:  # but not the worker's 48 MiB, with its copies
        verifier.verify(big)
    message = str(err.value)
    assert "\n" not in message
    assert "memory" in message or "MiB" in message, message
    assert verifier.verify(policy_file(chain(1, n=8), name="after")).describe["name"] == "after"


def test_a_verification_past_its_timeout_is_killed_and_the_next_request_is_served() -> None:
    verifier = started(Verifier(load_config(FES_CONFIG)))
    try:
        served_after_a_kill(verifier)
    finally:
        verifier.close()


def served_after_a_kill(verifier: Verifier) -> None:
    slow = policy_file(many_nodes(), name="slow-to-load")  # ~1 s here to build twice and time
    verifier.verify(policy_file(chain(1, n=8), name="warm"))  # the worker is up (imports are not timed)
    verifier.timeout_s = 0.05
    first = verifier.pid
    assert first is not None
    t0 = time.monotonic()
    with pytest.raises(PolicyRejected, match=r"verification did not finish within 0.05 s: stopped"):
        verifier.verify(slow)
    assert time.monotonic() - t0 < 0.9, "answered at the timeout, not when the work would have ended"
    assert not alive(first), "the worker doing it was killed"
    assert verifier.pid not in (None, first)
    verifier.timeout_s = 60.0
    served = verifier.verify(policy_file(chain(1, n=8), name="next"))
    assert served.describe["name"] == "next", "a fresh worker serves the next request"
