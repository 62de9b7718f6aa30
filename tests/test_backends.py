"""Rollout backends: local, process pool and Ray give the same training run for the same seed."""

from __future__ import annotations

import numpy as np
import pytest

from spinal.tools.learn.backends import LocalBackend, ensure_initialised, make_backend
from spinal.tools.train import pi2, toy
from spinal.tools.train.rollout import EVALUATE, EXPLORE, task_seed

PLANT = toy.PointMass(ticks=60)
CFG = pi2.VariableImpedanceConfig(trials=2, rollouts=4, eval_rollouts=2, hold_ticks=20, seed=11)


def _train(kind: str, workers: int = 2) -> pi2.TrainingResult:
    reference = toy.demo_reference(PLANT)
    gain = np.full_like(reference, 180.0)
    with make_backend(kind, workers=workers, initializer=toy.init_worker, initargs=(PLANT,)) as backend:
        return pi2.train(CFG, gain, reference, toy.run_in_worker, backend)


def _same(a: pi2.TrainingResult, b: pi2.TrainingResult) -> None:
    np.testing.assert_array_equal(a.payload.gain_ma_per_mm, b.payload.gain_ma_per_mm)
    np.testing.assert_array_equal(a.payload.reference_m, b.payload.reference_m)
    assert [r.costs for r in a.curve] == [r.costs for r in b.curve]
    for ra, rb in zip(a.curve, b.curve, strict=True):
        for ta, tb in zip(ra.traces, rb.traces, strict=True):
            np.testing.assert_array_equal(ta["length_m"], tb["length_m"])


@pytest.fixture(scope="module")
def local_run() -> pi2.TrainingResult:
    return _train("local")


def test_rollouts_differ_only_through_their_seeds(local_run: pi2.TrainingResult) -> None:
    # Noise-free evaluations of one trial run one policy; their seeds (encoder noise) differ.
    first = local_run.curve[0]
    assert len(set(first.costs)) == len(first.costs)


def test_process_pool_matches_local(local_run: pi2.TrainingResult) -> None:
    _same(local_run, _train("process", workers=2))


def test_ray_matches_local(local_run: pi2.TrainingResult) -> None:
    _same(local_run, _train("ray", workers=2))


def test_task_seeds_depend_on_trial_stream_and_index_only() -> None:
    seeds = {task_seed(5, t, s, i) for t in range(3) for s in (EXPLORE, EVALUATE) for i in range(10)}
    assert len(seeds) == 60
    # Known answers: numpy's SeedSequence promises the same stream on every machine and numpy version,
    # so every backend, worker and later rerun draws these seeds for these rollouts.
    assert task_seed(5, 1, EXPLORE, 2) == 104331856019241716
    assert task_seed(5, 1, EVALUATE, 2) == 5560030111273410699
    assert task_seed(0, 0, EXPLORE, 0) == 7896617691693857887
    assert all(0 <= s < 2**63 for s in seeds)


def test_local_backend_runs_the_initializer_once_and_keeps_order() -> None:
    calls: list[int] = []
    backend = LocalBackend(calls.append, (1,))
    assert backend.map(lambda x: x * x, [3, 1, 2]) == [9, 1, 4]
    assert calls == [1]


def test_unknown_backend_is_refused() -> None:
    with pytest.raises(ValueError, match="local, process or ray"):
        make_backend("dask")


_init_calls: list[int] = []


def _record_init(x: int) -> None:
    _init_calls.append(x)


def test_the_per_process_initializer_runs_once_per_backend_key() -> None:
    _init_calls.clear()
    for key, x in (("a", 1), ("a", 1), ("b", 2), ("a", 1)):
        ensure_initialised(key, _record_init, (x,))
    ensure_initialised("c", None, ())
    assert _init_calls == [1, 2]
