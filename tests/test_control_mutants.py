"""The control channel's wire, to the byte and the word: the token file, frame encoding and its caps at
their edges, the bounded decoder's every limit, the daemon link's framing, addresses, the stop datagram,
and the client's handling of replies. These are the mutants of firmware_host/control/ the rest of the
suite let through (`make mutation MODULES="control_wire control_server control_service"`)."""

from __future__ import annotations

import math
import socket
import struct
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import msgpack
import pytest

from spinal.firmware_host.control.bounded import DecodeLimits, DecodeRefused, bounded_unpackb
from spinal.firmware_host.control.link import LINK_MAX_BYTES, Link, LinkClosed
from spinal.firmware_host.control.protocol import (
    DEFAULT_PORT,
    MAX_DATAGRAM_BYTES,
    MAX_FRAME_BYTES,
    REPLY_LIMITS,
    REQUEST_LIMITS,
    Address,
    ControlClient,
    ProtocolError,
    RequestFailed,
    ServerRefused,
    decode_body,
    encode_frame,
    encode_message,
    frame_length,
    read_frame,
    read_token,
    send_stop_datagram,
    stop_datagram_target,
)
from spinal.firmware_host.control.server import ControlServer, ServerLimits

TOKEN_ = "t0ken"  # test_control_server's token

# --- the token file ------------------------------------------------------------------------------


def test_the_token_is_the_first_line_trimmed(tmp_path: Path) -> None:
    f = tmp_path / "token"
    f.write_text("  s3cret \t\nsecond line\n")
    assert read_token(f) == "s3cret"
    f.write_text("only")
    assert read_token(f) == "only"


@pytest.mark.parametrize("text", ["", "\n", "   \nnext"])
def test_a_token_file_without_a_token_is_refused(tmp_path: Path, text: str) -> None:
    f = tmp_path / "token"
    f.write_text(text)
    with pytest.raises(ValueError) as err:
        read_token(f)
    assert str(err.value) == f"token file {f} has no token on its first line"


def test_a_token_directory_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError) as err:
        read_token(tmp_path)
    assert str(err.value) == (
        f"token file {tmp_path} is a directory; it must be a file whose first line is the token"
    )


# --- frames --------------------------------------------------------------------------------------


def test_a_message_is_msgpack_with_bin_type_up_to_its_limit() -> None:
    msg = {"op": "x", "data": b"\x00\x01"}
    body = encode_message(msg, 100)
    assert type(body) is bytes and body == msgpack.packb(msg, use_bin_type=True)
    assert encode_message(msg, len(body)) == body, "exactly at the limit is allowed"
    with pytest.raises(ProtocolError) as err:
        encode_message(msg, len(body) - 1)
    assert str(err.value) == f"frame of {len(body)} bytes exceeds {len(body) - 1}"


def test_a_frame_is_a_big_endian_length_then_the_body() -> None:
    msg = {"op": "status", "id": 1}
    body = msgpack.packb(msg, use_bin_type=True)
    assert encode_frame(msg) == struct.pack(">I", len(body)) + body
    with pytest.raises(ProtocolError, match="exceeds 3"):
        encode_frame(msg, 3)
    big = {"data": b"x" * (MAX_FRAME_BYTES - 16)}
    assert len(encode_frame(big)) <= MAX_FRAME_BYTES + 4
    with pytest.raises(ProtocolError):
        encode_frame({"data": b"x" * MAX_FRAME_BYTES})
    assert frame_length(b"\x01\x02\x03\x04") == 0x01020304
    assert type(frame_length(b"\x00\x00\x00\x05")) is int


def test_a_body_must_be_a_bounded_map() -> None:
    assert decode_body(msgpack.packb({"a": "b"})) == {"a": "b"}
    with pytest.raises(ProtocolError) as err:
        decode_body(msgpack.packb([1, 2]))
    assert str(err.value) == "frame is not a msgpack map"
    with pytest.raises(ProtocolError) as err:
        decode_body(msgpack.packb({"a": {"b": 1}}))  # a request holds one container
    assert str(err.value) == "frame is not a bounded msgpack map: more than 1 maps and arrays"
    assert err.value.__cause__ is None
    # The default limits are the request's; replies may nest.
    assert decode_body(msgpack.packb({"a": {"b": 1}}), REPLY_LIMITS) == {"a": {"b": 1}}


def pair() -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair()
    a.settimeout(10.0)
    b.settimeout(10.0)
    return a, b


def test_read_frame_reads_across_short_sends_and_refuses_an_oversize_header() -> None:
    a, b = pair()
    with a, b:
        data = encode_frame({"id": 3, "ok": True, "nest": {"x": [1, 2]}})
        sender = threading.Thread(target=lambda: [b.sendall(data[i : i + 3]) for i in range(0, len(data), 3)])
        sender.start()
        assert read_frame(a) == {"id": 3, "ok": True, "nest": {"x": [1, 2]}}
        sender.join()
        b.sendall(struct.pack(">I", MAX_FRAME_BYTES + 1))
        with pytest.raises(ProtocolError) as err:
            read_frame(a)
        assert str(err.value) == f"announced frame of {MAX_FRAME_BYTES + 1} bytes exceeds {MAX_FRAME_BYTES}"


def test_read_frame_at_the_cap_is_read() -> None:
    a, b = pair()
    with a, b:
        empty = len(msgpack.packb({"data": b""}, use_bin_type=True))
        n = MAX_FRAME_BYTES - empty - 3  # a bin of 64 KiB or more has a 3-byte longer header
        body = msgpack.packb({"data": b"y" * n}, use_bin_type=True)
        assert len(body) == MAX_FRAME_BYTES
        sender = threading.Thread(target=b.sendall, args=(struct.pack(">I", len(body)) + body,))
        sender.start()
        assert read_frame(a) == {"data": b"y" * n}
        sender.join()


def test_a_closed_connection_says_whether_it_was_mid_frame() -> None:
    a, b = pair()
    with a:
        b.sendall(b"\x00\x00")
        b.close()
        with pytest.raises(ProtocolError) as err:
            read_frame(a)
        assert str(err.value) == "connection closed mid-frame"
    a, b = pair()
    with a:
        b.close()
        with pytest.raises(ProtocolError) as err:
            read_frame(a)
        assert str(err.value) == "connection closed"


# --- the bounded decoder -------------------------------------------------------------------------


def test_the_decoder_counts_every_map_and_array_up_to_its_limit() -> None:
    limits = DecodeLimits(max_bin_len=10, max_containers=3)
    assert bounded_unpackb(msgpack.packb({"a": [1], "b": {}}), limits) == {"a": [1], "b": {}}
    with pytest.raises(DecodeRefused) as err:
        bounded_unpackb(msgpack.packb({"a": [1], "b": {}, "c": []}), limits)
    assert str(err.value) == "more than 3 maps and arrays"
    assert err.value.__cause__ is None


@pytest.mark.parametrize(
    ("value", "limits", "ok"),
    [
        (b"x" * 10, DecodeLimits(max_bin_len=10), True),
        (b"x" * 11, DecodeLimits(max_bin_len=10), False),
        ("s" * 8, DecodeLimits(max_bin_len=0, max_str_len=8), True),
        ("s" * 9, DecodeLimits(max_bin_len=0, max_str_len=8), False),
        (list(range(4)), DecodeLimits(max_bin_len=0, max_array_len=4), True),
        (list(range(5)), DecodeLimits(max_bin_len=0, max_array_len=4), False),
        ({str(i): i for i in range(3)}, DecodeLimits(max_bin_len=0, max_map_len=3), True),
        ({str(i): i for i in range(4)}, DecodeLimits(max_bin_len=0, max_map_len=3), False),
    ],
)
def test_each_length_limit_holds_at_its_edge(value: Any, limits: DecodeLimits, ok: bool) -> None:
    data = msgpack.packb(value, use_bin_type=True)
    if ok:
        assert bounded_unpackb(data, limits) == value
    else:
        with pytest.raises(DecodeRefused, match="ValueError"):
            bounded_unpackb(data, limits)


def test_the_decoders_defaults_and_what_it_refuses_outright() -> None:
    d = DecodeLimits(max_bin_len=5)
    assert (d.max_str_len, d.max_array_len, d.max_map_len, d.max_containers) == (4096, 16, 16, 8)
    limits = DecodeLimits(max_bin_len=100, max_containers=100)
    assert bounded_unpackb(msgpack.packb({"k": "v"}), limits) == {"k": "v"}, "strings as str, not bytes"
    with pytest.raises(DecodeRefused):
        bounded_unpackb(msgpack.packb({1: "int key"}), limits)
    with pytest.raises(DecodeRefused):
        bounded_unpackb(msgpack.packb(msgpack.ExtType(1, b"a")), limits)
    with pytest.raises(DecodeRefused) as err:
        bounded_unpackb(b"\xc1", limits)
    assert str(err.value).startswith(("FormatError: ", "ValueError: ", "ExtraData: ", "StackError: "))
    with pytest.raises(DecodeRefused) as err:
        bounded_unpackb(msgpack.packb(1) + b"\x01", limits)
    assert str(err.value).startswith("ExtraData: ")


# --- the daemon link -----------------------------------------------------------------------------


@pytest.fixture
def link() -> Iterator[tuple[Link, socket.socket]]:
    a, b = pair()
    with a, b:
        yield Link(a), b


def test_a_link_message_is_framed_like_a_frame(link: tuple[Link, socket.socket]) -> None:
    ours, theirs = link
    assert ours.fileno() == ours._sock.fileno()
    assert not ours.poll()
    ours.send({"op": "x", "n": [1, 2], "b": b"\x00\xff"})
    sent = msgpack.packb({"op": "x", "n": [1, 2], "b": b"\x00\xff"}, use_bin_type=True)
    assert theirs.recv(100) == struct.pack(">I", len(sent)) + sent, "bytes go as bin, not str"
    body = msgpack.packb({"op": "x", "n": [1, 2]}, use_bin_type=True)
    theirs.sendall(struct.pack(">I", len(body)))
    theirs.sendall(body[:2])
    assert ours.poll(5.0)
    threading.Timer(0.05, theirs.sendall, args=(body[2:],)).start()
    assert ours.recv() == {"op": "x", "n": [1, 2]}


def test_a_link_message_at_the_cap_goes_and_one_byte_more_does_not(link: tuple[Link, socket.socket]) -> None:
    ours, theirs = link
    empty = len(msgpack.packb({"b": b""}, use_bin_type=True))
    fits = {"b": b"z" * (LINK_MAX_BYTES - empty - 1)}  # a bin over 255 bytes has a 1-byte longer header
    assert len(msgpack.packb(fits, use_bin_type=True)) == LINK_MAX_BYTES
    got: list[dict[str, Any]] = []
    reader = threading.Thread(target=lambda: got.append(Link(theirs).recv()))
    reader.start()
    ours.send(fits)
    reader.join(30.0)
    assert got == [fits], "a message of exactly LINK_MAX_BYTES is sent and received"
    over = {"b": b"z" * (LINK_MAX_BYTES - empty)}
    with pytest.raises(ValueError) as err:
        ours.send(over)
    assert str(err.value) == f"link message of {LINK_MAX_BYTES + 1} bytes exceeds {LINK_MAX_BYTES}"


def test_a_link_refuses_what_it_does_not_carry(link: tuple[Link, socket.socket]) -> None:
    ours, theirs = link
    theirs.sendall(struct.pack(">I", LINK_MAX_BYTES + 1))
    with pytest.raises(LinkClosed) as err:
        ours.recv()
    assert str(err.value) == f"link message of {LINK_MAX_BYTES + 1} bytes refused (at most {LINK_MAX_BYTES})"
    body = msgpack.packb([1])
    theirs.sendall(struct.pack(">I", len(body)) + body)
    with pytest.raises(LinkClosed) as err:
        ours.recv()
    assert str(err.value) == "link message is not a map"
    body = b"\xc1"
    theirs.sendall(struct.pack(">I", len(body)) + body)
    with pytest.raises(LinkClosed) as err:
        ours.recv()
    assert str(err.value).startswith("link message refused: ")
    assert err.value.__cause__ is None


def test_a_link_message_may_carry_a_status_snapshot_but_not_a_bomb(link: tuple[Link, socket.socket]) -> None:
    ours, theirs = link
    nested = {"rigs": [{"k": list(range(300))} for _ in range(3)], "s": "t" * 10_000}
    body = msgpack.packb(nested, use_bin_type=True)
    theirs.sendall(struct.pack(">I", len(body)) + body)
    assert ours.recv() == nested
    bomb = msgpack.packb({"x": [[] for _ in range(1024)]})
    theirs.sendall(struct.pack(">I", len(bomb)) + bomb)
    with pytest.raises(LinkClosed, match="more than 1024 maps and arrays"):
        ours.recv()


def test_a_closed_link_says_so(link: tuple[Link, socket.socket]) -> None:
    ours, theirs = link
    theirs.sendall(b"\x00\x00\x00\x05ab")
    theirs.close()
    with pytest.raises(LinkClosed) as err:
        ours.recv()
    assert str(err.value) == "link closed by the other process"
    ours.shutdown()
    ours.shutdown()  # a second shutdown of a dead link is no error
    with pytest.raises(LinkClosed) as err:
        ours.send({"a": 1})
    assert str(err.value).startswith("link closed: ")
    ours.close()
    ours.shutdown()  # of a closed socket: no error either
    assert ours.poll(), "a closed link polls readable: the next recv says so"
    with pytest.raises(LinkClosed) as err:
        ours.recv()
    assert str(err.value).startswith("link closed: ")


def test_a_link_polls_without_waiting_by_default(link: tuple[Link, socket.socket]) -> None:
    import time

    ours, _ = link
    took = []
    for _ in range(3):  # a loaded machine may hold one call up; a default wait of a second holds all
        t0 = time.monotonic()
        assert not ours.poll()
        took.append(time.monotonic() - t0)
    assert min(took) < 0.5, took


def test_a_shutdown_wakes_a_blocked_recv(link: tuple[Link, socket.socket]) -> None:
    ours, _ = link
    seen: list[BaseException] = []

    def wait() -> None:
        try:
            ours.recv()
        except LinkClosed as exc:
            seen.append(exc)

    t = threading.Thread(target=wait)
    t.start()
    ours.shutdown()
    t.join(30.0)
    assert not t.is_alive() and len(seen) == 1


# --- addresses and the stop datagram -------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "address", "shown"),
    [
        ("unix:/run/s.sock", Address(unix_path="/run/s.sock"), "unix:/run/s.sock"),
        ("10.0.0.2:7500", Address("10.0.0.2", 7500), "10.0.0.2:7500"),
        ("somehost", Address("somehost", DEFAULT_PORT), "somehost:7400"),
        (":7401", Address("127.0.0.1", 7401), "127.0.0.1:7401"),
        ("h:0", Address("h", 0), "h:0"),
        ("h:65535", Address("h", 65535), "h:65535"),
        ("::1:7402", Address("::1", 7402), "::1:7402"),
    ],
)
def test_addresses_parse_and_print(text: str, address: Address, shown: str) -> None:
    assert Address.parse(text) == address
    assert str(address) == shown
    assert Address() == Address("127.0.0.1", 7400, None)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("h:x", "control address 'h:x' must be HOST:PORT or unix:PATH"),
        ("h:65536", "control address 'h:65536': port 65536 is outside 0..65535"),
        ("h:-1", "control address 'h:-1': port -1 is outside 0..65535"),
    ],
)
def test_bad_addresses_are_refused(text: str, words: str) -> None:
    with pytest.raises(ValueError) as err:
        Address.parse(text)
    assert str(err.value) == words
    assert err.value.__cause__ is None


def test_the_stop_target_is_the_same_port_or_the_socket_beside() -> None:
    assert stop_datagram_target(Address(unix_path="/r/c")) == (socket.AF_UNIX, "/r/c.stop")
    assert stop_datagram_target(Address("127.0.0.1", 7411)) == (socket.AF_INET, ("127.0.0.1", 7411))
    assert stop_datagram_target(Address("::1", 7411)) == (socket.AF_INET6, ("::1", 7411))


def test_a_unix_address_connects_and_a_missing_one_raises(tmp_path: Path) -> None:
    path = str(tmp_path / "c.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(1)
    with server:
        sock = Address(unix_path=path).connect(3.0)
        with sock:
            assert sock.family == socket.AF_UNIX and sock.gettimeout() == 3.0
    with pytest.raises(OSError):
        Address(unix_path=str(tmp_path / "none.sock")).connect()


def test_a_tcp_address_connects_without_nagle() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    with server:
        port = server.getsockname()[1]
        sock = Address("127.0.0.1", port).connect(2.5)
        with sock:
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
            assert sock.gettimeout() == 2.5


def udp_answerer(
    answer_on: int, reply: dict[str, Any]
) -> tuple[socket.socket, list[bytes], threading.Thread]:
    """A UDP socket that answers the `answer_on`-th datagram (counting from 1) and records them all, until
    an empty one."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(10.0)
    seen: list[bytes] = []

    def serve() -> None:
        while True:
            data, who = sock.recvfrom(4096)
            if not data:
                return
            seen.append(data)
            if len(seen) == answer_on:
                sock.sendto(msgpack.packb(reply), who)

    t = threading.Thread(target=serve)
    t.start()
    return sock, seen, t


def test_a_stop_datagram_is_sent_again_until_answered() -> None:
    sock, seen, t = udp_answerer(3, {"ok": True, "id": None, "state": {"finger": "ESTOP"}})
    with sock:
        port = sock.getsockname()[1]
        reply = send_stop_datagram(Address("127.0.0.1", port), {"op": "estop", "cause": "c"}, 0.2, 4)
        sock.sendto(b"", ("127.0.0.1", port))
        t.join(10.0)
    assert reply == {"ok": True, "id": None, "state": {"finger": "ESTOP"}}
    assert seen == [msgpack.packb({"op": "estop", "cause": "c"}, use_bin_type=True)] * 3


def test_a_stop_datagram_nobody_answers_times_out_after_its_tries() -> None:
    sock, seen, t = udp_answerer(99, {})
    with sock:
        port = sock.getsockname()[1]
        with pytest.raises(TimeoutError) as err:
            send_stop_datagram(Address("127.0.0.1", port), {"op": "estop"}, 0.05, 2)
        assert str(err.value) == f"no answer to the stop datagram sent 2 times to ('127.0.0.1', {port})"
        sock.sendto(b"", ("127.0.0.1", port))  # after the two, in order: the answerer's loop ends
        t.join(15.0)
    assert len(seen) == 2


def test_a_stop_datagram_over_its_size_is_not_sent() -> None:
    with pytest.raises(ProtocolError, match=f"exceeds {MAX_DATAGRAM_BYTES}"):
        send_stop_datagram(Address("127.0.0.1", 9), {"op": "estop", "cause": "x" * MAX_DATAGRAM_BYTES})


def test_a_unix_stop_datagram_is_answered_to_its_autobound_sender(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Twice from the same directory: the sender binds an abstract address, never a file of its own."""
    monkeypatch.chdir(tmp_path)
    base = tmp_path / "c.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(f"{base}.stop")
    server.settimeout(10.0)

    def answer() -> None:
        for _ in range(2):
            data, who = server.recvfrom(4096)
            server.sendto(msgpack.packb({"ok": True, "got": msgpack.unpackb(data)["op"]}), who)

    t = threading.Thread(target=answer)
    t.start()
    with server:
        for op in ("disarm", "estop"):
            assert send_stop_datagram(Address(unix_path=str(base)), {"op": op}, 2.0) == {
                "ok": True,
                "got": op,
            }
        t.join(10.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.sock.stop"]


class Recording(socket.socket):
    """A socket that records every timeout set on it."""

    timeouts: ClassVar[list[float | None]] = []

    def settimeout(self, value: float | None) -> None:
        Recording.timeouts.append(value)
        super().settimeout(value)


def test_a_stop_datagram_waits_half_a_second_for_each_of_four_answers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sock, seen, t = udp_answerer(99, {})
    with sock:
        port = sock.getsockname()[1]
        Recording.timeouts = []
        monkeypatch.setattr(socket, "socket", Recording)
        with pytest.raises(TimeoutError) as err:
            send_stop_datagram(Address("127.0.0.1", port), {"op": "estop"})
        monkeypatch.undo()
        assert Recording.timeouts == [0.5]
        assert str(err.value) == f"no answer to the stop datagram sent 4 times to ('127.0.0.1', {port})"
        sock.sendto(b"", ("127.0.0.1", port))
        t.join(15.0)
    assert len(seen) == 4


def test_connections_time_out_after_five_seconds_by_default(tmp_path: Path) -> None:
    path = str(tmp_path / "c.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(8)
    tcp = socket.create_server(("127.0.0.1", 0))
    with server, tcp:
        for address in (Address(unix_path=path), Address("127.0.0.1", tcp.getsockname()[1])):
            with address.connect() as sock:
                assert sock.gettimeout() == 5.0
        c = ControlClient(Address(unix_path=path))
        assert c.timeout == 10.0 and c.token is None
        c.connect()
        assert c._sock is not None and c._sock.gettimeout() == 10.0
        c.close()
        c = ControlClient(f"unix:{path}", timeout=3.5)
        c.connect()
        assert c._sock is not None and c._sock.gettimeout() == 3.5
        c.close()


# --- the client ----------------------------------------------------------------------------------


class OneShot:
    """A TCP server that reads one frame per reply and answers with the replies given, in turn."""

    def __init__(self, replies: list[Any], hang_up_first: bool = False) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.replies = replies
        self.requests: list[dict[str, Any]] = []
        self.hang_up_first = hang_up_first
        self.thread = threading.Thread(target=self._serve)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.server.accept()
        with conn:
            conn.settimeout(10.0)
            if self.hang_up_first:
                conn.sendall(encode_frame(self.replies[0]))
                conn.shutdown(socket.SHUT_RDWR)
                return
            for reply in self.replies:
                self.requests.append(read_frame(conn))
                conn.sendall(encode_frame(reply))

    def close(self) -> None:
        self.thread.join(10.0)
        self.server.close()


def test_the_client_numbers_requests_and_sends_the_token_only_where_needed() -> None:
    s = OneShot([{"id": 1, "ok": True}, {"id": 2, "ok": True, "x": 5}])
    try:
        with ControlClient(f"127.0.0.1:{s.port}", token="tk", timeout=5.0) as c:
            assert c.timeout == 5.0 and c.address == Address("127.0.0.1", s.port)
            assert c.call("status") == {"id": 1, "ok": True}
            assert c.call("arm", rig="finger") == {"id": 2, "ok": True, "x": 5}
    finally:
        s.close()
    assert s.requests == [{"op": "status", "id": 1}, {"op": "arm", "id": 2, "rig": "finger", "token": "tk"}]


def test_a_client_without_a_token_sends_none() -> None:
    s = OneShot([{"id": 1, "ok": True}])
    try:
        c = ControlClient(Address("127.0.0.1", s.port))
        assert c.call("arm") == {"id": 1, "ok": True}, "connects on the first send"
        c.close()
        c.close()
    finally:
        s.close()
    assert s.requests == [{"op": "arm", "id": 1}]


@pytest.mark.parametrize(
    ("reply", "error", "words"),
    [
        ({"id": 1, "ok": False, "error": "no such rig"}, RequestFailed, "no such rig"),
        ({"id": 1, "ok": False}, RequestFailed, "request failed"),
        ({"id": 1}, RequestFailed, "request failed"),
        ({"id": None, "ok": False, "error": "too many"}, ServerRefused, "too many"),
        ({"id": None, "ok": False}, ServerRefused, "refused"),
        ({"id": 7, "ok": True}, ProtocolError, "reply id 7 does not match request 1"),
        ({"ok": True}, ProtocolError, "reply id None does not match request 1"),
    ],
)
def test_the_client_reads_each_kind_of_reply(reply: dict[str, Any], error: type, words: str) -> None:
    s = OneShot([reply])
    try:
        with ControlClient(f"127.0.0.1:{s.port}") as c:
            with pytest.raises(error) as err:
                c.call("status")
            assert str(err.value) == words
            assert type(err.value) is error
    finally:
        s.close()


def test_a_client_not_connected_cannot_receive() -> None:
    with pytest.raises(ProtocolError) as err:
        ControlClient("127.0.0.1:9").receive()
    assert str(err.value) == "not connected"


def test_a_client_told_why_before_the_hang_up_raises_the_reason() -> None:
    """The server refuses at once and hangs up; the client's send fails, and it reads the reason."""
    s = OneShot([{"id": None, "ok": False, "error": "too many connections"}], hang_up_first=True)
    try:
        c = ControlClient(f"127.0.0.1:{s.port}", timeout=5.0)
        c.connect()
        s.thread.join(10.0)
        assert c._refusal() == "too many connections"
        c.close()
    finally:
        s.close()


def unix_hang_up(path: str, then_say: dict[str, Any] | None) -> threading.Thread:
    """A Unix server that accepts one connection, says `then_say` (if anything) and closes it."""
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(1)

    def once() -> None:
        with server:
            conn, _ = server.accept()
            with conn:
                if then_say is not None:
                    conn.sendall(encode_frame(then_say))

    t = threading.Thread(target=once)
    t.start()
    return t


def test_a_call_to_a_server_that_hung_up_raises_its_reason_or_the_broken_pipe(tmp_path: Path) -> None:
    """On a Unix socket the send fails at once once the server has closed, and what it said before
    is still there to read."""
    told = str(tmp_path / "told.sock")
    t = unix_hang_up(told, {"id": None, "ok": False, "error": "too many connections"})
    c = ControlClient(f"unix:{told}")
    c.connect()
    t.join(10.0)
    with pytest.raises(ServerRefused) as err:
        c.call("status")
    assert str(err.value) == "too many connections" and err.value.__cause__ is None
    c.close()
    silent = str(tmp_path / "silent.sock")
    t = unix_hang_up(silent, None)
    c = ControlClient(f"unix:{silent}")
    c.connect()
    t.join(10.0)
    with pytest.raises(BrokenPipeError):
        c.call("status")
    c.close()


def test_a_refusal_is_only_an_error_frame_with_no_id() -> None:
    for reply, expected in [
        ({"id": None, "ok": False, "error": "why"}, "why"),
        ({"id": 1, "ok": False, "error": "why"}, None),
        ({"id": None, "ok": True, "error": "why"}, None),
    ]:
        s = OneShot([reply], hang_up_first=True)
        try:
            c = ControlClient(f"127.0.0.1:{s.port}", timeout=5.0)
            c.connect()
            s.thread.join(10.0)
            assert c._refusal() == expected, reply
            assert c._refusal() is None, "nothing more to read: no reason"
            c.close()
        finally:
            s.close()


def test_request_limits_are_one_flat_map() -> None:
    assert REQUEST_LIMITS.max_containers == 1 and REQUEST_LIMITS.max_bin_len == MAX_FRAME_BYTES


# --- the server: the stop socket, refusals, the stop reserve and eviction -------------------------


@pytest.fixture
def hang_is_a_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    """The echo service never answers "hang"; ranked as a stop it stays in hand on the stop socket."""
    import test_control_server

    monkeypatch.setitem(test_control_server.RANKS, "hang", 1)


def test_the_stop_socket_refuses_everything_but_a_stop_in_full() -> None:
    from test_control_server import datagram, serve

    with serve(ServerLimits()) as served, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(60.0)
        assert datagram(s, served.udp, {"op": "arm", "id": 6}) == {
            "id": None,
            "ok": False,
            "error": "only estop and disarm are served on the stop socket, not 'arm'",
        }
        assert datagram(s, served.udp, {"id": 6})["error"] == (
            "only estop and disarm are served on the stop socket, not None"
        )
        assert datagram(s, served.udp, {"op": "disarm", "id": 7}) == {"id": 7, "ok": True, "echo": "disarm"}
        body = {"op": "estop", "id": 8, "cause": ""}
        body["cause"] = "c" * (MAX_DATAGRAM_BYTES - len(msgpack.packb(body)) - 2)  # fixstr → str16
        exactly = msgpack.packb(body)
        assert len(exactly) == MAX_DATAGRAM_BYTES
        assert datagram(s, served.udp, None, exactly) == {"id": 8, "ok": True, "echo": "estop"}
        assert datagram(s, served.udp, None, exactly + b"\x00") == {
            "id": None,
            "ok": False,
            "error": "datagram of more than 1024 bytes refused",
        }
        counters = served.server.counters()
        assert (counters["datagram_stops"], counters["datagrams_refused"]) == (2, 3)


class FlakyDatagrams(socket.socket):
    """A UDP socket whose first receive fails (as an ICMP error or a signal can make it)."""

    failed = False

    def recvfrom(self, n: int, *args: Any) -> Any:  # type: ignore[override]
        if not FlakyDatagrams.failed:
            FlakyDatagrams.failed = True
            raise OSError(5, "I/O error")
        return super().recvfrom(n, *args)


def test_a_failed_receive_on_the_stop_socket_is_counted_and_the_next_stop_served() -> None:
    from test_control_server import datagram, serve

    with serve(ServerLimits()) as served, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        FlakyDatagrams.failed = False  # mutmut runs the tests more than once in one process
        flaky = FlakyDatagrams(socket.AF_INET, socket.SOCK_DGRAM)
        flaky.bind(("127.0.0.1", 0))
        with flaky:
            served.server.add_datagram(flaky)
            s.settimeout(60.0)
            assert datagram(s, flaky.getsockname(), {"op": "estop", "id": 1})["ok"]
            assert served.server.counters()["datagrams_refused"] == 1


def test_at_most_256_datagram_stops_are_in_hand(hang_is_a_stop: None) -> None:
    from conftest import wait_until
    from test_control_server import serve

    with serve(ServerLimits()) as served, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(60.0)
        for k in range(0, 256, 32):  # in batches, so the socket's buffer never drops one
            for i in range(k, k + 32):
                s.sendto(msgpack.packb({"op": "hang", "id": i}), served.udp)
            wait_until(lambda k=k: served.server.counters()["datagram_stops"] == k + 32, "read")
        s.sendto(msgpack.packb({"op": "estop", "id": 999}), served.udp)
        data, _ = s.recvfrom(4096)
        assert msgpack.unpackb(data) == {
            "id": None,
            "ok": False,
            "error": "too many stops in hand: send again",
        }
        assert served.server.counters()["datagrams_refused"] == 1


def test_a_datagram_stop_costs_one_of_the_stop_budget(hang_is_a_stop: None) -> None:
    from conftest import wait_until
    from test_control_server import Clock, serve

    clock = Clock()  # frozen: the stop budget's burst of 10 is all there is
    with (
        serve(ServerLimits(stop_work_burst=10.0), clock) as served,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s,
    ):
        for i in range(12):
            s.sendto(msgpack.packb({"op": "hang", "id": i}), served.udp)
        wait_until(lambda: served.server.counters()["datagram_stops"] == 12, "read")
        budget = served.server._stop_work
        wait_until(lambda: len(served.requests) >= 10 or budget.level <= 0, "ten handed on, or none left")
        assert len(served.requests) == 10


def test_a_refusal_is_counted_and_names_no_request() -> None:
    from test_control_server import serve

    with serve(ServerLimits()) as served:
        for n in (1, 2):
            with served.connect() as s:
                s.sendall(struct.pack(">I", 1 << 30))
                assert read_frame(s) == {
                    "id": None,
                    "ok": False,
                    "error": f"frame of {1 << 30} bytes refused: at most 16384 bytes before a request "
                    "with the control token",
                }
            assert served.server.counters()["frames_refused"] == n


def test_a_refused_client_is_heard_out_for_the_linger_then_closed() -> None:
    """After a refusal the server reads and drops for _LINGER_S (2 s) on its clock, then closes."""
    from test_control_server import Clock, closed_by_server, serve

    clock = Clock()
    with serve(ServerLimits(), clock) as served, served.connect() as s:
        s.sendall(struct.pack(">I", 1 << 30))
        assert read_frame(s)["ok"] is False
        clock.now += 1.5
        import time

        time.sleep(0.3)  # a few housekeeping rounds at 1.5 s: still lingering
        assert served.server.connection_count == 1
        clock.now += 1.0
        assert closed_by_server(s) or closed_by_server(s)


def reserve_server(clock: Any) -> Any:
    from test_control_server import serve

    limits = ServerLimits(
        max_connections=1, max_open_connections=1, stop_reserve=2, stop_frame_deadline_s=1e6
    )
    return serve(limits, clock)


def test_a_full_stop_reserve_drops_a_refused_slot_first_then_an_idle_one(hang_is_a_stop: None) -> None:
    from conftest import wait_until
    from test_control_server import Clock, closed_by_server, packed

    clock = Clock()
    with reserve_server(clock) as served:
        holder = served.connect()
        holder.sendall(packed({"op": "list", "id": 1, "token": TOKEN_}))
        assert read_frame(holder)["ok"]
        idle = served.connect()  # the reserve's first slot: silent
        wait_until(lambda: served.server.counters()["in_stop_reserve"] == 1, "in the reserve")
        clock.now += 1.0
        refused = served.connect()  # the second: it asks for something other than a stop
        refused.sendall(packed({"op": "status", "id": 2}))
        assert read_frame(refused)["ok"] is False
        clock.now += 1.0
        with served.connect() as newcomer:  # the reserve is full: the refused slot goes first
            newcomer.sendall(packed({"op": "estop", "id": 3}))
            assert read_frame(newcomer) == {"id": 3, "ok": True, "echo": "estop"}
        assert closed_by_server(refused)
        idle.sendall(packed({"op": "disarm", "id": 4}))
        assert read_frame(idle) == {"id": 4, "ok": True, "echo": "disarm"}, "the idle slot was kept"
        for s in (holder, idle, refused):
            s.close()


def test_a_stop_reserve_full_of_stops_in_hand_turns_a_newcomer_away(hang_is_a_stop: None) -> None:
    """Two reserve slots each holding an unanswered stop; a third comer gets the reason, then a refused
    slot frees one (its request is no longer in hand)."""
    from conftest import wait_until
    from test_control_server import Clock, packed

    clock = Clock()
    with reserve_server(clock) as served:
        holder = served.connect()
        holder.sendall(packed({"op": "list", "id": 1, "token": TOKEN_}))
        assert read_frame(holder)["ok"]
        stops = []
        for i in range(2):
            stops.append(served.connect())
            stops[-1].sendall(packed({"op": "hang", "id": 10 + i}))
            wait_until(lambda i=i: len(served.requests) == 2 + i, "the stop handed on")
        too_many = "too many connections (at most 1): only estop and disarm are served until one closes"
        for _ in range(2):
            with served.connect() as third:
                assert read_frame(third) == {"id": None, "ok": False, "error": too_many}
                assert third.recv(1) == b""
        counters = served.server.counters()
        assert (counters["turned_away"], counters["in_stop_reserve"]) == (2, 2)
        assert counters["reserve_admitted"] == 2
        for s in (holder, *stops):
            s.close()


def test_a_refused_reserve_slot_is_no_longer_holding_a_request(hang_is_a_stop: None) -> None:
    from conftest import wait_until
    from test_control_server import Clock, packed

    clock = Clock()
    with reserve_server(clock) as served:
        holder = served.connect()
        holder.sendall(packed({"op": "list", "id": 1, "token": TOKEN_}))
        assert read_frame(holder)["ok"]
        stop = served.connect()
        stop.sendall(packed({"op": "hang", "id": 2}))
        wait_until(lambda: len(served.requests) == 2, "the stop handed on")
        refused = served.connect()
        refused.sendall(packed({"op": "status", "id": 3}))
        assert read_frame(refused)["ok"] is False
        with served.connect() as newcomer:
            newcomer.sendall(packed({"op": "estop", "id": 4}))
            assert read_frame(newcomer) == {"id": 4, "ok": True, "echo": "estop"}
        assert served.server.counters()["turned_away"] == 0
        for s in (holder, stop, refused):
            s.close()


def test_a_tokenless_connection_whose_request_is_being_served_is_not_evicted() -> None:
    """The tokenless cap is 2: one connection's request is in the service's hands (never answered),
    the other is idle; a newcomer evicts the idle one, though the busy one was active longer ago."""
    from conftest import wait_until
    from test_control_server import Clock, closed_by_server, packed, serve

    clock = Clock()
    with serve(ServerLimits(max_connections=4, max_open_connections=2), clock) as served:
        busy = served.connect()
        wait_until(lambda: served.server.connection_count == 1, "accepted")
        busy.sendall(packed({"op": "hang", "id": 1}))
        wait_until(lambda: len(served.requests) == 1, "handed on")
        clock.now += 1.0
        idle = served.connect()
        wait_until(lambda: served.server.connection_count == 2, "accepted")
        clock.now += 1.0
        with served.connect() as newcomer:
            newcomer.sendall(packed({"op": "status", "id": 2}))
            assert read_frame(newcomer)["ok"]
        assert closed_by_server(idle)
        assert not closed_by_server(busy)
        busy.close()


def test_a_tokenless_request_still_waiting_for_its_turn_may_be_evicted() -> None:
    """A tokenless connection's own share spent (frozen clock): its second request waits; it is not being
    served, so a newcomer may take its place; one whose request is in the service's hands stays."""
    from conftest import wait_until
    from test_control_server import Clock, closed_by_server, packed, serve

    clock = Clock()
    limits = ServerLimits(
        max_connections=4,
        max_open_connections=2,
        open_connection_work_per_s=0.0,
        open_connection_work_burst=1.0,
    )
    with serve(limits, clock) as served:
        waiting = served.connect()
        waiting.sendall(packed({"op": "status", "id": 1}))
        assert read_frame(waiting)["ok"]
        waiting.sendall(packed({"op": "status", "id": 2}))
        wait_until(lambda: served.server.requests_queued == 1, "the second waits")
        clock.now += 1.0
        busy = served.connect()
        busy.sendall(packed({"op": "hang", "id": 3}))
        wait_until(lambda: len(served.requests) == 2, "handed on")
        with served.connect() as newcomer:
            newcomer.sendall(packed({"op": "status", "id": 4}))
            assert read_frame(newcomer)["ok"]
        assert closed_by_server(waiting)
        assert not closed_by_server(busy)
        busy.close()


def test_a_stop_whose_reply_is_too_big_for_a_datagram_is_told_so_and_the_server_serves_on() -> None:
    """A 1,005-character id fits the 1 KiB datagram and its echo does not. The server used to raise
    out of its loop here (ProtocolError), ending the control channel for every client."""
    from test_control_server import datagram, serve

    with serve(ServerLimits()) as served, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(60.0)
        reply = datagram(s, served.udp, {"op": "estop", "id": "i" * 1005})
        assert reply == {"id": None, "ok": False, "error": "reply refused: frame of 1027 bytes exceeds 1024"}
        assert datagram(s, served.udp, {"op": "estop", "id": 2}) == {"id": 2, "ok": True, "echo": "estop"}
        with ControlClient(served.address, timeout=60.0) as c:
            assert c.call("status")["echo"] == "status"


def test_a_stop_datagram_whose_sender_is_gone_is_dropped_and_the_server_serves_on(
    tmp_path: Path, hang_is_a_stop: None
) -> None:
    from conftest import wait_until
    from test_control_server import datagram, serve

    path = tmp_path / "stop"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as stop, serve(ServerLimits()) as served:
        stop.bind(str(path))
        served.server.add_datagram(stop)
        gone = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        gone.bind(str(tmp_path / "gone"))
        gone.sendto(msgpack.packb({"op": "hang", "id": 1}), str(path))
        wait_until(lambda: len(served.requests) == 1, "handed on")
        gone.close()
        (tmp_path / "gone").unlink()
        request = served.requests[0]
        served.server.reply(request.conn_id, request.seq, {"id": 1, "ok": True})  # sendto: no such file
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.bind(str(tmp_path / "me"))
            s.settimeout(60.0)
            assert datagram(s, str(path), {"op": "estop", "id": 2}) == {"id": 2, "ok": True, "echo": "estop"}


def test_a_bucket_refills_at_its_rate_up_to_its_burst_and_never_backwards() -> None:
    from spinal.firmware_host.control.server import _Bucket

    b = _Bucket(2.0, 5.0, 100.0)
    assert (b.rate, b.burst, b.level, b.at) == (2.0, 5.0, 5.0, 100.0)
    b.level = 0.0
    assert b.now(101.0) == 2.0
    assert b.now(100.5) == 2.0 and b.at == 100.5, "time going back adds nothing"
    assert b.now(100.75) == 2.5
    assert b.now(200.0) == 5.0
    slow = _Bucket(0.5, 5.0, 0.0)
    slow.level = 0.0
    assert slow.now(1.0) == 0.5


@pytest.mark.parametrize(
    ("rate", "level", "above", "wait"),
    [
        (2.0, 0.0, 1.0, 0.5 + 1e-4),
        (0.5, 0.0, 1.0, 2.0 + 1e-4),
        (2.0, 1.0, 1.0, 1e-4),  # exactly at the mark: not yet above it
        (2.0, 0.5, 1.0, 0.25 + 1e-4),
        (2.0, 3.0, 1.0, 0.0),
        (0.0, 0.0, 1.0, math.inf),
        (0.0, 3.0, 1.0, 0.0),
    ],
)
def test_a_buckets_wait_is_until_its_level_is_above_the_mark(
    rate: float, level: float, above: float, wait: float
) -> None:
    from spinal.firmware_host.control.server import _Bucket

    b = _Bucket(rate, 10.0, 0.0)
    b.level = level
    assert b.wait_s(0.0, above) == pytest.approx(wait, abs=1e-12)


def test_counters_name_everything_the_server_held_and_refused() -> None:
    from test_control_server import serve

    with serve(ServerLimits()) as served:
        assert served.server.counters() == dict.fromkeys(
            [
                "connections",
                "tokenless",
                "in_stop_reserve",
                "accepted",
                "evicted",
                "turned_away",
                "frames_refused",
                "reserve_admitted",
                "reserve_stops",
                "datagram_stops",
                "datagrams_refused",
                "wrong_tokens",
                "token_checks_held",
            ],
            0,
        )


def test_wrong_tokens_are_logged_at_most_every_ten_seconds_with_the_counts(
    caplog: pytest.LogCaptureFixture,
) -> None:
    import logging

    from conftest import wait_until
    from test_control_server import Clock, packed, serve

    caplog.set_level(logging.WARNING, logger="spinal.firmware_host.control.server")
    clock = Clock()
    with serve(ServerLimits(token_check_burst=10.0), clock) as served:

        def guess(i: int) -> None:
            with served.connect() as s:
                s.sendall(packed({"op": "arm", "id": i, "token": "wrong"}))
                assert read_frame(s)["id"] == i
            wait_until(lambda: served.server.counters()["wrong_tokens"] == i, "checked")

        guess(1)
        guess(2)
        clock.now += 10.0
        guess(3)
        clock.now += 9.5
        guess(4)
    lines = [r.getMessage() for r in caplog.records if "wrong control token" in r.getMessage()]
    assert lines == [
        "wrong control token (1 so far, 1 since the last report); tokens are checked at most 1 a second",
        "wrong control token (3 so far, 2 since the last report); tokens are checked at most 1 a second",
    ]


def test_a_stale_reply_to_a_timed_out_request_is_not_taken_for_the_next_ones() -> None:
    from test_control_server import Clock, packed, serve

    clock = Clock()
    with serve(ServerLimits(request_deadline_s=5.0), clock) as served, served.connect() as s:
        s.sendall(packed({"op": "hang", "id": 1}))
        from conftest import wait_until

        wait_until(lambda: len(served.requests) == 1, "handed on")
        clock.now += 6.0
        assert read_frame(s) == {"id": 1, "ok": False, "error": "request timed out after 5 s"}
        s.sendall(packed({"op": "hang", "id": 2}))
        wait_until(lambda: len(served.requests) == 2, "handed on")
        first, second = served.requests
        assert first.conn_id == second.conn_id and first.seq != second.seq
        served.server.reply(first.conn_id, first.seq, {"id": 1, "ok": True, "late": True})
        served.server.reply(second.conn_id, second.seq, {"id": 2, "ok": True})
        assert read_frame(s) == {"id": 2, "ok": True}


def test_a_disarm_carrying_a_wrong_token_waits_for_no_guess_and_no_tokenless_budget() -> None:
    """Guesses and the tokenless budget spent on a frozen clock: a disarm (the lowest stop) with a token
    is still a stop, served at once; a tokenless connection's own share is not spent on it."""
    from conftest import wait_until
    from test_control_server import RANKS, Clock, packed, serve

    assert RANKS["disarm"] == 1
    clock = Clock()
    limits = ServerLimits(
        token_check_burst=1.0,
        open_work_burst=1.0,
        open_connection_work_per_s=0.0,
        open_connection_work_burst=1.0,
    )
    with serve(limits, clock) as served:
        with served.connect() as s:
            s.sendall(packed({"op": "list", "id": 1, "token": "wrong"}))
            assert read_frame(s)["id"] == 1  # one guess, and the tokenless budget, spent
        wait_until(lambda: served.server.counters()["wrong_tokens"] == 1, "checked")
        with served.connect() as s:
            s.sendall(packed({"op": "disarm", "id": 2, "token": "guess"}))
            assert read_frame(s) == {"id": 2, "ok": True, "echo": "disarm"}
            s.sendall(packed({"op": "estop", "id": 3}))
            assert read_frame(s) == {"id": 3, "ok": True, "echo": "estop"}
        assert served.server.counters()["wrong_tokens"] == 1, "the disarm's token was never tried"
        assert served.server.counters()["token_checks_held"] == 0


def test_a_stop_costs_a_tokenless_connection_none_of_its_own_share() -> None:
    from test_control_server import Clock, packed, serve

    clock = Clock()
    limits = ServerLimits(open_connection_work_per_s=0.0, open_connection_work_burst=1.0)
    with serve(limits, clock) as served, served.connect() as s:
        s.sendall(packed({"op": "estop", "id": 1}))
        assert read_frame(s)["id"] == 1
        s.sendall(packed({"op": "status", "id": 2}))
        assert read_frame(s) == {"id": 2, "ok": True, "echo": "status"}


def test_the_tokenless_budget_holds_back_tokenless_requests_only() -> None:
    from conftest import wait_until
    from test_control_server import Clock, packed, serve

    clock = Clock()
    with serve(ServerLimits(open_work_burst=2.0), clock) as served:
        socks = [served.connect() for _ in range(3)]
        for i, s in enumerate(socks[:2]):
            s.sendall(packed({"op": "status", "id": i}))
            assert read_frame(s)["id"] == i
        socks[2].sendall(packed({"op": "status", "id": 2}))
        wait_until(lambda: served.server.requests_queued == 1, "the third tokenless one waits")
        guess = served.connect()  # its token is tried at once (guesses left), then it waits its turn
        guess.sendall(packed({"op": "status", "id": 3, "token": "wrong"}))
        wait_until(lambda: served.server.requests_queued == 2, "the guess waits too")
        assert served.server.counters()["wrong_tokens"] == 1
        socks.append(guess)
        with ControlClient(served.address, token=TOKEN_, timeout=60.0) as c:
            assert c.call("arm")["echo"] == "arm", "a token holder is not held back by it"
            assert c.call("status")["echo"] == "status"
        counters = served.server.counters()
        assert (counters["token_checks_held"], served.server.requests_queued) == (0, 2)
        for s in socks:
            s.close()


class Scripted:
    """The real server with a service of the test's own, run on the server's thread: `on_request`
    gets the server and the request, as the daemon's service does."""

    def __init__(self, handler: Any, limits: ServerLimits | None = None, clock: Any = None) -> None:
        import time

        self.listener = socket.create_server(("127.0.0.1", 0))
        self.seen: list[Any] = []
        self.server = ControlServer(
            [self.listener],
            lambda r: handler(self.server, r),
            lambda m: m.get("token") == TOKEN_,
            limits or ServerLimits(),
            lambda m: 0,
            clock or time.monotonic,
        )
        self.thread = threading.Thread(target=self.server.serve, daemon=True)

    def __enter__(self) -> Scripted:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.stop()
        self.thread.join(60.0)
        self.listener.close()

    def connect(self) -> socket.socket:
        return socket.create_connection(self.listener.getsockname(), timeout=60.0)


def test_push_streams_events_to_a_subscriber_and_says_when_it_is_gone() -> None:
    from conftest import wait_until
    from test_control_server import packed

    results: list[Any] = []

    def handler(server: ControlServer, r: Any) -> None:
        server.set_streaming(r.conn_id)
        server.reply(r.conn_id, r.seq, {"id": r.message["id"], "ok": True})
        results.append(("open", server.is_open(r.conn_id), server.is_open(r.conn_id + 1000)))
        results.append(("push", [server.push(r.conn_id, {"event": i}) for i in range(3)]))
        results.append(("gone", server.push(r.conn_id + 1000, {"event": -1})))

    with Scripted(handler) as sc, sc.connect() as s:
        s.sendall(packed({"op": "subscribe", "id": 1}))
        assert [read_frame(s) for _ in range(4)] == [
            {"event": 0},
            {"event": 1},
            {"event": 2},
            {"id": 1, "ok": True},
        ]
        wait_until(lambda: len(results) == 3, "handled")
    assert results == [("open", True, False), ("push", [True, True, True]), ("gone", False)]


def test_push_to_a_closing_connection_is_refused_and_is_open_says_so() -> None:
    from conftest import wait_until
    from test_control_server import packed

    results: list[Any] = []
    conn: list[int] = []

    def handler(server: ControlServer, r: Any) -> None:
        conn.append(r.conn_id)
        server.reply(r.conn_id, r.seq, {"id": 1, "ok": True})

    with Scripted(handler) as sc, sc.connect() as s:
        s.sendall(packed({"op": "status", "id": 1}))
        assert read_frame(s)["ok"]
        s.sendall(struct.pack(">I", 1 << 30))  # refused: the connection is closing
        assert read_frame(s)["ok"] is False
        sc.server.call_later(
            0.0, lambda: results.append((sc.server.is_open(conn[0]), sc.server.push(conn[0], {"e": 1})))
        )
        sc.server._wake()
        wait_until(lambda: len(results) == 1, "ran")
    assert results == [(False, False)]


def test_push_drops_events_a_slow_reader_or_a_spent_budget_cannot_take() -> None:
    from conftest import wait_until
    from test_control_server import Clock, packed

    clock = Clock()
    results: list[Any] = []

    def handler(server: ControlServer, r: Any) -> None:
        server.set_streaming(r.conn_id)
        results.append([server.push(r.conn_id, {"event": i}) for i in range(5)])

    limits = ServerLimits(work_burst=3.0, open_connection_work_burst=100.0, open_work_burst=100.0)
    with Scripted(handler, limits, clock) as sc, sc.connect() as s:
        s.sendall(packed({"op": "subscribe", "id": 1}))
        wait_until(lambda: len(results) == 1, "handled")
        assert results == [[True] * 5], "dropped events still report the connection alive"
        got = [read_frame(s) for _ in range(2)]
        assert got == [{"event": 0}, {"event": 1}], "the request cost 1, each event 1, of a burst of 3"
        s.settimeout(0.5)
        with pytest.raises(TimeoutError):
            s.recv(1)


def test_call_later_runs_on_the_servers_clock() -> None:
    import time

    from test_control_server import Clock

    clock = Clock()
    ran: list[float] = []
    with Scripted(lambda server, r: None, clock=clock) as sc:
        sc.server.call_later(5.0, lambda: ran.append(clock.now))
        sc.server._wake()
        time.sleep(0.3)
        assert ran == []
        clock.now += 4.9
        sc.server._wake()
        time.sleep(0.3)
        assert ran == [], "not before its time"
        clock.now += 0.2
        from conftest import wait_until

        wait_until(lambda: ran == [1005.1], "ran once its time came")


def test_a_reader_is_called_on_the_servers_thread_when_readable() -> None:
    from conftest import wait_until

    ours, theirs = socket.socketpair()
    calls: list[str] = []

    def on_readable() -> None:
        calls.append(threading.current_thread().name)
        ours.recv(100)

    with ours, theirs, Scripted(lambda server, r: None) as sc:
        sc.server.add_reader(ours, on_readable)
        sc.server._wake()
        theirs.send(b"x")
        wait_until(lambda: len(calls) == 1, "called")
        assert calls == [sc.thread.name]


def test_a_streaming_connection_is_not_idle() -> None:
    import time

    from test_control_server import Clock, closed_by_server, packed

    clock = Clock()

    def handler(server: ControlServer, r: Any) -> None:
        if r.message["op"] == "subscribe":
            server.set_streaming(r.conn_id)
        server.reply(r.conn_id, r.seq, {"id": r.message["id"], "ok": True})

    with Scripted(handler, ServerLimits(idle_timeout_s=10.0), clock) as sc:
        streaming, idle = sc.connect(), sc.connect()
        for s, op in ((streaming, "subscribe"), (idle, "status")):
            s.sendall(packed({"op": op, "id": 1}))
            assert read_frame(s)["ok"]
        clock.now += 11.0
        time.sleep(0.3)
        assert closed_by_server(idle)
        assert not closed_by_server(streaming)
        streaming.close()
        idle.close()


class FailingListener(socket.socket):
    """A listener whose first accept fails as it does when the process is out of file descriptors."""

    failed = False

    def accept(self) -> Any:  # type: ignore[override]
        if not FailingListener.failed:
            FailingListener.failed = True
            raise OSError(24, "Too many open files")
        return super().accept()


def test_a_failed_accept_is_logged_and_the_connection_taken_later(caplog: pytest.LogCaptureFixture) -> None:
    import logging
    import time

    from test_control_server import packed

    caplog.set_level(logging.WARNING, logger="spinal.firmware_host.control.server")
    FailingListener.failed = False  # mutmut runs the tests more than once in one process
    listener = FailingListener(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)

    def handler(server: ControlServer, r: Any) -> None:
        server.reply(r.conn_id, r.seq, {"id": r.message["id"], "ok": True})

    box: list[ControlServer] = []
    server = ControlServer(
        [listener], lambda r: handler(box[0], r), lambda m: False, ServerLimits(), lambda m: 0, time.monotonic
    )
    box.append(server)
    thread = threading.Thread(target=server.serve, daemon=True)
    thread.start()
    try:
        with socket.create_connection(listener.getsockname(), timeout=60.0) as s:
            s.sendall(packed({"op": "status", "id": 1}))
            assert read_frame(s) == {"id": 1, "ok": True}
    finally:
        server.stop()
        thread.join(60.0)
        listener.close()
    assert [r.getMessage() for r in caplog.records] == [
        "control channel cannot accept: [Errno 24] Too many open files"
    ]


def test_a_client_that_gave_up_while_its_request_waited_is_dropped_not_served() -> None:
    from conftest import wait_until
    from test_control_server import Clock, packed, serve

    clock = Clock()
    with serve(ServerLimits(open_work_burst=1.0, open_work_per_s=1.0), clock) as served:
        first = served.connect()
        first.sendall(packed({"op": "status", "id": 1}))
        assert read_frame(first)["id"] == 1
        quitter = served.connect()
        quitter.sendall(packed({"op": "status", "id": 99}))
        wait_until(lambda: served.server.requests_queued == 1, "it waits")
        quitter.close()
        wait_until(lambda: served.server.connection_count == 1, "the quitter seen gone", timeout_s=30.0)
        clock.now += 5.0
        with served.connect() as s:
            s.sendall(packed({"op": "status", "id": 2}))
            assert read_frame(s)["id"] == 2
        assert [r.message["id"] for r in served.requests] == [1, 2]
        first.close()


def test_a_waiting_client_that_sends_more_is_alive_and_its_bytes_untouched() -> None:
    """While its request waits, what a client sends next stays in the socket: looking for its hang-up
    must neither take those bytes nor take them for one."""
    import time

    from conftest import wait_until
    from test_control_server import Clock, packed, serve

    clock = Clock()
    limits = ServerLimits(open_work_burst=1.0, open_work_per_s=1.0)
    with serve(limits, clock) as served, served.connect() as s:
        s.sendall(packed({"op": "status", "id": 1}))
        assert read_frame(s)["id"] == 1
        s.sendall(packed({"op": "status", "id": 2}))
        wait_until(lambda: served.server.requests_queued == 1, "it waits")
        s.sendall(packed({"op": "status", "id": 3}))
        time.sleep(0.3)  # the server looks at it a few times while it waits
        clock.now += 5.0
        assert read_frame(s)["id"] == 2
        clock.now += 5.0
        assert read_frame(s) == {"id": 3, "ok": True, "echo": "status"}


def test_waking_the_server_never_raises_even_when_its_wake_buffer_is_full() -> None:
    server = ControlServer([], lambda r: None, lambda m: False)
    try:
        for _ in range(300_000):  # far more than a socket pair's buffer holds
            server._wake()
    finally:
        server.stop()
        server.serve()  # returns at once (stopping), and closes what it holds
