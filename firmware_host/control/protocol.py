"""The control channel's wire format, shared by the control process's server and the host tools' client.

A frame is a u32 big-endian length followed by that many bytes of msgpack (one map). A request
carries `op`, a client-chosen `id` that the reply echoes, and `token` for every op in TOKEN_OPS; a
reply carries `id`, `ok`, and either the op's result fields or `error` (the daemon's reason, which
tools print word for word). `subscribe` answers with a stream of `event` frames instead.

Ops: status, list, subscribe {interval_s, rig} (reads, no token); estop {cause} (every rig), disarm
{rig} (stops: never refused, no token, as a physical stop button needs none); upload_begin {size,
sha256} → {upload_id, offset, chunk_size}, upload_chunk {upload_id, offset, data, crc32} → {offset},
upload_commit {upload_id, activate, shadow} → {sha256, name, rig, activated, shadowed}, activate
{sha256}, shadow {sha256 | None, rig}, rollback {rig}, arm {rig} (token). A policy goes to the rig of
the kind its manifest names; `rig` (a rig's name, or its kind) is needed only where a daemon with
several rigs cannot tell (rollback, shadow None, subscribe); arm and disarm without it act on every
rig. `activate` and `shadow` take a SHA-256 or any unambiguous prefix of it of at least 8 hex digits.
docs/control.md describes every op with its replies and errors.

Limits (the server is in `server.py`): a connection may send frames of at most MAX_OPEN_FRAME_BYTES
until one of its requests carries the right token, then MAX_FRAME_BYTES, and has one request in hand
at a time; a frame must arrive within 10 s of its first byte and is answered within 30 s; at most 32
connections, 16 of them without the token, and 16 more where only a stop is served; all of them share a
budget of work per second (stops have their own, and go first); wrong tokens are checked at a bounded
rate; policy files are at most MAX_POLICY_BYTES. A refusal of a frame is one error frame with `id`
null, then the server hangs up (the client raises ServerRefused). A stop may also come as a datagram
(one msgpack map, at most MAX_DATAGRAM_BYTES) to the stop socket: UDP on the TCP port's number, or
`PATH.stop` beside the Unix socket; `send_stop_datagram` sends one.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from spinal.firmware_host.control.bounded import DecodeLimits, DecodeRefused, bounded_unpackb

DEFAULT_PORT = 7400
CHUNK_BYTES = 256 * 1024
MAX_FRAME_BYTES = 1024 * 1024
MAX_OPEN_FRAME_BYTES = 16 * 1024
MAX_POLICY_BYTES = 1 * 1024 * 1024
MIN_SHA_PREFIX = 8
MAX_DATAGRAM_BYTES = 1024  # a stop datagram (one msgpack map, no length prefix), and its answer
STOP_SOCKET_SUFFIX = ".stop"  # the Unix datagram socket beside `unix_socket`

READ_OPS = frozenset({"status", "list", "subscribe"})
STOP_OPS = frozenset({"estop", "disarm"})
TOKEN_OPS = frozenset(
    {"upload_begin", "upload_chunk", "upload_commit", "activate", "shadow", "rollback", "arm"}
)
OPS = READ_OPS | STOP_OPS | TOKEN_OPS

# A request is one flat map of scalars (and one bin, a chunk's data).
REQUEST_LIMITS = DecodeLimits(max_bin_len=MAX_FRAME_BYTES, max_str_len=4096, max_map_len=16, max_containers=1)
# Replies nest (status, list); the client bounds them too, more loosely.
REPLY_LIMITS = DecodeLimits(
    max_bin_len=MAX_FRAME_BYTES,
    max_str_len=64 * 1024,
    max_array_len=65536,
    max_map_len=4096,
    max_containers=200_000,
)
_LENGTH = struct.Struct(">I")


class ProtocolError(RuntimeError):
    """A frame that is not a length-prefixed msgpack map, or a connection that ended mid-frame."""


class ServerRefused(ProtocolError):
    """The server refused a frame or the connection itself (an error frame with `id` null, then it hangs
    up); the message is its reason. A later connection may be served."""


class RequestFailed(RuntimeError):
    """The daemon refused a request; the message is its reason, verbatim."""


def read_token(path: Path) -> str:
    """The control token: the first line of its file, trimmed (the daemon and the tools agree)."""
    if path.is_dir():
        raise ValueError(f"token file {path} is a directory; it must be a file whose first line is the token")
    lines = path.read_text().splitlines()
    token = lines[0].strip() if lines else ""
    if not token:
        raise ValueError(f"token file {path} has no token on its first line")
    return token


def encode_message(message: dict[str, Any], limit: int) -> bytes:
    """One map as msgpack, at most `limit` bytes (a datagram is one of these, a frame's body another)."""
    body = msgpack.packb(message, use_bin_type=True)
    if len(body) > limit:
        raise ProtocolError(f"frame of {len(body)} bytes exceeds {limit}")
    return bytes(body)


def encode_frame(message: dict[str, Any], limit: int = MAX_FRAME_BYTES) -> bytes:
    body = encode_message(message, limit)
    return _LENGTH.pack(len(body)) + body


def frame_length(header: bytes) -> int:
    """The body length a 4-byte frame header announces."""
    return int(_LENGTH.unpack(header)[0])


def decode_body(body: bytes, limits: DecodeLimits = REQUEST_LIMITS) -> dict[str, Any]:
    """A frame's body as a map, decoded within `limits`."""
    try:
        message = bounded_unpackb(body, limits)
    except DecodeRefused as exc:
        raise ProtocolError(f"frame is not a bounded msgpack map: {exc}") from None
    if not isinstance(message, dict):
        raise ProtocolError("frame is not a msgpack map")
    return message


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    parts = []
    while n:
        chunk = sock.recv(min(n, 1 << 20))
        if not chunk:
            raise ProtocolError("connection closed mid-frame" if parts else "connection closed")
        parts.append(chunk)
        n -= len(chunk)
    return b"".join(parts)


def read_frame(sock: socket.socket, limits: DecodeLimits = REPLY_LIMITS) -> dict[str, Any]:
    """One frame from a blocking socket (the client's side)."""
    length = frame_length(_recv_exact(sock, _LENGTH.size))
    if length > MAX_FRAME_BYTES:
        raise ProtocolError(f"announced frame of {length} bytes exceeds {MAX_FRAME_BYTES}")
    return decode_body(_recv_exact(sock, length), limits)


@dataclass(frozen=True)
class Address:
    """`HOST:PORT` for TCP or `unix:PATH` for a Unix socket."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    unix_path: str | None = None

    @staticmethod
    def parse(text: str) -> Address:
        if text.startswith("unix:"):
            return Address(unix_path=text[len("unix:") :])
        host, sep, port = text.rpartition(":")
        if not sep:
            host, port = text, str(DEFAULT_PORT)
        try:
            number = int(port)
        except ValueError:
            raise ValueError(f"control address {text!r} must be HOST:PORT or unix:PATH") from None
        if not 0 <= number <= 65535:
            raise ValueError(f"control address {text!r}: port {number} is outside 0..65535")
        return Address(host or "127.0.0.1", number)

    def connect(self, timeout: float = 5.0) -> socket.socket:
        if self.unix_path is not None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            sock.settimeout(timeout)
            try:
                sock.connect(self.unix_path)
            except OSError:
                sock.close()
                raise
            return sock
        sock = socket.create_connection((self.host, self.port), timeout=timeout)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock

    def __str__(self) -> str:
        return f"unix:{self.unix_path}" if self.unix_path else f"{self.host}:{self.port}"


def stop_datagram_target(address: Address) -> tuple[socket.AddressFamily, Any]:
    """Where a stop datagram goes for a control address: the UDP port of the same number, or the Unix
    datagram socket beside the stream socket (`PATH.stop`)."""
    if address.unix_path is not None:
        return socket.AF_UNIX, address.unix_path + STOP_SOCKET_SUFFIX
    family = socket.AF_INET6 if ":" in address.host else socket.AF_INET
    return family, (address.host, address.port)


def send_stop_datagram(
    address: Address, message: dict[str, Any], timeout_s: float = 0.5, tries: int = 4
) -> dict[str, Any]:
    """Send a stop as a datagram (no connection) and return the daemon's answer; the stop is sent again
    after each `timeout_s` without one (a stop is idempotent). OSError or TimeoutError if none came."""
    family, target = stop_datagram_target(address)
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        if family == socket.AF_UNIX:
            sock.bind("")  # an autobound abstract address, so the daemon can answer
        sock.settimeout(timeout_s)
        data = encode_message(message, MAX_DATAGRAM_BYTES)
        for _ in range(tries):
            sock.sendto(data, target)
            try:
                reply, _ = sock.recvfrom(MAX_DATAGRAM_BYTES)
            except TimeoutError:
                continue
            return decode_body(reply, REPLY_LIMITS)
    raise TimeoutError(f"no answer to the stop datagram sent {tries} times to {target}")


class ControlClient:
    """A blocking request/reply client; `call` raises RequestFailed with the daemon's reason."""

    def __init__(self, address: Address | str, token: str | None = None, timeout: float = 10.0) -> None:
        self.address = Address.parse(address) if isinstance(address, str) else address
        self.token = token
        self.timeout = timeout
        self._sock: socket.socket | None = None
        self._next_id = 0

    def connect(self) -> None:
        self.close()
        self._sock = self.address.connect(self.timeout)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> ControlClient:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send(self, op: str, **args: Any) -> int:
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        self._next_id += 1
        request = {"op": op, "id": self._next_id, **args}
        if self.token is not None and op in TOKEN_OPS:
            request["token"] = self.token
        self._sock.sendall(encode_frame(request))
        return self._next_id

    def _refusal(self) -> str | None:
        """The reason in an error frame the server sent before it hung up, if one is there to read."""
        try:
            reply = self.receive()
        except (OSError, ProtocolError):
            return None
        return str(reply.get("error")) if reply.get("id") is None and reply.get("ok") is False else None

    def receive(self) -> dict[str, Any]:
        if self._sock is None:
            raise ProtocolError("not connected")
        return read_frame(self._sock)

    def call(self, op: str, **args: Any) -> dict[str, Any]:
        try:
            request_id = self.send(op, **args)
        except (BrokenPipeError, ConnectionResetError):
            reason = self._refusal()  # the server hung up first: it may have said why
            if reason is None:
                raise
            raise ServerRefused(reason) from None
        reply = self.receive()
        if reply.get("id") is None and reply.get("ok") is False:
            raise ServerRefused(str(reply.get("error", "refused")))
        if reply.get("id") != request_id:
            raise ProtocolError(f"reply id {reply.get('id')} does not match request {request_id}")
        if not reply.get("ok"):
            raise RequestFailed(str(reply.get("error", "request failed")))
        return reply
