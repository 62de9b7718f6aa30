"""The control channel's server, in the control process: one thread, one selector, every input bounded.

A stop is never refused, so the server keeps room for one whoever holds the other connections:
- `max_connections` ordinary slots, of which connections that never sent the right token may hold at
  most `max_open_connections`. At either cap a newcomer evicts the tokenless connection that has gone
  longest without a request (subscribers, half-sent frames and silent connections alike; never one
  whose request is being served, and never one that sent the token).
- When nothing can be evicted the newcomer gets one of `stop_reserve` slots where only a stop is
  served: it may send one frame within `stop_frame_deadline_s`; a stop is answered, anything else is
  refused (`too many connections ...`). A full reserve drops its oldest connection that holds no stop.
- Datagram sockets (`add_datagram`) take stops with no connection at all: one msgpack map a datagram.

A frame may be MAX_OPEN_FRAME_BYTES until its connection has sent a valid token and MAX_FRAME_BYTES
after; it must arrive whole within `frame_deadline_s` of its first byte, its request is answered
within `request_deadline_s`, and a connection idle for `idle_timeout_s` is closed (a subscription is
never idle, but a tokenless one is evictable). A connection has one request in hand at a time; until it
is answered nothing more is read from it, so a client cannot queue work or memory behind it.

Work is budgeted in three classes, each served least-recently-served connection first (fair queuing):
stops on a budget of their own (e-stops before disarms), requests from connections that sent the token
on the shared budget, and tokenless requests on the shared budget and a smaller one of their own, with a
per-connection share besides, so tokenless spam cannot take the others' turn. A request costs 1, plus 1
per 32 KiB it carries; an event costs 1. A token from a connection that has not authenticated is checked
only as the guess budget allows (`token_checks_per_s`), so wrong tokens cannot be tried quickly.
Hand-written on `selectors` because socketserver gives each connection a thread, which let idle and slow
clients pile up.
"""

from __future__ import annotations

import collections
import contextlib
import heapq
import itertools
import logging
import math
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from spinal.firmware_host.control.protocol import (
    MAX_DATAGRAM_BYTES,
    MAX_FRAME_BYTES,
    MAX_OPEN_FRAME_BYTES,
    ProtocolError,
    decode_body,
    encode_frame,
    encode_message,
    frame_length,
)

log = logging.getLogger(__name__)

_HEADER = 4
_RECV_BYTES = 64 * 1024
_HOUSEKEEPING_S = 0.1
_LINGER_S = 2.0  # after refusing, read and drop what the client still sends, so it gets our reason
_LINGER_BYTES = 256 * 1024  # ... but not more than this
_COST_BYTES = 32 * 1024
_MAX_DATAGRAMS_IN_HAND = 256
_WRONG_TOKEN_LOG_S = 10.0  # at most one log line about wrong tokens this often
_STOP, _AUTH, _OPEN = "stop", "auth", "open"


@dataclass(frozen=True)
class ServerLimits:
    """How much any one client, and all of them together, may hold of the control process."""

    max_connections: int = 32
    max_open_connections: int = 16  # of those, connections that have not sent the token
    stop_reserve: int = 16  # beyond them, slots where only a stop is served
    stop_frame_deadline_s: float = 2.0  # a reserve connection's one frame arrives within this
    frame_deadline_s: float = 10.0
    request_deadline_s: float = 30.0
    idle_timeout_s: float = 120.0
    send_deadline_s: float = 10.0
    max_stream_backlog_bytes: int = 256 * 1024
    work_per_s: float = 100.0  # ~5 % of a core for `list`s back to back; ~2.8 MiB/s of upload chunks
    work_burst: float = 32.0
    open_work_per_s: float = 50.0  # tokenless requests' share of the work above
    open_work_burst: float = 16.0
    open_connection_work_per_s: float = 10.0  # ... and one tokenless connection's share of that
    open_connection_work_burst: float = 5.0
    stop_work_per_s: float = 500.0  # stops: a budget of their own
    stop_work_burst: float = 100.0
    token_checks_per_s: float = 1.0  # wrong tokens tried, all connections together
    token_check_burst: float = 5.0
    max_datagrams_per_wake: int = 64


DEFAULT_LIMITS = ServerLimits()


@dataclass(frozen=True)
class Request:
    """One decoded request and where its reply goes."""

    conn_id: int
    seq: int
    message: dict[str, Any]


class _Bucket:
    """A token bucket: `rate` a second, up to `burst`; spending may overdraw it."""

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst, self.level, self.at = rate, burst, burst, now

    def now(self, t: float) -> float:
        self.level = min(self.burst, self.level + max(0.0, t - self.at) * self.rate)
        self.at = t
        return self.level

    def wait_s(self, t: float, above: float) -> float:
        """Seconds until the level is above `above`."""
        short = above - self.now(t)
        return 0.0 if short < 0 else short / self.rate + 1e-4 if self.rate > 0 else math.inf


@dataclass(eq=False)
class _Conn:
    id: int
    sock: socket.socket | None
    last_active: float
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    frame_started: float = 0.0
    authenticated: bool = False
    reserve: bool = False  # in the stop reserve: one frame, a stop or nothing
    address: Any = None  # a datagram's sender (sock is then the datagram socket)
    pending: int | None = None  # seq of the request in hand
    pending_id: Any = None  # and the id its client gave it
    pending_rank: int = 0  # how urgent the request in hand is (a stop: above 0)
    dispatched: bool = False  # the request in hand has been handed on (no longer evictable)
    deadline: float = 0.0  # when the request in hand times out
    served_at: float = -math.inf  # when a request of it was last handed on (fair queuing)
    bucket: _Bucket | None = None  # a tokenless connection's own share
    seq: int = 0
    streaming: bool = False
    closing: bool = False
    close_at: float = 0.0
    lingered: int = 0
    shut_wr: bool = False
    send_progress: float = 0.0
    events: int = 0


class ControlServer:
    """Serves frames on listening sockets; `on_request` gets each request, `reply` answers it (any thread).

    `authenticates(message)` says whether a message carries the right token; `urgent(message)` ranks a
    stop above 0 (higher first) and anything else 0."""

    def __init__(
        self,
        listeners: list[socket.socket],
        on_request: Callable[[Request], None],
        authenticates: Callable[[dict[str, Any]], bool],
        limits: ServerLimits = DEFAULT_LIMITS,
        urgent: Callable[[dict[str, Any]], int] = lambda message: 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._clock = clock  # seconds; tests may drive it
        self.limits = limits
        self._on_request = on_request
        self._authenticates = authenticates
        self._urgent = urgent
        now = clock()
        self._work = _Bucket(limits.work_per_s, limits.work_burst, now)
        self._open_work = _Bucket(limits.open_work_per_s, limits.open_work_burst, now)
        self._stop_work = _Bucket(limits.stop_work_per_s, limits.stop_work_burst, now)
        self._guesses = _Bucket(limits.token_checks_per_s, limits.token_check_burst, now)
        self._queued: dict[str, dict[int, tuple[float, Request]]] = {_STOP: {}, _AUTH: {}, _OPEN: {}}
        self._checks: collections.deque[tuple[float, Request]] = collections.deque()
        self._sel = selectors.DefaultSelector()
        self._listeners = listeners
        for s in listeners:
            s.setblocking(False)
            self._sel.register(s, selectors.EVENT_READ, ("accept", s))
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        self._outbox: collections.deque[tuple[int, int, dict[str, Any]]] = collections.deque()
        self._conns: dict[int, _Conn] = {}
        self._datagrams: dict[int, _Conn] = {}
        self._ids = itertools.count(1)
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._timer_ids = itertools.count()
        self._stopping = threading.Event()
        self._wrong_logged = (-math.inf, 0)
        self.accepted = 0
        self.evicted = 0
        self.turned_away = 0
        self.frames_refused = 0
        self.requests_queued = 0
        self.reserve_admitted = 0
        self.reserve_stops = 0
        self.wrong_tokens = 0
        self.token_checks_held = 0
        self.datagram_stops = 0
        self.datagrams_refused = 0

    # -- the API other code calls ---------------------------------------------------------------

    def add_reader(self, fileobj: Any, callback: Callable[[], None]) -> None:
        """Call `callback` on this thread whenever `fileobj` is readable (the daemon link)."""
        self._sel.register(fileobj, selectors.EVENT_READ, ("reader", callback))

    def add_datagram(self, sock: socket.socket) -> None:
        """Serve stops that arrive as datagrams on `sock` (UDP or a Unix datagram socket)."""
        sock.setblocking(False)
        self._sel.register(sock, selectors.EVENT_READ, ("datagram", sock))

    def reply(self, conn_id: int, seq: int, frame: dict[str, Any]) -> None:
        """Answer request `seq` of a connection; safe from any thread, dropped if it timed out or closed."""
        self._outbox.append((conn_id, seq, frame))
        self._wake()

    def push(self, conn_id: int, frame: dict[str, Any]) -> bool:
        """Send an unsolicited frame (a stream's event) from this thread, if the work budget allows; False
        if the connection is gone."""
        c = self._conns.get(conn_id)
        if c is None or c.closing:
            return False
        now = self._clock()
        if len(c.outbuf) > self.limits.max_stream_backlog_bytes or not self._affordable(c, _class(c), now):
            return True  # a slow reader, or a busy channel, misses events instead of costing more
        self._spend(c, _class(c), 1.0, now)
        self._queue(c, frame)
        return True

    def set_streaming(self, conn_id: int) -> None:
        """A subscribed connection: events flow out, so it is not idle."""
        c = self._conns.get(conn_id)
        if c is not None:
            c.streaming = True

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> None:
        """Run `fn` on this thread after `delay_s`."""
        heapq.heappush(self._timers, (self._clock() + delay_s, next(self._timer_ids), fn))

    def is_open(self, conn_id: int) -> bool:
        c = self._conns.get(conn_id)
        return c is not None and not c.closing

    @property
    def connection_count(self) -> int:
        return len(self._conns)

    def counters(self) -> dict[str, int]:
        """What the server has held and refused so far (status shows it)."""
        conns = list(self._conns.values())
        return {
            "connections": sum(1 for c in conns if not c.reserve),
            "tokenless": sum(1 for c in conns if not c.reserve and not c.authenticated),
            "in_stop_reserve": sum(1 for c in conns if c.reserve),
            "accepted": self.accepted,
            "evicted": self.evicted,
            "turned_away": self.turned_away,
            "frames_refused": self.frames_refused,
            "reserve_admitted": self.reserve_admitted,
            "reserve_stops": self.reserve_stops,
            "datagram_stops": self.datagram_stops,
            "datagrams_refused": self.datagrams_refused,
            "wrong_tokens": self.wrong_tokens,
            "token_checks_held": self.token_checks_held,
        }

    def stop(self) -> None:
        """End `serve` (safe from any thread)."""
        self._stopping.set()
        self._wake()

    def serve(self) -> None:
        """Run until `stop`; closes every connection on the way out."""
        try:
            while not self._stopping.is_set():
                self._step()
        finally:
            for c in list(self._conns.values()):
                self._close(c)
            self._sel.close()
            self._wake_r.close()
            self._wake_w.close()

    # -- the loop -------------------------------------------------------------------------------

    def _wake(self) -> None:
        with contextlib.suppress(OSError):  # BlockingIOError: already woken (buffer full)
            self._wake_w.send(b"\0")

    def _step(self) -> None:
        now = self._clock()
        timeout = _HOUSEKEEPING_S
        if self._timers:
            timeout = max(0.0, min(timeout, self._timers[0][0] - now))
        timeout = min(timeout, self._next_release_s(now))
        for key, mask in self._sel.select(timeout):
            kind, obj = key.data
            if kind == "accept":
                self._accept(obj)
            elif kind == "datagram":
                self._read_datagrams(obj)
            elif kind == "wake":
                self._drain_wake()
            elif kind == "reader":
                obj()
            else:
                c = obj
                if mask & selectors.EVENT_READ and c.id in self._conns:
                    self._read(c)
                if mask & selectors.EVENT_WRITE and c.id in self._conns:
                    self._write(c)
        self._deliver()
        self._release()
        self._run_timers()
        self._housekeeping()

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def _run_timers(self) -> None:
        now = self._clock()
        while self._timers and self._timers[0][0] <= now:
            _, _, fn = heapq.heappop(self._timers)
            try:
                fn()
            except Exception:  # a bad timer must not stop the server
                log.exception("control timer failed")

    # -- connections ----------------------------------------------------------------------------

    def _accept(self, listener: socket.socket) -> None:
        for _ in range(64):
            try:
                sock, _addr = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. EMFILE: leave it in the backlog, try again later
                log.warning("control channel cannot accept: %s", exc)
                return
            sock.setblocking(False)
            if sock.family != socket.AF_UNIX:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            now = self._clock()
            c = _Conn(next(self._ids), sock, last_active=now)
            if not self._room_for_one():
                if not self._room_in_reserve():
                    self.turned_away += 1
                    self._turn_away(sock)
                    continue
                c.reserve = True
                c.close_at = now + self.limits.stop_frame_deadline_s
                self.reserve_admitted += 1
            else:
                lim = self.limits
                c.bucket = _Bucket(lim.open_connection_work_per_s, lim.open_connection_work_burst, now)
            self._conns[c.id] = c
            self.accepted += 1
            self._interest(c)
            self._read(c)  # a stop sent right after connecting is often here already

    def _room_for_one(self) -> bool:
        """Make room for a tokenless newcomer among the ordinary connections, evicting if needed."""
        lim = self.limits
        ordinary = [c for c in self._conns.values() if not c.reserve]
        tokenless = [c for c in ordinary if not c.authenticated]
        if len(ordinary) < lim.max_connections and len(tokenless) < lim.max_open_connections:
            return True
        victims = [c for c in ordinary if c.closing or _evictable(c)]
        if not victims:
            return False
        self.evicted += 1
        self._close(min(victims, key=lambda c: (not c.closing, c.last_active)))  # the refused first
        return True

    def _room_in_reserve(self) -> bool:
        """Room in the stop reserve, dropping its oldest connection that holds no stop if it is full."""
        reserve = [c for c in self._conns.values() if c.reserve]
        if len(reserve) < self.limits.stop_reserve:
            return True
        victims = [c for c in reserve if c.pending is None]
        if not victims:
            return False
        self._close(min(victims, key=lambda c: (not c.closing, c.last_active)))  # the answered first
        return True

    def _turn_away(self, sock: socket.socket) -> None:
        error = {"id": None, "ok": False, "error": self._too_many()}
        with contextlib.suppress(OSError):
            sock.send(encode_frame(error))
        sock.close()

    def _too_many(self) -> str:
        return (
            f"too many connections (at most {self.limits.max_connections}): only estop and disarm are "
            "served until one closes"
        )

    def _interest(self, c: _Conn) -> None:
        assert c.sock is not None
        events = 0
        if c.pending is None or c.closing:
            events |= selectors.EVENT_READ
        if c.outbuf:
            events |= selectors.EVENT_WRITE
        if events == c.events:
            return
        if c.events == 0:
            self._sel.register(c.sock, events, ("conn", c))
        elif events == 0:
            self._sel.unregister(c.sock)
        else:
            self._sel.modify(c.sock, events, ("conn", c))
        c.events = events

    def _close(self, c: _Conn) -> None:
        if self._conns.pop(c.id, None) is None:
            return
        for queued in self._queued.values():
            queued.pop(c.id, None)
        if c.events and c.sock is not None:
            self._sel.unregister(c.sock)
            c.events = 0
        if c.sock is not None:
            c.sock.close()

    def _refuse(self, c: _Conn, reason: str) -> None:
        """Tell the client why, then hang up once that is sent."""
        self.frames_refused += 1
        c.inbuf.clear()
        c.pending = None
        c.closing = True
        c.close_at = self._clock() + _LINGER_S
        self._queue(c, {"id": None, "ok": False, "error": reason})

    # -- bytes in -------------------------------------------------------------------------------

    def _read(self, c: _Conn) -> None:
        assert c.sock is not None
        try:
            data = c.sock.recv(_RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close(c)
            return
        if not data:
            self._close(c)
            return
        if c.closing:
            c.lingered += len(data)  # refused: what still arrives is dropped, for a while
            if c.lingered > _LINGER_BYTES:
                self._close(c)
            return
        if not c.inbuf:
            c.frame_started = self._clock()
        c.inbuf += data
        self._parse(c)

    def _parse(self, c: _Conn) -> None:
        while c.pending is None and not c.closing and len(c.inbuf) >= _HEADER:
            length = frame_length(bytes(c.inbuf[:_HEADER]))
            cap = MAX_FRAME_BYTES if c.authenticated else MAX_OPEN_FRAME_BYTES
            if length > cap:
                before = "" if c.authenticated else " before a request with the control token"
                self._refuse(c, f"frame of {length} bytes refused: at most {cap} bytes{before}")
                return
            if len(c.inbuf) < _HEADER + length:
                return
            body = bytes(c.inbuf[_HEADER : _HEADER + length])
            del c.inbuf[: _HEADER + length]
            now = self._clock()
            c.frame_started = now
            c.last_active = now
            try:
                message = decode_body(body)
            except ProtocolError as exc:
                self._refuse(c, str(exc))
                return
            self._admit(c, message, 1.0 + length / _COST_BYTES, now)

    def _admit(self, c: _Conn, message: dict[str, Any], cost: float, now: float) -> None:
        """A decoded request: a stop is queued first; a token is checked as the guess budget allows."""
        rank = self._urgent(message)
        if c.reserve and rank <= 0:
            self._refuse(c, self._too_many())
            return
        c.seq += 1
        c.pending = c.seq
        c.pending_id = message.get("id")
        c.pending_rank = rank
        c.dispatched = False
        c.deadline = now + self.limits.request_deadline_s
        self._interest(c)
        request = Request(c.id, c.seq, message)
        check = rank <= 0 and not c.authenticated and "token" in message
        if check:
            self._checks.append((cost, request))  # checked in turn, as the guess budget allows
        else:
            self._enqueue(_STOP if rank > 0 else _class(c), c, cost, request)
        self._release()
        if c.pending == request.seq and not c.dispatched and c.id in self._conns:
            self.requests_queued += 1
            if check and any(r is request for _, r in self._checks):
                self.token_checks_held += 1

    def _check(self, c: _Conn, message: dict[str, Any], now: float) -> None:
        """One token check: the right token lifts the connection's caps; a wrong one costs a guess."""
        if self._authenticates(message):
            c.authenticated = True
            c.bucket = None
            return
        self._guesses.now(now)
        self._guesses.level -= 1.0
        self.wrong_tokens += 1
        at, count = self._wrong_logged
        if now - at >= _WRONG_TOKEN_LOG_S:
            log.warning(
                "wrong control token (%d so far, %d since the last report); tokens are checked at most "
                "%g a second",
                self.wrong_tokens,
                self.wrong_tokens - count,
                self.limits.token_checks_per_s,
            )
            self._wrong_logged = (now, self.wrong_tokens)

    def _read_datagrams(self, sock: socket.socket) -> None:
        """Stops that need no connection: each datagram one msgpack map; a reply goes to its sender."""
        for _ in range(self.limits.max_datagrams_per_wake):
            try:
                data, address = sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.datagrams_refused += 1
                continue
            reason = None
            message: dict[str, Any] = {}
            if len(data) > MAX_DATAGRAM_BYTES:
                reason = f"datagram of more than {MAX_DATAGRAM_BYTES} bytes refused"
            else:
                try:
                    message = decode_body(data)
                except ProtocolError as exc:
                    reason = str(exc)
            if reason is None and self._urgent(message) <= 0:
                reason = f"only estop and disarm are served on the stop socket, not {message.get('op')!r}"
            if reason is None and len(self._datagrams) >= _MAX_DATAGRAMS_IN_HAND:
                reason = "too many stops in hand: send again"
            if reason is not None:
                self.datagrams_refused += 1
                self._send_datagram(sock, address, {"id": None, "ok": False, "error": reason})
                continue
            now = self._clock()
            c = _Conn(next(self._ids), None, last_active=now, address=address)
            c.sock = sock
            self._datagrams[c.id] = c
            self.datagram_stops += 1
            c.seq += 1
            c.pending = c.seq
            c.pending_id = message.get("id")
            c.pending_rank = self._urgent(message)
            c.deadline = now + self.limits.request_deadline_s
            self._enqueue(_STOP, c, 1.0, Request(c.id, c.seq, message))
        self._release()

    @staticmethod
    def _send_datagram(sock: socket.socket, address: Any, frame: dict[str, Any]) -> None:
        if not address:
            return  # an unbound Unix datagram sender: nowhere to answer
        try:
            data = encode_message(frame, MAX_DATAGRAM_BYTES)
        except ProtocolError as exc:  # a reply too big for a datagram: say so instead (as `_queue` does)
            refusal = {"id": None, "ok": False, "error": f"reply refused: {exc}"}
            data = encode_message(refusal, MAX_DATAGRAM_BYTES)
        with contextlib.suppress(OSError, ValueError):
            sock.sendto(data, address)

    # -- the work budget ------------------------------------------------------------------------

    def _shared(self, cls: str) -> list[_Bucket]:
        if cls == _STOP:
            return [self._stop_work]
        return [self._work] if cls == _AUTH else [self._work, self._open_work]

    def _buckets(self, c: _Conn, cls: str) -> list[_Bucket]:
        own = [c.bucket] if cls == _OPEN and c.bucket is not None else []
        return self._shared(cls) + own

    def _affordable(self, c: _Conn, cls: str, now: float) -> bool:
        return all(b.now(now) > 0 for b in self._buckets(c, cls))

    def _spend(self, c: _Conn, cls: str, cost: float, now: float) -> None:
        for b in self._buckets(c, cls):
            b.now(now)
            b.level -= cost

    def _enqueue(self, cls: str, c: _Conn, cost: float, request: Request) -> None:
        self._queued[cls][c.id] = (cost, request)

    def _holder(self, conn_id: int) -> _Conn | None:
        return self._conns.get(conn_id) or self._datagrams.get(conn_id)

    def _release(self) -> None:
        """Hand queued requests on: token checks as guesses allow, then stops (e-stops first), requests
        with the token, tokenless ones; in each class the least recently served connection first."""
        now = self._clock()
        while self._checks and self._guesses.now(now) >= 1.0:
            cost, request = self._checks.popleft()
            c = self._conns.get(request.conn_id)
            if c is None or c.pending != request.seq or not self._alive(c):
                continue  # gone, or already told it timed out: no guess was tried
            self._check(c, request.message, now)
            self._enqueue(_class(c), c, cost, request)
        for cls in (_STOP, _AUTH, _OPEN):
            queued = self._queued[cls]
            if not queued:
                continue
            shared = self._shared(cls)
            order = []
            for conn_id, (cost, request) in list(queued.items()):
                c = self._holder(conn_id)
                if c is None or c.pending != request.seq or not self._alive(c):
                    queued.pop(conn_id, None)  # gone, or already told it timed out
                    continue
                order.append((-c.pending_rank, c.served_at, conn_id, c, cost, request))
            order.sort(key=lambda e: e[:3])
            for _, _, conn_id, c, cost, request in order:
                if not all(b.now(now) > 0 for b in shared):
                    break
                if c.bucket is not None and cls == _OPEN and c.bucket.now(now) <= 0:
                    continue  # this connection has had its share for now
                queued.pop(conn_id, None)
                self._spend(c, cls, cost, now)
                c.served_at = now
                c.dispatched = True
                if c.reserve:
                    self.reserve_stops += 1
                self._on_request(request)

    def _alive(self, c: _Conn) -> bool:
        """Whether a connection with a request waiting is still there (nothing is read while one waits,
        so a client that gave up is only seen here); a datagram's sender always is."""
        if c.address is not None or c.sock is None:
            return True
        try:
            if c.sock.recv(1, socket.MSG_PEEK) != b"":
                return True
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            pass
        self._close(c)
        return False

    def _next_release_s(self, now: float) -> float:
        """How long the select may sleep before a queued request can be handed on."""
        waits = [math.inf]
        if self._checks:
            waits.append(self._guesses.wait_s(now, 1.0 - 1e-9))
        for cls, queued in self._queued.items():
            for conn_id in queued:
                c = self._holder(conn_id)
                if c is not None:
                    waits.append(max(b.wait_s(now, 0.0) for b in self._buckets(c, cls)))
        return max(0.0, min(waits))

    # -- bytes out ------------------------------------------------------------------------------

    def _queue(self, c: _Conn, frame: dict[str, Any]) -> None:
        try:
            data = encode_frame(frame)
        except ProtocolError as exc:  # a reply too big to send: say so instead
            data = encode_frame({"id": frame.get("id"), "ok": False, "error": f"reply refused: {exc}"})
        if not c.outbuf:
            c.send_progress = self._clock()
        c.outbuf += data
        self._write(c)

    def _write(self, c: _Conn) -> None:
        assert c.sock is not None
        if c.outbuf:
            try:
                sent = c.sock.send(c.outbuf)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError:
                self._close(c)
                return
            if sent:
                del c.outbuf[:sent]
                c.send_progress = self._clock()
        if c.closing and not c.outbuf and not c.shut_wr:
            c.shut_wr = True
            with contextlib.suppress(OSError):
                c.sock.shutdown(socket.SHUT_WR)  # the reason is out: the client sees it, then our end
        self._interest(c)

    def _deliver(self) -> None:
        while self._outbox:
            conn_id, seq, frame = self._outbox.popleft()
            d = self._datagrams.pop(conn_id, None)
            if d is not None:
                assert d.sock is not None
                self._send_datagram(d.sock, d.address, frame)
                continue
            c = self._conns.get(conn_id)
            if c is None or c.pending != seq:
                continue  # the client left, or its request already timed out
            c.pending = None
            c.dispatched = False
            c.last_active = self._clock()
            if c.reserve:  # a stop from the reserve: answered, then the slot is free again
                c.closing = True
                c.close_at = self._clock() + _LINGER_S
            self._queue(c, frame)
            if c.id in self._conns:
                if c.inbuf:
                    c.frame_started = self._clock()
                self._parse(c)

    def _housekeeping(self) -> None:
        now = self._clock()
        lim = self.limits
        for d in [d for d in self._datagrams.values() if now > d.deadline]:
            del self._datagrams[d.id]
        for c in list(self._conns.values()):
            if c.outbuf and now - c.send_progress > lim.send_deadline_s:
                self._close(c)  # the client stopped reading
            elif c.closing:
                if now > c.close_at:
                    self._close(c)
            elif c.pending is not None:
                if now > c.deadline:
                    c.pending = None
                    c.dispatched = False
                    reason = f"request timed out after {lim.request_deadline_s:g} s"
                    self._queue(c, {"id": c.pending_id, "ok": False, "error": reason})
                    if c.id in self._conns:
                        self._parse(c)
            elif c.reserve and now > c.close_at:
                self._refuse(c, self._too_many())
            elif c.inbuf and now - c.frame_started > lim.frame_deadline_s:
                self._refuse(c, f"frame not complete within {lim.frame_deadline_s:g} s of its first byte")
            elif not c.inbuf and not c.streaming and now - c.last_active > lim.idle_timeout_s:
                self._close(c)


def _class(c: _Conn) -> str:
    return _AUTH if c.authenticated else _OPEN


def _evictable(c: _Conn) -> bool:
    """A tokenless connection may make room unless its request is being served or is a stop."""
    if c.authenticated:
        return False
    return c.pending is None or (not c.dispatched and c.pending_rank <= 0)
