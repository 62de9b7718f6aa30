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
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.control.bridge import DaemonBridge
from spinal.firmware_host.control.calls import LinkCalls
from spinal.firmware_host.control.handle import DaemonHandle
from spinal.firmware_host.control.link import Link, LinkClosed
from spinal.firmware_host.control.protocol import STOP_SOCKET_SUFFIX, Address, read_token
from spinal.firmware_host.control.server import DEFAULT_LIMITS, ServerLimits
from spinal.firmware_host.control.service import ControlService
from spinal.firmware_host.policy_store import PolicyStore, StoreError
from spinal.rt.process import SetupItem, start_pinned

log = logging.getLogger(__name__)

CONTROL_NICENESS = 10  # the loop's process wins any fight for a core
READY_TIMEOUT_S = 120.0  # a spawned interpreter importing numpy on a loaded machine
STOP_TIMEOUT_S = 5.0
EXPIRE_EVERY_S = 1.0
LOST_REAP_S = 1.0  # how long the bridge waits for a lost control process's exit status, to say it
PORT_TRIES = 16  # `listen = HOST:0`: tries at a free port whose UDP twin is free too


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


def _tcp_listener(listen: str) -> tuple[socket.socket, socket.socket]:
    """The TCP listener and, on the same address and port, the UDP socket for stop datagrams."""
    try:
        address = Address.parse(listen)
        if address.unix_path is not None:
            raise ValueError("a unix: address belongs in unix_socket")
    except ValueError as exc:
        raise ControlError(
            f"[control] listen = {listen!r}: {exc}; allowed: HOST:PORT, e.g. 127.0.0.1:7400"
        ) from None
    family = socket.AF_INET6 if ":" in address.host else socket.AF_INET
    for _ in range(PORT_TRIES if address.port == 0 else 1):
        sock = _bind_tcp(listen, address, family)
        port = sock.getsockname()[1]
        udp = socket.socket(family, socket.SOCK_DGRAM)
        try:
            udp.bind((address.host, port))
        except OSError as exc:
            udp.close()
            sock.close()
            if address.port == 0 and exc.errno == errno.EADDRINUSE:
                continue  # a free TCP port whose UDP twin is taken: pick another
            raise ControlError(
                f"[control] listen = {listen!r}: UDP port {port} (for stop datagrams, beside the TCP "
                f"port) is {'in use' if exc.errno == errno.EADDRINUSE else exc.strerror or exc}; stop "
                "what holds it or give another port"
            ) from None
        break
    else:
        raise ControlError(f"[control] listen = {listen!r}: no free TCP and UDP port pair found")
    host = sock.getsockname()[0]
    with contextlib.suppress(ValueError):
        if not ipaddress.ip_address(host).is_loopback:
            log.warning("the control channel listens on %s: reachable from other machines", listen)
    return sock, udp


def _bind_tcp(listen: str, address: Address, family: socket.AddressFamily) -> socket.socket:
    try:
        return socket.create_server((address.host, address.port), family=family, backlog=64)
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


def _unix_socket(path: Path, kind: socket.SocketKind, where: str) -> socket.socket:
    """A Unix socket bound at `path` (mode 0600), replacing a stale one a daemon that is gone left."""
    try:
        if path.exists() or path.is_symlink():
            if not stat.S_ISSOCK(path.lstat().st_mode):
                raise ControlError(f"{where}: exists and is not a socket; give a path for a new socket")
            with socket.socket(socket.AF_UNIX, kind) as probe:
                try:
                    probe.connect(str(path))
                except OSError:
                    path.unlink()  # a socket left by a daemon that is gone
                else:
                    raise ControlError(
                        f"{where}: another daemon is serving on it; stop it or give another path"
                    )
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ControlError(
            f"{where}: cannot make its folder or replace it ({exc.strerror or exc}); give a path in a "
            "folder this user can write"
        ) from None
    sock = socket.socket(socket.AF_UNIX, kind)
    try:
        sock.bind(str(path))
        os.chmod(path, 0o600)
        if kind == socket.SOCK_STREAM:
            sock.listen(64)
    except OSError as exc:
        sock.close()
        raise ControlError(f"{where}: cannot listen there ({exc.strerror or exc})") from None
    return sock


def stop_socket_path(unix_socket: Path) -> Path:
    """The Unix datagram socket for stops, beside the stream socket: `spinal.sock` → `spinal.sock.stop`."""
    return unix_socket.with_name(unix_socket.name + STOP_SOCKET_SUFFIX)


@dataclass
class Sockets:
    """The control channel's sockets, bound: stream listeners, stop datagram sockets, and where."""

    listeners: list[socket.socket]
    datagrams: list[socket.socket]
    where: dict[str, Any]

    def close(self) -> None:
        """Close every socket and remove the Unix socket files this bound."""
        for s in [*self.listeners, *self.datagrams]:
            s.close()
        for key in ("unix", "stop_unix"):
            if self.where.get(key):
                Path(self.where[key]).unlink(missing_ok=True)


def open_listeners(config: DaemonConfig) -> Sockets:
    """The [control] sockets, bound and listening, and where they are; ControlError naming the key if not."""
    ctl = config.control
    sockets = Sockets([], [], {"tcp": None, "unix": None, "stop_udp": None, "stop_unix": None})
    try:
        if ctl.listen:
            tcp, udp = _tcp_listener(ctl.listen)
            sockets.listeners.append(tcp)
            sockets.datagrams.append(udp)
            host, port = tcp.getsockname()[:2]
            sockets.where["tcp"] = sockets.where["stop_udp"] = [str(host), int(port)]
        if ctl.unix_socket is not None:
            where = f"[control] unix_socket = {str(ctl.unix_socket)!r}"
            sockets.listeners.append(_unix_socket(ctl.unix_socket, socket.SOCK_STREAM, where))
            sockets.where["unix"] = str(ctl.unix_socket)
            stop_path = stop_socket_path(ctl.unix_socket)
            sockets.datagrams.append(
                _unix_socket(stop_path, socket.SOCK_DGRAM, f"{where} (its stop socket {stop_path.name})")
            )
            sockets.where["stop_unix"] = str(stop_path)
    except ControlError:
        sockets.close()
        raise
    if not sockets.listeners:
        raise ControlError("[control] has neither listen nor unix_socket: give one, or set enabled = false")
    return sockets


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
    sockets = Sockets([], [], {})
    try:
        try:
            sockets = open_listeners(config)  # first: a port in use leaves no token file behind
            token = control_token(config)
        except ControlError as exc:
            link.send({"op": "failed", "error": str(exc)})
            return 2
        link.send({"op": "ready", **sockets.where})
        attach = link.recv()
        if attach.get("op") != "attach":
            return 0
        try:
            assert config.store_dir is not None
            store = PolicyStore(config.store_dir)
        except (OSError, StoreError) as exc:
            link.send({"op": "failed", "error": f"[store] dir = {str(config.store_dir)!r}: {exc}"})
            return 2
        _serve(link, sockets, store, config, token, boot.limits)
    except LinkClosed:
        pass  # the daemon's process went away: so do we
    finally:
        sockets.close()
    return 0


def _serve(
    link: Link,
    sockets: Sockets,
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
    service = ControlService(sockets.listeners, calls, store, config, token, limits)
    box.append(service)
    server = service.server
    server.add_reader(link, calls.on_readable)
    for datagram in sockets.datagrams:
        server.add_datagram(datagram)

    def expire() -> None:
        calls.expire()
        server.call_later(EXPIRE_EVERY_S, expire)

    server.call_later(EXPIRE_EVERY_S, expire)
    link.send({"op": "serving"})
    service.start()  # after: the store worker may ask the daemon for things at once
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
        self._handle: DaemonHandle | None = None
        self._stopping = threading.Event()
        tcp = where.get("tcp")
        self.tcp_address: tuple[str, int] | None = (str(tcp[0]), int(tcp[1])) if tcp else None
        self.unix_path: Path | None = Path(where["unix"]) if where.get("unix") else None
        self.affinity = affinity or SetupItem()  # what `start` got for [process] control_cpu_affinity
        self.stop_unix_path: Path | None = Path(where["stop_unix"]) if where.get("stop_unix") else None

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
        self._handle = handle
        self._bridge = DaemonBridge(handle, self._link, on_lost=self._lost)
        self._bridge.start()

    def _lost(self) -> None:
        """The link closed without `stop` (the control process died): a fault, latched SAFE on every rig
        at the next tick, and said once with the process's exit status (bridge's thread)."""
        if self._stopping.is_set() or self._handle is None:
            return
        self._handle.control_lost(f"control process lost (pid {self.pid}): no control channel")
        try:
            code: int | None = self._process.wait(LOST_REAP_S)
        except subprocess.TimeoutExpired:
            code = None
        how = (
            f"exit status {code}"
            if code is not None and code >= 0
            else (f"killed by signal {-code}" if code is not None else "still running, its link closed")
        )
        log.error(
            "the control process (pid %d) is gone (%s): every rig is latched SAFE and nothing can arm "
            "it again; stop the daemon (SIGTERM, or SIGUSR1 for an e-stop) and start it again",
            self.pid,
            how,
        )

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
        self._stopping.set()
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
