"""Hostile control-channel clients in a process of their own, so they cost the daemon's process no GIL:
the tests of stops (test_control_stops.py) and the bench (bench/control_attacks.py) start it.

    python tests/control_hostile.py --to HOST:PORT --token T subscriber=16 token_idle=16 ...

It opens the connections, prints one JSON line (`{"ready": true, "held": N}`), keeps them, reopening
whatever the server closes, until its stdin closes, then prints its counts as one JSON line. Kinds:
  subscriber    tokenless, `subscribe` at a 10 s interval, never reads
  slow_reader   tokenless, `subscribe` every 10 ms with a 4 KiB receive buffer, never reads
  token_idle    one request with the token, then idle
  half_frame    the first 7 bytes of a frame, and no more
  connect_hold  connects, sends nothing
  status_spam   tokenless `status`, back to back, on one connection
  guesser       `arm` with a wrong token, back to back, a fresh connection each time
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack

HELD = ("subscriber", "slow_reader", "token_idle", "half_frame", "connect_hold")
ACTIVE = ("status_spam", "guesser")
KINDS = HELD + ACTIVE


def frame(message: dict[str, Any]) -> bytes:
    body = msgpack.packb(message, use_bin_type=True)
    return struct.pack(">I", len(body)) + body


def read_reply(sock: socket.socket) -> dict[str, Any]:
    header = sock.recv(4, socket.MSG_WAITALL)
    if len(header) < 4:
        raise ConnectionError("closed")
    body = sock.recv(struct.unpack(">I", header)[0], socket.MSG_WAITALL)
    reply = msgpack.unpackb(body, raw=False)
    assert isinstance(reply, dict)
    return reply


class Hostile:
    """The connections of each kind, kept open (reopened when closed) by one thread; the active kinds
    each run their own thread."""

    def __init__(self, address: tuple[str, int], token: str, kinds: dict[str, int]) -> None:
        self.address, self.token = address, token
        self.counts: dict[str, int] = {}
        self.held: list[tuple[str, socket.socket | None]] = [
            (k, None) for k, n in kinds.items() if k in HELD for _ in range(n)
        ]
        self._stop = threading.Event()
        for i, (kind, _) in enumerate(self.held):
            self.held[i] = (kind, self._open(kind))
        self._threads = [threading.Thread(target=self._keep, daemon=True)]
        for kind, n in kinds.items():
            if kind in ACTIVE:
                self._threads += [
                    threading.Thread(target=getattr(self, f"_{kind}"), daemon=True) for _ in range(n)
                ]
        for t in self._threads:
            t.start()

    def count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    def _connect(self, rcvbuf: int | None = None) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        s.settimeout(10.0)
        s.connect(self.address)
        return s

    def _open(self, kind: str) -> socket.socket | None:
        try:
            s = self._connect(4096 if kind == "slow_reader" else None)
            if kind == "subscriber":
                s.sendall(frame({"op": "subscribe", "id": 1, "interval_s": 10.0}))
            elif kind == "slow_reader":
                s.sendall(frame({"op": "subscribe", "id": 1, "interval_s": 0.01}))
            elif kind == "token_idle":
                s.sendall(frame({"op": "status", "id": 1, "token": self.token}))
                read_reply(s)  # one answer (or the stop reserve's refusal), then nothing more
            elif kind == "half_frame":
                s.sendall(frame({"op": "status", "id": 1})[:7])
            s.setblocking(False)
            self.count(f"opened_{kind}")
            return s
        except (OSError, ValueError):
            self.count(f"open_failed_{kind}")
            return None

    @staticmethod
    def _gone(s: socket.socket | None) -> bool:
        if s is None:
            return True
        try:
            return s.recv(1 << 16, socket.MSG_PEEK) == b""
        except BlockingIOError:
            return False
        except OSError:
            return True

    def _keep(self) -> None:
        while not self._stop.wait(0.2):
            for i, (kind, s) in enumerate(self.held):
                if self._gone(s):
                    if s is not None:
                        s.close()
                        self.count(f"closed_by_server_{kind}")
                    self.held[i] = (kind, self._open(kind))

    def _status_spam(self) -> None:
        while not self._stop.is_set():
            try:
                with self._connect() as s:
                    while not self._stop.is_set():
                        s.sendall(frame({"op": "status", "id": 1}))
                        read_reply(s)
                        self.count("status_answered")
            except (OSError, ValueError):
                self.count("status_spam_reconnect")

    def _guesser(self) -> None:
        n = 0
        while not self._stop.is_set():
            n += 1
            try:
                with self._connect() as s:
                    s.settimeout(0.5)
                    s.sendall(frame({"op": "arm", "id": n, "token": f"guess-{n}"}))
                    reply = read_reply(s)
                    self.count("guess_answered" if not reply.get("ok") else "guess_accepted")
            except (OSError, ValueError):
                self.count("guess_unanswered")  # it waits its turn: give up, try another

    def held_count(self) -> int:
        return sum(s is not None for _, s in self.held)

    def close(self) -> dict[str, Any]:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=30.0)
        for _, s in self.held:
            if s is not None:
                s.close()
        return {"held_at_end": self.held_count(), "counts": self.counts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--to", required=True, help="HOST:PORT")
    ap.add_argument("--token", required=True)
    ap.add_argument("kinds", nargs="+", help="KIND=N")
    args = ap.parse_args()
    host, port = args.to.rsplit(":", 1)
    kinds = {k: int(n) for k, n in (item.split("=") for item in args.kinds)}
    unknown = set(kinds) - set(KINDS)
    if unknown:
        ap.error(f"unknown kinds {sorted(unknown)}; kinds are {list(KINDS)}")
    hostile = Hostile((host, int(port)), args.token, kinds)
    print(json.dumps({"ready": True, "held": hostile.held_count()}), flush=True)
    sys.stdin.read()
    print(json.dumps(hostile.close()), flush=True)


@contextlib.contextmanager
def hostile_process(address: str, token: str, **kinds: int) -> Iterator[dict[str, Any]]:
    """Run the hostile clients in their own process while the block runs; yields a dict that holds the
    ready line, and after the block the process's counts under `result`."""
    proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), "--to", address, "--token", token,
         *[f"{k}={n}" for k, n in kinds.items()]],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdin is not None and proc.stdout is not None
    try:
        info: dict[str, Any] = json.loads(proc.stdout.readline())
        yield info
        proc.stdin.close()
        info["result"] = json.loads(proc.stdout.readline())
        proc.wait(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


if __name__ == "__main__":
    main()
