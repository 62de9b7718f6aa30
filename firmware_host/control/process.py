"""The control channel's own process, and the daemon-side object that starts, attaches and stops it.

The daemon's process holds the loop; nothing that arrives on the control channel may take its GIL
for long, so the server, request decoding, the token check, uploads, verification and the store run
in a separate (spawned, niced) process. The two talk over a pipe in small bounded messages; in the
daemon's process only `DaemonBridge`'s two small threads touch it.

    control = ControlProcess.start(config)   # binds the sockets, reads or creates the token
    daemon = Daemon(config, options, store=PolicyStore(config.store_dir))
    control.attach(daemon)                   # opens the store, starts serving
    try:
        daemon.run()
    finally:
        control.stop()

The control process ends when `stop` asks it to, and by itself when the daemon's process goes away.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import ipaddress
import logging
import os
import pickle
import secrets
import signal
import socket
import stat
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.control.bridge import DaemonBridge
from spinal.firmware_host.control.calls import LinkCalls
from spinal.firmware_host.control.handle import DaemonHandle
from spinal.firmware_host.control.link import Link, LinkClosed
from spinal.firmware_host.control.protocol import Address, read_token
from spinal.firmware_host.control.server import DEFAULT_LIMITS, ServerLimits
from spinal.firmware_host.control.service import ControlService
from spinal.firmware_host.policy_store import PolicyStore, StoreError
from spinal.rt.process import SetupItem, start_pinned

log = logging.getLogger(__name__)

CONTROL_NICENESS = 10  # the loop's process wins any fight for a core
READY_TIMEOUT_S = 120.0  # a spawned interpreter importing numpy on a loaded machine
STOP_TIMEOUT_S = 5.0
EXPIRE_EVERY_S = 1.0


class ControlError(RuntimeError):
    """The control channel cannot start as configured; the message names the key and what is allowed."""


def read_or_create_token(path: Path) -> str:
    """The token on the file's first line; a new random one (file mode 0600) if there is no file."""
    if path.exists() or path.is_symlink():
        return read_token(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    with os.fdopen(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "w") as f:
        f.write(token + "\n")
    log.warning("control token created in %s", path)
    return token


def control_token(config: DaemonConfig) -> str:
    """The token from [control] token, or token_file (created if missing); ControlError if neither works."""
    ctl = config.control
    if ctl.token:
        return ctl.token
    if ctl.token_file is None:
        raise ControlError("[control] needs token or token_file: state-changing requests require it")
    try:
        return read_or_create_token(ctl.token_file)
    except (OSError, ValueError) as exc:
        reason = exc if isinstance(exc, ValueError) else (exc.strerror or exc)
        raise ControlError(
            f"[control] token_file = {str(ctl.token_file)!r}: {reason}; it must be a file whose first "
            "line is the token (it is created if missing)"
        ) from None


def _tcp_listener(listen: str) -> socket.socket:
    try:
        address = Address.parse(listen)
        if address.unix_path is not None:
            raise ValueError("a unix: address belongs in unix_socket")
    except ValueError as exc:
        raise ControlError(
            f"[control] listen = {listen!r}: {exc}; allowed: HOST:PORT, e.g. 127.0.0.1:7400"
        ) from None
    try:
        family = socket.AF_INET6 if ":" in address.host else socket.AF_INET
        sock = socket.create_server((address.host, address.port), family=family, backlog=64)
    except socket.gaierror as exc:
        raise ControlError(
            f"[control] listen = {listen!r}: unknown host ({exc.strerror}); allowed: an address of this "
            "machine, e.g. 127.0.0.1:7400 (loopback, the default)"
        ) from None
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise ControlError(
                f"[control] listen = {listen!r}: the port is in use (another spinal daemon, or another "
                "program, listens there); stop it or give another port"
            ) from None
        raise ControlError(
            f"[control] listen = {listen!r}: cannot listen there ({exc.strerror or exc}); allowed: an "
            "address of this machine, e.g. 127.0.0.1:7400 (loopback, the default)"
        ) from None
    host = sock.getsockname()[0]
    with contextlib.suppress(ValueError):
        if not ipaddress.ip_address(host).is_loopback:
            log.warning("the control channel listens on %s: reachable from other machines", listen)
    return sock


def _unix_listener(path: Path) -> socket.socket:
    where = f"[control] unix_socket = {str(path)!r}"
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise ControlError(f"{where}: exists and is not a socket; give a path for a new socket")
        with socket.socket(socket.AF_UNIX) as probe:
            try:
                probe.connect(str(path))
            except OSError:
                path.unlink()  # a socket left by a daemon that is gone
            else:
                raise ControlError(f"{where}: another daemon is serving on it; stop it or give another path")
    path.parent.mkdir(parents=True, exist_ok=True)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(str(path))
        os.chmod(path, 0o600)
        sock.listen(64)
    except OSError as exc:
        sock.close()
        raise ControlError(f"{where}: cannot listen there ({exc.strerror or exc})") from None
    return sock


def open_listeners(config: DaemonConfig) -> tuple[list[socket.socket], dict[str, Any]]:
    """The [control] sockets, bound and listening, and where they are; ControlError naming the key if not."""
    ctl = config.control
    listeners: list[socket.socket] = []
    where: dict[str, Any] = {"tcp": None, "unix": None}
    try:
        if ctl.listen:
            tcp = _tcp_listener(ctl.listen)
            listeners.append(tcp)
            host, port = tcp.getsockname()[:2]
            where["tcp"] = [str(host), int(port)]
        if ctl.unix_socket is not None:
            listeners.append(_unix_listener(ctl.unix_socket))
            where["unix"] = str(ctl.unix_socket)
    except ControlError:
        for s in listeners:
            s.close()
        raise
    if not listeners:
        raise ControlError("[control] has neither listen nor unix_socket: give one, or set enabled = false")
    return listeners, where


@dataclass(frozen=True)
class _Bootstrap:
    """What the control process is given on its stdin (pickled: it comes from its own parent)."""

    config: DaemonConfig
    limits: ServerLimits
    log_level: int


def child_main(argv: list[str] | None = None) -> int:
    """The control process's main: bind, report, wait to be attached, serve until stopped."""
    parser = argparse.ArgumentParser(prog="python -m spinal.firmware_host.control")
    parser.add_argument("--fd", type=int, required=True, help="this end of the daemon's socket pair")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the daemon's to handle; it stops us
    with contextlib.suppress(OSError):
        os.nice(CONTROL_NICENESS)
    boot: _Bootstrap = pickle.load(sys.stdin.buffer)
    logging.basicConfig(level=boot.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    link = Link(socket.socket(fileno=args.fd))
    config = boot.config
    listeners: list[socket.socket] = []
    try:
        try:
            listeners, where = open_listeners(config)  # first: a port in use leaves no token file behind
            token = control_token(config)
        except ControlError as exc:
            link.send({"op": "failed", "error": str(exc)})
            return 2
        link.send({"op": "ready", **where})
        attach = link.recv()
        if attach.get("op") != "attach":
            return 0
        try:
            assert config.store_dir is not None
            store = PolicyStore(config.store_dir)
        except (OSError, StoreError) as exc:
            link.send({"op": "failed", "error": f"[store] dir = {str(config.store_dir)!r}: {exc}"})
            return 2
        _serve(link, listeners, store, config, token, boot.limits)
    except LinkClosed:
        pass  # the daemon's process went away: so do we
    finally:
        for s in listeners:
            s.close()
        if config.control.unix_socket is not None and listeners:
            config.control.unix_socket.unlink(missing_ok=True)
    return 0


def _serve(
    link: Link,
    listeners: list[socket.socket],
    store: PolicyStore,
    config: DaemonConfig,
    token: str,
    limits: ServerLimits,
) -> None:
    box: list[ControlService] = []

    def on_command(message: dict[str, Any]) -> None:
        if message.get("op") == "stop":
            box[0].server.stop()

    calls = LinkCalls(link, on_command, on_closed=lambda: box[0].server.stop())
    service = ControlService(listeners, calls, store, config, token, limits)
    box.append(service)
    server = service.server
    server.add_reader(link, calls.on_readable)

    def expire() -> None:
        calls.expire()
        server.call_later(EXPIRE_EVERY_S, expire)

    server.call_later(EXPIRE_EVERY_S, expire)
    service.start()
    link.send({"op": "serving"})
    try:
        server.serve()
    finally:
        service.stop()


class ControlProcess:
    """The daemon's side of the control channel: the control process, and the bridge to the handle."""

    def __init__(
        self,
        config: DaemonConfig,
        process: subprocess.Popen[bytes],
        link: Link,
        where: dict[str, Any],
        affinity: SetupItem | None = None,
    ):
        self.config = config
        self._process = process
        self._link = link
        self._bridge: DaemonBridge | None = None
        tcp = where.get("tcp")
        self.tcp_address: tuple[str, int] | None = (str(tcp[0]), int(tcp[1])) if tcp else None
        self.unix_path: Path | None = Path(where["unix"]) if where.get("unix") else None
        self.affinity = affinity or SetupItem()  # what `start` got for [process] control_cpu_affinity

    @classmethod
    def start(
        cls,
        config: DaemonConfig,
        *,
        limits: ServerLimits = DEFAULT_LIMITS,
        timeout_s: float = READY_TIMEOUT_S,
    ) -> ControlProcess:
        """Start the control process; raises ControlError with its one-line reason if it cannot serve."""
        if config.store_dir is None:
            raise ControlError("the control channel needs a [store] dir to keep uploaded policies in")
        ours, theirs = socket.socketpair()
        try:
            process, affinity = start_pinned(
                config.process.control_cpu_affinity,
                lambda: subprocess.Popen(
                    [sys.executable, "-m", "spinal.firmware_host.control", "--fd", str(theirs.fileno())],
                    stdin=subprocess.PIPE,
                    pass_fds=(theirs.fileno(),),
                ),
            )
        finally:
            theirs.close()
        assert process.stdin is not None
        boot = _Bootstrap(config, limits, logging.getLogger().getEffectiveLevel())
        try:
            process.stdin.write(pickle.dumps(boot))
            process.stdin.close()
        except OSError:
            pass  # it died already: _expect reports how
        link = Link(ours)
        message = _expect(link, process, timeout_s, "ready")
        return cls(config, process, link, message, affinity)

    def attach(self, handle: DaemonHandle, *, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Open the store and start serving requests for `handle` (after its store holds its policies:
        the daemon records the config's files there on a first start)."""
        self._link.send({"op": "attach"})
        _expect(self._link, self._process, timeout_s, "serving")
        self._bridge = DaemonBridge(handle, self._link)
        self._bridge.start()

    @property
    def address(self) -> str:
        """Where a client reaches it: the TCP address if there is one, else the Unix socket."""
        if self.tcp_address is not None:
            return f"{self.tcp_address[0]}:{self.tcp_address[1]}"
        return f"unix:{self.unix_path}"

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def alive(self) -> bool:
        return self._process.poll() is None

    def stop(self) -> None:
        """Stop serving and wait for the process to end (killing it if it will not)."""
        with contextlib.suppress(LinkClosed):
            self._link.send({"op": "stop"})
        _reap(self._process)
        self._link.shutdown()
        if self._bridge is not None:
            self._bridge.join()
        self._link.close()

    def __enter__(self) -> ControlProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _reap(process: subprocess.Popen[bytes]) -> None:
    try:
        process.wait(STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        log.error("control process did not stop within %s s: killing it", STOP_TIMEOUT_S)
        process.kill()
        process.wait(STOP_TIMEOUT_S)


def _expect(link: Link, process: subprocess.Popen[bytes], timeout_s: float, op: str) -> dict[str, Any]:
    """The control process's next lifecycle message, which must be `op`; ControlError otherwise."""
    try:
        if not link.poll(timeout_s):
            raise ControlError(f"the control process did not report {op!r} within {timeout_s:g} s")
        message = link.recv()
    except (ControlError, LinkClosed) as exc:
        process.kill()
        _reap(process)
        link.close()
        if isinstance(exc, ControlError):
            raise
        raise ControlError(
            f"the control process ended before it was {op} (exit code {process.returncode})"
        ) from None
    if message.get("op") == op:
        return message
    _reap(process)
    link.close()
    raise ControlError(str(message.get("error") or f"the control process sent {message!r} instead of {op!r}"))
