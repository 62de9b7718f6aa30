"""Policy verification in a worker process of its own: memory-limited, and killed when it runs late.

An uploaded policy is verified completely (`load_policy`: executor built, model run, step timed) before
it is stored. A model can ask for more memory than any check foresees, or take longer than its
requester waits, so the control process never verifies in itself: it hands the file to this worker,
whose address space may grow at most `VERIFY_MEMORY_BYTES` past what its imports took (RLIMIT_AS), and
which is killed if it has not answered within `VERIFY_TIMEOUT_S`, so the next request is served by a
fresh one. The worker is started ahead of need, dies with the control process (PR_SET_PDEATHSIG), and
talks over its stdin and stdout in length-prefixed frames: the config once (pickled: it comes from its
own parent), then a policy file per request; its answers are msgpack, never pickle (it reads untrusted
files).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import pickle
import resource
import select
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import IO, Any

import msgpack

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.policy_loader import PolicyRejected, load_policy

log = logging.getLogger(__name__)

VERIFY_TIMEOUT_S = 20.0  # below the control server's 30 s request deadline: this refusal comes first
VERIFY_MEMORY_BYTES = 768 * 1024 * 1024
MAX_REPLY_BYTES = 64 * 1024
_HEADER = struct.Struct("<I")
OUT_OF_MEMORY = "verification ran out of memory: the policy needs more than its worker may use"
PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class Verified:
    """What the worker found: the policy as `LoadedPolicy.describe` gives it."""

    describe: dict[str, Any]


def _write(stream: IO[bytes], data: bytes) -> None:
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_exact(fd: int, n: int, deadline: float | None) -> bytearray:
    """n bytes from `fd` into one buffer, or TimeoutError past `deadline` (monotonic), or EOFError if it
    closed first."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        k = os.readv(fd, [view[got:]])
        if not k:
            raise EOFError
        got += k
    return buf


class Verifier:
    """The control process's side: one worker at a time, started ahead of need, replaced after a kill."""

    def __init__(
        self,
        config: DaemonConfig,
        *,
        timeout_s: float = VERIFY_TIMEOUT_S,
        memory_bytes: int = VERIFY_MEMORY_BYTES,
    ) -> None:
        self.config = config
        self.timeout_s = timeout_s
        self.memory_bytes = memory_bytes
        self._worker: subprocess.Popen[bytes] | None = None
        self._ready = False

    def start(self) -> None:
        """Spawn the worker now, so the first request does not wait for its imports."""
        if self._worker is None or self._worker.poll() is not None:
            self._spawn()

    def _spawn(self) -> None:
        self._ready = False
        self._worker = subprocess.Popen(
            [sys.executable, "-m", "spinal.firmware_host.control.verifier", str(self.memory_bytes)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        assert self._worker.stdin is not None
        with contextlib.suppress(OSError):  # it died already: the next verify reports how
            _write(self._worker.stdin, pickle.dumps(self.config))

    def verify(self, data: bytes) -> Verified:
        """Verify a policy file in the worker; PolicyRejected with the reason (the worker's, or that it
        ran out of memory, crashed, or ran past the timeout and was killed)."""
        self.start()
        worker = self._worker
        assert worker is not None and worker.stdin is not None and worker.stdout is not None
        fd = worker.stdout.fileno()
        deadline = time.monotonic() + self.timeout_s
        if not self._ready:
            self._await_ready(fd, deadline)
        try:
            _write(worker.stdin, data)
            (n,) = _HEADER.unpack(_read_exact(fd, _HEADER.size, deadline))
            if n > MAX_REPLY_BYTES:
                raise EOFError
            reply = msgpack.unpackb(_read_exact(fd, n, deadline), raw=False)
        except TimeoutError:
            self._kill()
            raise PolicyRejected(
                f"verification did not finish within {self.timeout_s:g} s: stopped (the next request is "
                "served by a fresh worker)"
            ) from None
        except (EOFError, OSError, ValueError) as exc:
            code = self._kill(grace_s=1.0)
            if code is None:  # alive, but it broke off the exchange: stopped
                how = f"its worker broke off ({type(exc).__name__}) and was stopped"
            elif code < 0:
                how = f"its worker died of signal {-code}"
            else:
                how = f"its worker ended with exit code {code}"
            raise PolicyRejected(
                f"verification failed: {how}; a model that needs more than "
                f"{self.memory_bytes // (1024 * 1024)} MiB to load ends it so"
            ) from None
        if not isinstance(reply, dict) or not reply.get("ok"):
            error = reply.get("error") if isinstance(reply, dict) else None
            if not isinstance(reply, dict) or reply.get("restart"):
                self._kill()  # a worker that ran out of memory is not reused
            raise PolicyRejected(str(error or "verification failed"))
        return Verified(dict(reply.get("describe") or {}))

    def _await_ready(self, fd: int, deadline: float) -> None:
        """The worker's ready frame (its imports done), or PolicyRejected: still starting, or dead."""
        try:
            _read_exact(fd, _HEADER.size, deadline)
        except TimeoutError:  # still importing on a loaded machine: keep it, it will be ready
            raise PolicyRejected(
                f"the verification worker is still starting after {self.timeout_s:g} s: try again"
            ) from None
        except (EOFError, OSError):
            code = self._kill(grace_s=1.0)
            raise PolicyRejected(f"the verification worker failed to start (exit code {code})") from None
        self._ready = True

    def _kill(self, grace_s: float = 0.0) -> int | None:
        """Stop the worker and start the next one; the exit code it ended with by itself within
        `grace_s`, or None if it had to be killed."""
        worker, self._worker = self._worker, None
        code = None
        if worker is not None:
            try:
                code = worker.wait(grace_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(OSError):
                    worker.kill()
                worker.wait()
            for stream in (worker.stdin, worker.stdout):
                with contextlib.suppress(OSError):
                    stream.close()  # type: ignore[union-attr]
        self._spawn()
        return code

    @property
    def pid(self) -> int | None:
        return self._worker.pid if self._worker is not None else None

    def close(self) -> None:
        worker, self._worker = self._worker, None
        if worker is None:
            return
        with contextlib.suppress(OSError):
            worker.stdin.close()  # type: ignore[union-attr]  # EOF: the worker ends
        try:
            worker.wait(2.0)
        except subprocess.TimeoutExpired:
            worker.kill()
            worker.wait()
        with contextlib.suppress(OSError):
            worker.stdout.close()  # type: ignore[union-attr]


# -- the worker ---------------------------------------------------------------------------------------


def _die_with_parent() -> None:
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() == 1:  # the parent died before the request took effect
        os._exit(0)


def _address_space() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _answer(data: bytes, config: DaemonConfig) -> dict[str, Any]:
    try:
        loaded = load_policy(data, config)
    except PolicyRejected as exc:
        return {"ok": False, "error": str(exc)}
    except MemoryError:
        return {"ok": False, "restart": True, "error": OUT_OF_MEMORY}
    except Exception as exc:  # onnxruntime's own errors on allocation failure, and any other defect
        return {"ok": False, "restart": True, "error": f"verification failed: {type(exc).__name__}: {exc}"}
    return {"ok": True, "describe": loaded.describe()}


def worker_main(argv: list[str]) -> int:
    """Read the config, cap the address space, answer requests until stdin closes."""
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    fd_in = sys.stdin.buffer.fileno()
    out = sys.stdout.buffer
    try:
        (n,) = _HEADER.unpack(_read_exact(fd_in, _HEADER.size, None))
        config: DaemonConfig = pickle.loads(_read_exact(fd_in, n, None))
    except EOFError:
        return 0
    limit = _address_space() + int(argv[0])
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    out.write(_HEADER.pack(0))
    out.flush()
    while True:
        try:
            (n,) = _HEADER.unpack(_read_exact(fd_in, _HEADER.size, None))
            data = _read_exact(fd_in, n, None)
        except EOFError:
            return 0
        except MemoryError:  # the file alone is more than the worker may hold: say so, and end
            _write(out, msgpack.packb({"ok": False, "restart": True, "error": OUT_OF_MEMORY}))
            return 1
        reply = msgpack.packb(_answer(data, config), use_bin_type=True)
        if len(reply) > MAX_REPLY_BYTES:
            reply = msgpack.packb({"ok": False, "error": "verification's answer too long"}, use_bin_type=True)
        _write(out, reply)


if __name__ == "__main__":
    sys.exit(worker_main(sys.argv[1:]))
