"""A Foxglove WebSocket client as the Foxglove app is one (the `websockets` package, sdk.v1 subprotocol):
it reads the advertised channels, subscribes to all of them and decodes message data frames. Used by
the live-view tests and bench/live_view.py."""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)


@dataclass
class Received:
    """One message data frame: its channel's topic, log time and decoded JSON."""

    topic: str
    log_time: int
    message: dict[str, Any]


@dataclass
class FoxgloveClient:
    """Connected to a server; `channels` maps a channel id to its advertisement."""

    url: str
    ws: ClientConnection | None = None
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    subscribed: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id
    bytes_received: int = 0
    _next_sub: int = 1
    _connection: Any = None

    def __enter__(self) -> FoxgloveClient:
        self._connection = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=30, max_size=None)
        self.ws = self._connection.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._connection.__exit__(None, None, None)

    def by_topic(self) -> dict[str, dict[str, Any]]:
        return {c["topic"]: c for c in self.channels.values()}

    def _frame(self, timeout_s: float) -> Received | None:
        """Read one frame: advertisements are recorded (and subscribed to), data frames returned."""
        assert self.ws is not None
        frame = self.ws.recv(timeout=timeout_s)
        self.bytes_received += len(frame)
        if isinstance(frame, str):
            op = json.loads(frame)
            if op.get("op") == "advertise":
                fresh = [c for c in op["channels"] if c["id"] not in self.channels]
                self.channels.update({c["id"]: c for c in op["channels"]})
                self._subscribe([c["id"] for c in fresh])
            elif op.get("op") == "unadvertise":
                for cid in op["channelIds"]:
                    self.channels.pop(cid, None)
            return None
        opcode, sub, log_time = _HEADER.unpack_from(frame)
        if opcode != MESSAGE_DATA or sub not in self.subscribed:
            return None
        channel = self.channels.get(self.subscribed[sub])
        if channel is None:
            return None
        return Received(channel["topic"], log_time, json.loads(frame[_HEADER.size :]))

    def _subscribe(self, channel_ids: list[int]) -> None:
        assert self.ws is not None
        if not channel_ids:
            return
        subs = []
        for cid in channel_ids:
            self.subscribed[self._next_sub] = cid
            subs.append({"id": self._next_sub, "channelId": cid})
            self._next_sub += 1
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def collect(self, until: Callable[[list[Received]], bool], timeout_s: float) -> list[Received]:
        """Messages received until `until(messages)` holds; AssertionError after `timeout_s`."""
        out: list[Received] = []
        end = time.monotonic() + timeout_s
        while not until(out):
            left = end - time.monotonic()
            if left <= 0:
                topics = sorted({m.topic for m in out})
                raise AssertionError(f"not within {timeout_s:g} s: {len(out)} messages on {topics}")
            try:
                got = self._frame(min(left, 1.0))
            except TimeoutError:
                continue
            if got is not None:
                out.append(got)
        return out
