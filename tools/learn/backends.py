"""Where rollouts run: in this process, on a local process pool, or as Ray tasks; nothing else differs.

Every backend is `map(fn, tasks) -> list` in task order. A task carries its own seed, so the same
tasks give the same results on any backend and any number of workers. Per-process state (an
emulator) is built by an `initializer` once in each process that runs rollouts, before its first one.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")
Initializer = Callable[..., None] | None

_initialised: set[str] = set()


def ensure_initialised(key: str, initializer: Initializer, initargs: tuple[Any, ...]) -> None:
    """Run `initializer(*initargs)` once per process and `key` (one key per backend instance): Ray
    reuses its worker processes across tasks and backends."""
    if initializer is None:
        return
    if key not in _initialised:
        initializer(*initargs)
        _initialised.add(key)


class Backend(Protocol):
    name: str
    workers: int

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> list[R]:
        """`[fn(t) for t in tasks]`, wherever the backend runs them."""

    def close(self) -> None:
        """Stop the workers this backend started."""


class _ContextManaged:
    def close(self) -> None:
        """Nothing to stop."""

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalBackend(_ContextManaged):
    """Sequentially in the calling process: the reference every other backend must match."""

    name = "local"

    def __init__(self, initializer: Initializer = None, initargs: tuple[Any, ...] = ()) -> None:
        self.workers = 1
        if initializer is not None:
            initializer(*initargs)

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> list[R]:
        return [fn(t) for t in tasks]


class ProcessBackend(_ContextManaged):
    """A spawn-context process pool (no fork of a process that may hold threads or a MuJoCo model)."""

    name = "process"

    def __init__(self, workers: int, initializer: Initializer = None, initargs: tuple[Any, ...] = ()) -> None:
        self.workers = workers
        self._pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=initializer,
            initargs=initargs,
        )

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> list[R]:
        chunk = max(1, len(tasks) // (4 * self.workers))  # a few round trips per worker, not one per task
        return list(self._pool.map(fn, tasks, chunksize=chunk))

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _ray_call(
    key: str, initializer: Initializer, initargs: tuple[Any, ...], fn: Callable[[Any], Any], task: Any
) -> Any:
    ensure_initialised(key, initializer, initargs)
    return fn(task)


class RayBackend(_ContextManaged):
    """The same function as Ray tasks: on the cluster at `address`, or on a local instance it starts."""

    name = "ray"

    def __init__(
        self,
        workers: int,
        address: str | None = None,
        initializer: Initializer = None,
        initargs: tuple[Any, ...] = (),
    ) -> None:
        import ray  # only this backend needs Ray, and its import is slow

        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            quiet: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False}
            if address is None:
                # A local instance sends nothing off the machine unless the user opts in.
                os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
                ray.init(num_cpus=workers, include_dashboard=False, **quiet)
            else:
                ray.init(address=address, **quiet)
        self.workers = workers if address is None else int(ray.cluster_resources().get("CPU", workers))
        self._initializer, self._initargs = initializer, initargs
        self._key = uuid.uuid4().hex
        self._remote = ray.remote(num_cpus=1)(_ray_call)

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> list[R]:
        fn_ref = self._ray.put(fn)
        init = (self._key, self._initializer, self._initargs)
        refs = [self._remote.remote(*init, fn_ref, t) for t in tasks]
        return list(self._ray.get(refs))

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
            self._started = False


def make_backend(
    kind: str,
    workers: int | None = None,
    address: str | None = None,
    initializer: Initializer = None,
    initargs: tuple[Any, ...] = (),
) -> LocalBackend | ProcessBackend | RayBackend:
    """`local`, `process` (default workers: the CPU count) or `ray` (`address` for an existing cluster)."""
    n = workers or os.cpu_count() or 1
    if kind == "local":
        return LocalBackend(initializer, initargs)
    if kind == "process":
        return ProcessBackend(n, initializer, initargs)
    if kind == "ray":
        return RayBackend(n, address, initializer, initargs)
    raise ValueError(f"unknown backend {kind!r}; use local, process or ray")
