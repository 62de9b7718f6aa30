"""`spinal view`: a Foxglove live view of a running daemon, through foxglove-sdk's WebSocket server.

The view is a client of the daemon's control channel (`subscribe` for each rig's telemetry rows,
`status` for safety transitions and policy activations), in a process of its own: the loop's process
serves the same rows it serves any subscriber, and nothing here can cost it a deadline. Rows become
the channels of `signal_channels`, the same as a recording's (`spinal telemetry export --mcap`), so a
Foxglove layout made on the live view opens the recording too. Foxglove over Rerun: one tool for the
live view and the MCAP files, which PlotJuggler opens as well.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import logging
import os
import re
import selectors
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spinal.firmware_host.control.protocol import Address, ControlClient, ProtocolError, RequestFailed
from spinal.firmware_host.control.server import DEFAULT_LIMITS
from spinal.rt.process import start_pinned
from spinal.tools.signal_channels import INFO, RigLayout, activation_text, encode, transition_text

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "127.0.0.1:8765"
DEFAULT_INTERVAL_S = 0.05
STATUS_INTERVAL_S = 0.5
RETRY_S = 1.0
CLIENT_TIMEOUT_S = 5.0
VIEW_NICENESS = 10  # as the control process: the loop's process wins any fight for a core
READY_TIMEOUT_S = 120.0  # a spawned interpreter importing numpy on a loaded machine
STOP_TIMEOUT_S = 5.0
# The control channel's work budget is shared by every client; the view takes at most this share of it.
VIEW_EVENTS_PER_S = DEFAULT_LIMITS.work_per_s / 2
MISSING_EXTRA = "the live view needs foxglove-sdk: pip install 'spinal[view]'"
_ENVELOPE = frozenset({"id", "ok", "event"})
URL_PATTERN = re.compile(r"ws://[^\s;,()]+")  # how the view's first line names its server


class ViewError(ValueError):
    """The live view cannot start as asked; one line naming what and what is allowed."""


def parse_listen(text: str) -> tuple[str, int]:
    """`HOST:PORT` on a loopback address (the view has no authentication: it stays on this machine)."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    try:
        number = int(port) if sep else -1
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise ViewError(
            f"view address {text!r} must be HOST:PORT on loopback, e.g. {DEFAULT_LISTEN}"
        ) from None
    if not 0 <= number <= 65535:
        raise ViewError(f"view address {text!r}: the port must be in 0..65535 (0 picks a free one)")
    if not loopback:
        raise ViewError(
            f"view address {text!r} is not a loopback address: the live view serves this machine only "
            f"(from another one, tunnel to it: ssh -L 8765:{DEFAULT_LISTEN} HOST)"
        )
    return host, number


def check_view(listen: str) -> None:
    """Refuse before a run what would stop its view from starting: an address off loopback, no SDK."""
    parse_listen(listen)
    _foxglove()


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise ViewError(MISSING_EXTRA) from None
    return foxglove


@dataclass
class _RigFeed:
    """One rig's channels on the server and where its ticks stand on the run's clock."""

    name: str
    kind: str
    table: Mapping[str, Sequence[Sequence[str]]] | None
    period_ns: int | None  # the rig's tick period, from the config or learned from two rows
    layout: RigLayout | None = None
    channels: dict[str, Any] = field(default_factory=dict)
    last: tuple[int, int] | None = None  # (tick, t_ns) of the newest row
    seen: set[tuple[Any, ...]] = field(default_factory=set)  # events already shown
    rows: int = 0

    def tick_time(self, tick: int) -> int | None:
        """The t_ns of a rig tick, from the newest row and the tick period (None until they are known)."""
        if self.last is None:
            return None
        last_tick, last_ns = self.last
        if self.period_ns is None:
            return last_ns if tick == last_tick else None
        return last_ns + (tick - last_tick) * self.period_ns


class LiveView:
    """Reads a daemon's control channel and serves its rigs' signals on a Foxglove WebSocket server."""

    def __init__(
        self,
        address: Address,
        listen: tuple[str, int],
        *,
        tables: Mapping[str, Any] | None = None,
        interval_s: float = DEFAULT_INTERVAL_S,
    ) -> None:
        """`tables`: each rig's name -> {"signals": SignalTable.as_meta(), "period_ns": ...} from the
        daemon's config; without them signals are named by their index."""
        self.address = address
        self.listen = listen
        self.tables = dict(tables or {})
        self.interval_s = interval_s
        self.stop_event = threading.Event()
        self.feeds: dict[str, _RigFeed] = {}
        self.bytes_logged = 0
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._foxglove = _foxglove()
        self._context = self._foxglove.Context()
        self._server: Any = None

    # -- the server ---------------------------------------------------------------------------------

    def start(self) -> str:
        """Start the WebSocket server and the readers; the server's ws:// URL."""
        host, port = self.listen
        try:
            self._server = self._foxglove.start_server(
                name="spinal", host=host, port=port, context=self._context
            )
        except Exception as exc:  # the SDK raises its own error types for a port in use or a bad host
            if "in use" in str(exc):
                raise ViewError(
                    f"cannot serve the live view on {host}:{port}: the port is in use (another live view, "
                    "or another program, listens there); give another HOST:PORT"
                ) from None
            raise ViewError(f"cannot serve the live view on {host}:{port}: {exc}") from None
        status = threading.Thread(target=self._follow_status, name="view-status", daemon=True)
        status.start()
        self._threads.append(status)
        return self.url

    @property
    def url(self) -> str:
        host = self.listen[0]
        return f"ws://{'[' + host + ']' if ':' in host else host}:{self._server.port}"

    def close(self) -> None:
        self.stop_event.set()
        end = time.monotonic() + CLIENT_TIMEOUT_S + 1.0  # a reader is at most one socket timeout away
        for t in self._threads:
            t.join(timeout=max(0.0, end - time.monotonic()))
        if self._server is not None:
            self._server.stop()
            self._server = None

    # -- status: rigs, transitions, activations --------------------------------------------------

    def _follow_status(self) -> None:
        while not self.stop_event.is_set():
            try:
                with ControlClient(self.address, timeout=CLIENT_TIMEOUT_S) as client:
                    for feed in self.feeds.values():
                        feed.seen.clear()  # a new connection may be a new daemon: show its events
                    while not self.stop_event.is_set():
                        self._on_status(client.call("status"))
                        self.stop_event.wait(STATUS_INTERVAL_S)
            except (ProtocolError, RequestFailed, OSError) as exc:
                log.debug("status from %s: %s", self.address, exc)
            self.stop_event.wait(RETRY_S)

    def _on_status(self, status: Mapping[str, Any]) -> None:
        rigs = status.get("rigs")
        if not isinstance(rigs, dict):
            return
        for name, view in rigs.items():
            if not isinstance(view, dict):
                continue
            if name not in self.feeds:
                self._add_rig(str(name), str(view.get("kind")), len(rigs))
            feed = self.feeds[name]
            active = view.get("active")
            if isinstance(active, dict):
                key = ("active", active.get("sha256"), active.get("since_tick"))
                self._event(feed, key, int(active.get("since_tick") or 0), INFO, activation_text(active))
            for t in view.get("transitions") or []:
                if isinstance(t, dict):
                    key = ("transition", t.get("tick"), t.get("from"), t.get("to"), t.get("cause"))
                    self._event(feed, key, int(t.get("tick") or 0), *transition_text(t))

    def _event(self, feed: _RigFeed, key: tuple[Any, ...], tick: int, level: int, text: str) -> None:
        """Show an event once, stamped with its tick's t_ns (it waits for the rig's first row)."""
        t_ns = feed.tick_time(tick)
        if key in feed.seen or t_ns is None or feed.layout is None:
            return
        feed.seen.add(key)
        topic, message = feed.layout.log(t_ns, level, text)
        self._log(feed, topic, encode(message), t_ns)

    def _add_rig(self, name: str, kind: str, n_rigs: int) -> None:
        info = self.tables.get(name) or {}
        feed = _RigFeed(name, kind, info.get("signals"), info.get("period_ns"))
        self.feeds[name] = feed
        interval = max(self.interval_s, n_rigs / VIEW_EVENTS_PER_S)
        if interval > self.interval_s:
            log.warning(
                "%d rigs: each streams every %g s (the view's share of the channel)", n_rigs, interval
            )
        t = threading.Thread(target=self._follow_rig, args=(feed, interval), name=f"view-{name}", daemon=True)
        t.start()
        self._threads.append(t)

    # -- telemetry: rows ----------------------------------------------------------------------------

    def _follow_rig(self, feed: _RigFeed, interval_s: float) -> None:
        while not self.stop_event.is_set():
            try:
                with ControlClient(self.address, timeout=CLIENT_TIMEOUT_S) as client:
                    client.call("subscribe", interval_s=interval_s, rig=feed.name)
                    while not self.stop_event.is_set():
                        event = client.receive()
                        if not event.get("ok") or event.get("event") == "end":
                            break
                        if event.get("event") == "telemetry":
                            self._on_row(feed, {k: v for k, v in event.items() if k not in _ENVELOPE})
            except (ProtocolError, RequestFailed, OSError) as exc:
                log.debug("telemetry of %s from %s: %s", feed.name, self.address, exc)
            self.stop_event.wait(RETRY_S)

    def _on_row(self, feed: _RigFeed, row: dict[str, Any]) -> None:
        if "tick" not in row or (feed.last is not None and int(row["tick"]) == feed.last[0]):
            return  # a row already shown (the channel resends the newest when no newer one came)
        try:
            layout = RigLayout.from_row(feed.name, feed.kind, row, feed.table)
        except ValueError as exc:
            log.warning("%s", exc)
            feed.table = None  # show the signals by index rather than not at all
            layout = RigLayout.from_row(feed.name, feed.kind, row, None)
        if layout != feed.layout:
            self._advertise(feed, layout)
        tick, t_ns = int(row["tick"]), int(row["t_ns"])
        if feed.period_ns is None and feed.last is not None and tick > feed.last[0]:
            feed.period_ns = (t_ns - feed.last[1]) // (tick - feed.last[0])
        feed.last = (tick, t_ns)
        feed.rows += 1
        for topic, message in layout.messages(row):
            self._log(feed, topic, encode(message), t_ns)

    def _advertise(self, feed: _RigFeed, layout: RigLayout) -> None:
        """(Re)create the rig's channels: on its first row, and when a restarted daemon's rig differs."""
        with self._lock:
            for channel in feed.channels.values():
                channel.close()
            feed.channels = {
                spec.topic: self._foxglove.Channel(
                    spec.topic,
                    schema=self._foxglove.Schema(
                        name=spec.schema_name, encoding="jsonschema", data=spec.schema_bytes()
                    ),
                    message_encoding="json",
                    context=self._context,
                    metadata={"rig": layout.rig, "kind": layout.kind},
                )
                for spec in layout.channels()
            }
            feed.layout = layout

    def _log(self, feed: _RigFeed, topic: str, data: bytes, t_ns: int) -> None:
        with self._lock:
            feed.channels[topic].log(data, log_time=max(0, t_ns))
            self.bytes_logged += len(data)


def config_tables(config_path: Path) -> dict[str, dict[str, Any]]:
    """Each rig's signal table and tick period from the daemon's config, so signals have their names."""
    from spinal.firmware_host.config import ConfigError, load_config

    try:
        config = load_config(config_path)
    except ConfigError as exc:
        raise ViewError(str(exc)) from None
    base = config.loop
    return {
        r.name: {"signals": r.signals().as_meta(), "period_ns": base.period_ns * r.divisor(base.base_hz)}
        for r in config.rigs
    }


# -- `spinal run --view`: the view as a child process ----------------------------------------------


class ViewProcess:
    """`spinal view` started by `spinal run --view`: its own niced process on the control process's CPUs."""

    def __init__(self, process: subprocess.Popen[str], url: str) -> None:
        self._process = process
        self.url = url

    @classmethod
    def start(
        cls,
        control_address: str,
        config_path: Path,
        listen: str,
        cpus: tuple[int, ...] | None = None,
        interval_s: float = DEFAULT_INTERVAL_S,
    ) -> ViewProcess:
        """Start it and wait until it serves; ViewError with its own reason if it cannot."""
        check_view(listen)
        command = [sys.executable, "-m", "spinal", "view", control_address, "--config", str(config_path)]
        command += ["--listen", listen, "--interval", str(interval_s), "--niceness", str(VIEW_NICENESS)]
        process, _ = start_pinned(
            cpus,
            lambda: subprocess.Popen(
                command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            ),
        )
        assert process.stdout is not None and process.stderr is not None
        line = _read_line(process.stdout, READY_TIMEOUT_S)
        found = URL_PATTERN.search(line)
        if found is None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=STOP_TIMEOUT_S)
            said = (process.stderr.read() if process.poll() is not None else "").strip().splitlines()
            cls(process, "").stop()
            if not said:
                raise ViewError(f"the live view did not start within {READY_TIMEOUT_S:g} s")
            raise ViewError(said[-1].removeprefix("spinal view: "))
        for stream in (process.stdout, process.stderr):  # keep its pipes drained: it must never block
            threading.Thread(target=_relay, args=(stream,), name="view-relay", daemon=True).start()
        return cls(process, found.group(0))

    @property
    def pid(self) -> int:
        return self._process.pid

    def stop(self) -> None:
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()


def _read_line(stream: Any, timeout_s: float) -> str:
    """The child's first line, or "" if it closed or said nothing in time."""
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            return ""
    return str(stream.readline())


def _relay(stream: Any) -> None:
    for line in stream:
        sys.stderr.write(line)


# -- `spinal view` -----------------------------------------------------------------------------------


def cmd_view(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C, SIGTERM or --duration; 2 when it cannot start."""
    from spinal.tools.control_target import TargetError, target_address

    if args.niceness:
        os.nice(args.niceness)
    try:
        args.to = args.address
        address = target_address(args)
        if not 0.01 <= args.interval <= 10:
            raise ViewError(
                f"--interval {args.interval:g}: must be 0.01..10 s (the channel's subscribe range)"
            )
        if args.duration is not None and not args.duration >= 0:
            raise ViewError(f"--duration {args.duration:g}: must be 0 (until Ctrl-C) or more seconds")
        tables = config_tables(Path(args.config)) if args.config else None
        view = LiveView(address, parse_listen(args.listen), tables=tables, interval_s=args.interval)
        url = view.start()
    except (ViewError, TargetError, ValueError) as exc:
        print(f"spinal view: {exc}", file=sys.stderr)
        return 2
    names = "" if tables else " (give --config CONFIG to name the signals)"
    print(
        f"spinal view: live view of {address} on {url}{names}; "
        "in Foxglove: Open connection, Foxglove WebSocket"
    )
    sys.stdout.flush()
    stop = threading.Event()
    previous = None
    with contextlib.suppress(ValueError):  # not on the main thread: SIGTERM handling stays as it is
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stop.wait(args.duration or None)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    rows = ", ".join(f"{f.name} {f.rows} rows" for f in view.feeds.values()) or "no rig (no daemon answered)"
    print(f"spinal view: served {rows}, {view.bytes_logged} bytes of messages")
    return 0


def add_view_parser(subparsers: Any) -> None:
    """Register `spinal view` (tools/cli.py wires it in)."""
    from spinal.tools.control_target import DEFAULT_ADDRESS

    p = subparsers.add_parser(
        "view",
        help="live view of a running daemon in Foxglove (WebSocket on loopback)",
        description="Subscribe to every rig's telemetry and status on the daemon's control channel and serve "
        "them as a Foxglove WebSocket server: one channel per signal group of each rig, as in the MCAP "
        "recordings (docs/live-view.md). Needs no token; changes nothing.",
    )
    p.add_argument(
        "address",
        nargs="?",
        help="the daemon's control address, HOST:PORT or unix:PATH "
        f"(default: the config's, else {DEFAULT_ADDRESS})",
    )
    p.add_argument(
        "--config", metavar="CONFIG", help="the daemon's config: its address and its signals' names"
    )
    p.add_argument(
        "--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT", help="where Foxglove connects (loopback)"
    )
    p.add_argument(
        "--interval",
        type=float,
        default=DEFAULT_INTERVAL_S,
        metavar="S",
        help="seconds between rows of each rig",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after this many seconds")
    p.add_argument("--niceness", type=int, default=0, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_view)
