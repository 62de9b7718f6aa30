"""The control server's bounds, on the real server class over loopback: frame caps before and after
authentication, msgpack bombs, the connection cap with eviction, slow and idle clients, and a request
nobody answers. A small echo service stands in for the daemon's requests (they are tested against a
real daemon in test_control_channel.py); every outcome here is the server's own."""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import pytest
from conftest import wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

from spinal.firmware_host.control.bounded import DecodeLimits, DecodeRefused, bounded_unpackb
from spinal.firmware_host.control.protocol import (
    MAX_FRAME_BYTES,
    MAX_OPEN_FRAME_BYTES,
    REQUEST_LIMITS,
    ControlClient,
    ProtocolError,
    RequestFailed,
    read_frame,
)
from spinal.firmware_host.control.server import ControlServer, Request, ServerLimits

TOKEN = "t0ken"
READ_TIMEOUT_S = 60.0  # a bound on waiting for the server's answer, never a timing claim


def frame(body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + body


def packed(message: dict[str, Any]) -> bytes:
    return frame(msgpack.packb(message, use_bin_type=True))


@dataclass
class Served:
    server: ControlServer
    address: str
    requests: list[Request]
    unix: str | None = None
    udp: tuple[str, int] | None = None

    def connect(self) -> socket.socket:
        host, port = self.address.split(":")
        sock = socket.create_connection((host, int(port)), timeout=READ_TIMEOUT_S)
        return sock

    def connect_unix(self) -> socket.socket:
        assert self.unix is not None
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(READ_TIMEOUT_S)
        sock.connect(self.unix)
        return sock


RANKS = {"estop": 2, "disarm": 1}


@contextlib.contextmanager
def serve(
    limits: ServerLimits, clock: Callable[[], float] = time.monotonic, unix: Path | None = None
) -> Iterator[Served]:
    """The real server with an echo service ("hang" is never answered; "subscribe" streams nothing),
    on TCP, a UDP stop socket, and with `unix` a Unix socket."""
    listener = socket.create_server(("127.0.0.1", 0))
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    listeners = [listener]
    if unix is not None:
        unix_listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        unix_listener.bind(str(unix))
        unix_listener.listen(64)
        listeners.append(unix_listener)
    requests: list[Request] = []
    box: list[ControlServer] = []

    def on_request(request: Request) -> None:
        requests.append(request)
        op = request.message.get("op")
        if op == "subscribe":
            box[0].set_streaming(request.conn_id)
        if op != "hang":
            reply = {"id": request.message.get("id"), "ok": True, "echo": op}
            box[0].reply(request.conn_id, request.seq, reply)

    server = ControlServer(
        listeners,
        on_request,
        lambda m: m.get("token") == TOKEN,
        limits,
        lambda m: RANKS.get(m.get("op"), 0),  # type: ignore[arg-type]
        clock,
    )
    server.add_datagram(udp)
    box.append(server)
    thread = threading.Thread(target=server.serve, daemon=True)
    thread.start()
    try:
        yield Served(
            server,
            f"127.0.0.1:{listener.getsockname()[1]}",
            requests,
            str(unix) if unix is not None else None,
            udp.getsockname(),
        )
    finally:
        server.stop()
        thread.join(timeout=READ_TIMEOUT_S)
        for s in [*listeners, udp]:
            s.close()


@pytest.fixture
def served() -> Iterator[Served]:
    with serve(ServerLimits(max_connections=8)) as s:
        yield s


def refusal(sock: socket.socket) -> str:
    """The error frame the server sends before it hangs up, and proof that it hung up."""
    reply = read_frame(sock)
    assert reply["ok"] is False
    assert sock.recv(1) == b"", "the server closes the connection after refusing a frame"
    return str(reply["error"])


def test_a_large_frame_is_refused_on_its_header_before_authentication(served: Served) -> None:
    with served.connect() as s:
        bomb_header = struct.pack(">I", 4 * 1024 * 1024)  # 4 MiB announced: the 4.2 M empty maps
        s.sendall(bomb_header + b"\xdd\x00\x40\x00\x00" + b"\x80" * 1000)
        reason = refusal(s)
    expected = f"frame of {4 * 1024 * 1024} bytes refused: at most {MAX_OPEN_FRAME_BYTES} bytes"
    assert reason == expected + " before a request with the control token"
    assert served.requests == []


def test_after_a_valid_token_frames_may_be_larger_up_to_the_cap(served: Served) -> None:
    with served.connect() as s:
        s.sendall(packed({"op": "upload_begin", "id": 1, "token": "wrong"}))
        assert read_frame(s)["echo"] == "upload_begin"
        s.sendall(packed({"op": "upload_chunk", "id": 2, "data": b"x" * (MAX_OPEN_FRAME_BYTES + 1)}))
        assert "refused" in refusal(s), "a wrong token does not lift the cap"
    with served.connect() as s:
        s.sendall(packed({"op": "upload_begin", "id": 1, "token": TOKEN}))
        assert read_frame(s)["echo"] == "upload_begin"
        s.sendall(packed({"op": "upload_chunk", "id": 2, "data": b"x" * (MAX_FRAME_BYTES - 100)}))
        assert read_frame(s)["echo"] == "upload_chunk"
        s.sendall(struct.pack(">I", MAX_FRAME_BYTES + 1))
        assert refusal(s) == f"frame of {MAX_FRAME_BYTES + 1} bytes refused: at most {MAX_FRAME_BYTES} bytes"


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        (b"\xdc\x3f\xf0" + b"\x80" * 0x3FF0, "16368 exceeds max_array_len(16)"),
        (b"\x91" * 2000 + b"\xc0", "StackError"),
        (b"\x81\xa1a\x81\xa1b\x80", "more than 1 maps and arrays"),
        (b"\xda\x13\x88" + b"a" * 5000, "5000 exceeds max_str_len(4096)"),
        (b"\xc1", "FormatError"),
        (b"\x93\x01\x02\x03", "frame is not a msgpack map"),
    ],
    ids=["16k-empty-maps", "deep-nesting", "nested-maps", "huge-str", "reserved-byte", "not-a-map"],
)
def test_bombs_inside_the_cap_are_refused_and_the_server_carries_on(
    served: Served, body: bytes, reason: str
) -> None:
    with served.connect() as s:
        s.sendall(frame(body))
        assert reason in refusal(s)
    with ControlClient(served.address, timeout=READ_TIMEOUT_S) as c:
        assert c.call("status")["echo"] == "status"


def test_an_idle_connection_is_evicted_when_the_cap_is_reached(served: Served) -> None:
    idle = [served.connect() for _ in range(8)]
    wait_until(lambda: served.server.connection_count == 8, "all eight accepted")
    idle[0].sendall(packed({"op": "status", "id": 0}))
    assert read_frame(idle[0])["ok"]  # the oldest is no longer the longest idle
    with ControlClient(served.address, timeout=READ_TIMEOUT_S) as c:
        assert c.call("status")["ok"]
    assert idle[1].recv(1) == b"", "the longest-idle connection made room"
    idle[0].sendall(packed({"op": "status", "id": 1}))
    assert read_frame(idle[0])["ok"]
    assert served.server.evicted == 1
    for s in idle:
        s.close()


def test_when_every_connection_holds_the_token_a_newcomer_may_still_stop() -> None:
    """Token holders are never evicted; a newcomer then gets a slot of the stop reserve, where a stop is
    served and anything else (or nothing within the deadline) refused."""
    with serve(ServerLimits(max_connections=8, stop_frame_deadline_s=0.3)) as served:
        held = [served.connect() for _ in range(8)]
        for s in held:
            s.sendall(packed({"op": "arm", "id": 1, "token": TOKEN}))
            assert read_frame(s)["ok"]
        too_many = "too many connections (at most 8): only estop and disarm are served until one closes"
        with served.connect() as stopper:
            stopper.sendall(packed({"op": "estop", "id": 7}))
            assert read_frame(stopper) == {"id": 7, "ok": True, "echo": "estop"}
            assert stopper.recv(1) == b"", "a reserve slot serves one stop, then frees itself"
        with served.connect() as reader:
            reader.sendall(packed({"op": "status", "id": 8}))
            assert refusal(reader) == too_many
        with served.connect() as silent:
            assert refusal(silent) == too_many, "no frame within the reserve's deadline"
        assert [r.message["op"] for r in served.requests] == ["arm"] * 8 + ["estop"]
        assert served.server.counters()["reserve_stops"] == 1
        for s in held:
            s.close()


def test_a_slow_client_is_cut_off_at_the_frame_deadline() -> None:
    with serve(ServerLimits(frame_deadline_s=0.2)) as served:
        with served.connect() as s:
            s.sendall(packed({"op": "status", "id": 1})[:5])  # and then nothing more, as at 1 byte/s
            assert refusal(s) == "frame not complete within 0.2 s of its first byte"
        assert served.requests == []


def test_an_idle_connection_is_closed_after_the_idle_timeout() -> None:
    with serve(ServerLimits(idle_timeout_s=0.2)) as served, served.connect() as s:
        s.sendall(packed({"op": "status", "id": 1}))
        assert read_frame(s)["ok"]
        assert s.recv(1) == b""


def test_a_request_nobody_answers_times_out_and_the_connection_serves_on() -> None:
    with serve(ServerLimits(request_deadline_s=0.2)) as served, ControlClient(served.address) as c:
        with pytest.raises(RequestFailed, match=r"request timed out after 0.2 s"):
            c.call("hang")
        assert c.call("status")["echo"] == "status"


def test_one_request_at_a_time_per_connection(served: Served) -> None:
    """Pipelined requests are answered in order, each read only after the one before was answered."""
    with served.connect() as s:
        s.sendall(b"".join(packed({"op": "status", "id": i}) for i in range(5)))
        assert [read_frame(s)["id"] for _ in range(5)] == list(range(5))


def accepted(served: Served, n: int) -> None:
    """Wait until the server holds `n` connections, so requests sent next arrive in the order sent."""
    wait_until(lambda: served.server.connection_count == n, f"{n} connections accepted")


class Clock:
    """Time that moves only when the test says: the work budget refills on it, and on nothing else."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_all_connections_share_a_work_budget_and_stops_have_their_own() -> None:
    clock = Clock()
    with serve(ServerLimits(work_per_s=1.0, work_burst=1.0), clock) as served:
        socks = [served.connect() for _ in range(4)]
        accepted(served, 4)
        for i, s in enumerate(socks[:3]):
            s.sendall(packed({"op": "list", "id": i}))
        assert read_frame(socks[0])["id"] == 0, "the first one within the burst"
        wait_until(lambda: served.server.requests_queued == 2, "two queued")
        socks[3].sendall(packed({"op": "estop", "id": 3}))
        assert read_frame(socks[3])["id"] == 3, "the stop at once: the spent budget is not its budget"
        clock.now += 1.0
        assert read_frame(socks[1])["id"] == 1
        clock.now += 1.0
        assert read_frame(socks[2])["id"] == 2
        assert [r.message["id"] for r in served.requests] == [0, 3, 1, 2]
        for s in socks:
            s.close()


def test_a_chunk_costs_its_size() -> None:
    clock = Clock()
    with serve(ServerLimits(work_per_s=1.0, work_burst=1.0), clock) as served, served.connect() as s:
        s.sendall(packed({"op": "upload_begin", "id": 1, "token": TOKEN}))
        assert read_frame(s)["id"] == 1
        clock.now += 1.0
        s.sendall(packed({"op": "upload_chunk", "id": 2, "data": b"x" * (256 * 1024)}))
        assert read_frame(s)["id"] == 2, "within budget: served, and the budget overdrawn by its size"
        s.sendall(packed({"op": "status", "id": 3}))
        wait_until(lambda: served.server.requests_queued == 1, "the next one waits")
        clock.now += 8.0
        assert served.requests[-1].message["id"] == 2, "8 s refill: still paying for 8 units"
        clock.now += 1.5
        assert read_frame(s)["id"] == 3


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_never_escape_the_bounded_decoder(data: bytes) -> None:
    with contextlib.suppress(DecodeRefused):  # refusing is allowed; any other exception fails the test
        bounded_unpackb(data, REQUEST_LIMITS)


def test_the_container_count_stops_a_bomb_of_small_containers() -> None:
    bomb = b"\xdd" + (4_194_299).to_bytes(4, "big") + b"\x80" * 4_194_299  # the 4 MiB frame
    limits = DecodeLimits(max_bin_len=0, max_array_len=1 << 23, max_map_len=16, max_containers=1000)
    with pytest.raises(DecodeRefused, match="more than 1000 maps and arrays"):
        bounded_unpackb(bomb, limits)
    with pytest.raises(ProtocolError, match="exceeds max_array_len"):
        from spinal.firmware_host.control.protocol import decode_body

        decode_body(bomb)


# -- a stop is never refused ------------------------------------------------------------------------


def test_the_open_frame_cap_is_16_kib() -> None:
    """Pinned as a number, not read from the constant under test: raising the cap fails here."""
    with serve(ServerLimits()) as served, served.connect() as s:
        pad = 16384 - len(msgpack.packb({"op": "status", "id": 1, "data": b"x" * 300}, use_bin_type=True))
        body = msgpack.packb({"op": "status", "id": 1, "data": b"x" * (300 + pad)}, use_bin_type=True)
        assert len(body) == 16384
        s.sendall(frame(body))
        assert read_frame(s)["echo"] == "status", "a frame of exactly 16 KiB is read"
        s.sendall(struct.pack(">I", 16385))
        assert refusal(s) == (
            "frame of 16385 bytes refused: at most 16384 bytes before a request with the control token"
        )


def test_tokenless_connections_are_capped_below_the_total_and_evicted_oldest_first() -> None:
    limits = ServerLimits(max_connections=8, max_open_connections=4)
    with serve(limits) as served:
        subscribers = []
        for i in range(6):
            subscribers.append(served.connect())
            subscribers[-1].sendall(packed({"op": "subscribe", "id": 1, "interval_s": 10.0}))  # never read
            wait_until(lambda i=i: len(served.requests) == i + 1, "subscribed")
        assert served.server.counters()["tokenless"] == 4 and served.server.evicted == 2
        holders = []
        for _ in range(5):  # each tokenless until its request: the first makes room, the rest fit
            holders.append(served.connect())
            holders[-1].sendall(packed({"op": "arm", "id": 2, "token": TOKEN}))
            assert read_frame(holders[-1])["ok"]
        assert (served.server.counters()["connections"], served.server.evicted) == (8, 3)
        with ControlClient(served.address, timeout=READ_TIMEOUT_S) as c:
            assert c.call("status")["echo"] == "status", "a newcomer evicts a subscriber, never a holder"
        assert served.server.evicted == 4
        assert [closed_by_server(s) for s in subscribers] == [True] * 4 + [False] * 2, "oldest first"
        assert not any(closed_by_server(s) for s in holders)
        for s in subscribers + holders:
            s.close()


def closed_by_server(sock: socket.socket) -> bool:
    """Whether the server has closed `sock` (what it sent before is read and dropped)."""
    sock.settimeout(0.2)
    try:
        while sock.recv(4096):
            pass
    except TimeoutError:
        return False
    except ConnectionResetError:
        pass
    return True


def hostile_tokenless(served: Served, n: int) -> list[socket.socket]:
    """`n` tokenless connections of every kind, a quarter each: subscribers that never read, half-sent
    frames, connect-and-hold, and a request with a wrong token."""
    socks = []
    for i in range(n):
        s = served.connect()
        kind = i % 4
        if kind == 0:
            s.sendall(packed({"op": "subscribe", "id": i, "interval_s": 10.0}))
        elif kind == 1:
            s.sendall(packed({"op": "status", "id": i})[:7])
        elif kind == 3:
            s.sendall(packed({"op": "arm", "id": i, "token": "guess"}))
        socks.append(s)
    return socks


def test_64_hostile_tokenless_connections_never_keep_a_stop_or_a_token_holder_out(tmp_path: Path) -> None:
    with serve(ServerLimits(), unix=tmp_path / "s.sock") as served:
        hostile = hostile_tokenless(served, 64)
        wait_until(lambda: served.server.accepted >= 64, "all 64 accepted")
        for connect in (served.connect, served.connect_unix):
            with connect() as s:
                s.sendall(packed({"op": "estop", "id": 1}))
                assert read_frame(s) == {"id": 1, "ok": True, "echo": "estop"}
        with ControlClient(served.address, token=TOKEN, timeout=READ_TIMEOUT_S) as c:
            assert c.call("arm")["echo"] == "arm"
            assert c.call("status")["echo"] == "status"
        assert served.server.counters()["tokenless"] <= 16
        for s in hostile:
            s.close()


def test_32_idle_token_holders_and_32_connect_and_hold_never_keep_a_stop_out(tmp_path: Path) -> None:
    with serve(ServerLimits(stop_frame_deadline_s=30.0), unix=tmp_path / "s.sock") as served:
        holders = []
        for _ in range(32):
            holders.append(served.connect())
            holders[-1].sendall(packed({"op": "list", "id": 1, "token": TOKEN}))
            assert read_frame(holders[-1])["ok"]
        silent = [served.connect() for _ in range(32)]  # the stop reserve fills, and keeps turning over
        wait_until(lambda: served.server.accepted >= 64, "all 64 accepted")
        assert served.server.counters()["in_stop_reserve"] == 16
        for connect in (served.connect, served.connect_unix):
            with connect() as s:
                s.sendall(packed({"op": "estop", "id": 2}))
                assert read_frame(s) == {"id": 2, "ok": True, "echo": "estop"}
        with served.connect() as s:
            s.sendall(packed({"op": "disarm", "id": 3}))
            assert read_frame(s) == {"id": 3, "ok": True, "echo": "disarm"}
        assert served.server.counters()["reserve_stops"] == 3
        for s in holders + silent:
            s.close()


def datagram(sock: socket.socket, address: Any, message: Any, raw: bytes | None = None) -> dict[str, Any]:
    sock.sendto(raw if raw is not None else msgpack.packb(message, use_bin_type=True), address)
    data, _ = sock.recvfrom(4096)
    reply = msgpack.unpackb(data, raw=False)
    assert isinstance(reply, dict)
    return reply


def test_a_stop_needs_no_connection_a_datagram_will_do() -> None:
    with serve(ServerLimits()) as served, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(READ_TIMEOUT_S)
        assert datagram(s, served.udp, {"op": "estop", "id": 5}) == {"id": 5, "ok": True, "echo": "estop"}
        refused = datagram(s, served.udp, {"op": "arm", "id": 6, "token": TOKEN})
        assert refused["ok"] is False and refused["error"].startswith("only estop and disarm are served")
        assert datagram(s, served.udp, None, b"\xc1")["error"].startswith("frame is not a bounded msgpack")
        assert (
            datagram(s, served.udp, None, b"\x80" * 1025)["error"]
            == "datagram of more than 1024 bytes refused"
        )
        assert [r.message["op"] for r in served.requests] == ["estop"]
        assert served.server.counters()["datagram_stops"] == 1


def test_a_unix_datagram_stop_is_answered_to_a_bound_sender(tmp_path: Path) -> None:
    path = tmp_path / "stop"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as stop, serve(ServerLimits()) as served:
        stop.bind(str(path))
        served.server.add_datagram(stop)
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.bind(str(tmp_path / "me"))
            s.settimeout(READ_TIMEOUT_S)
            assert datagram(s, str(path), {"op": "estop", "id": 1})["echo"] == "estop"


# -- fair shares, and wrong tokens ----------------------------------------------------------------------


def test_token_holders_go_before_tokenless_and_the_least_recently_served_first() -> None:
    clock = Clock()
    limits = ServerLimits(work_per_s=1.0, work_burst=1.0, open_connection_work_burst=100.0)
    with serve(limits, clock) as served:
        a, b, t = served.connect(), served.connect(), served.connect()
        accepted(served, 3)
        a.sendall(packed({"op": "status", "id": 1}))
        assert read_frame(a)["id"] == 1
        a.sendall(packed({"op": "status", "id": 2}))
        wait_until(lambda: served.server.requests_queued == 1, "a waits")
        b.sendall(packed({"op": "status", "id": 3}))
        t.sendall(packed({"op": "arm", "id": 4, "token": TOKEN}))
        wait_until(lambda: served.server.requests_queued == 3, "all three wait")
        clock.now += 1.0
        assert read_frame(t)["id"] == 4, "the token holder first"
        clock.now += 1.0
        assert read_frame(b)["id"] == 3, "then the tokenless one served least recently (never)"
        clock.now += 1.0
        assert read_frame(a)["id"] == 2
        for s in (a, b, t):
            s.close()


def test_one_tokenless_connection_gets_its_share_and_no_more() -> None:
    clock = Clock()
    limits = ServerLimits(open_connection_work_per_s=1.0, open_connection_work_burst=1.0)
    with serve(limits, clock) as served:
        spammer, other = served.connect(), served.connect()
        accepted(served, 2)
        spammer.sendall(packed({"op": "status", "id": 1}))
        assert read_frame(spammer)["id"] == 1
        spammer.sendall(packed({"op": "status", "id": 2}))
        wait_until(lambda: served.server.requests_queued == 1, "the spammer waits for its share")
        other.sendall(packed({"op": "status", "id": 3}))
        assert read_frame(other)["id"] == 3, "and nobody waits behind it"
        clock.now += 1.0
        assert read_frame(spammer)["id"] == 2
        spammer.close()
        other.close()


def test_wrong_tokens_are_checked_at_the_guess_rate_and_stops_never_wait() -> None:
    clock = Clock()
    with serve(ServerLimits(token_checks_per_s=1.0, token_check_burst=2.0), clock) as served:
        socks = [served.connect() for _ in range(5)]
        accepted(served, 5)
        for i, s in enumerate(socks[:2]):
            s.sendall(packed({"op": "arm", "id": i, "token": f"guess-{i}"}))
            assert read_frame(s)["id"] == i, "within the burst"
        socks[2].sendall(packed({"op": "arm", "id": 2, "token": "guess-2"}))
        wait_until(lambda: served.server.token_checks_held == 1, "the third guess waits")
        socks[3].sendall(packed({"op": "arm", "id": 3, "token": TOKEN}))
        wait_until(lambda: served.server.token_checks_held == 2, "the right token waits its turn too")
        socks[4].sendall(packed({"op": "estop", "id": 4, "token": "guess-4"}))
        assert read_frame(socks[4])["id"] == 4, "a stop is no guess"
        clock.now += 1.0
        assert read_frame(socks[2])["id"] == 2
        assert served.server.wrong_tokens == 3
        clock.now += 1.0
        assert read_frame(socks[3])["id"] == 3
        assert served.server.wrong_tokens == 3, "the right token costs no guess"
        socks[3].sendall(packed({"op": "upload_chunk", "id": 5, "data": b"x" * (MAX_OPEN_FRAME_BYTES + 1)}))
        assert read_frame(socks[3])["id"] == 5, "and it authenticated the connection"
        for s in socks:
            s.close()
