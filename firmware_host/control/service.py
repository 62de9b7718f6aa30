"""The control channel's requests, answered in the control process, never in the daemon's.

Everything that can be slow or large happens here: the token check, chunk CRCs, whole-file hashing,
the decoded-size bound, full verification (`load_policy`, in a memory-limited worker process that is
killed when it runs late: `verifier`), the crash-safe store. Reads, stops and
arming are answered on the server's thread through the link; store work runs on one worker thread,
one job at a time, so an e-stop never waits behind an upload. The daemon's process is sent only
small messages ("activate <sha>" once the file is verified and stored).
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import hmac
import logging
import math
import os
import queue
import socket
import threading
import time
import zlib
from collections.abc import Callable
from typing import Any

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.control.bounded import DecodeLimits, DecodeRefused, bounded_unpackb
from spinal.firmware_host.control.calls import LinkCalls
from spinal.firmware_host.control.protocol import (
    CHUNK_BYTES,
    MAX_POLICY_BYTES,
    OPS,
    TOKEN_OPS,
)
from spinal.firmware_host.control.server import DEFAULT_LIMITS, ControlServer, Request, ServerLimits
from spinal.firmware_host.control.verifier import Verifier
from spinal.firmware_host.policy_loader import PolicyRejected
from spinal.firmware_host.policy_store import PolicyStore, StoreError, check_sha
from spinal.firmware_host.rig import RigSpec
from spinal.policies.bundle import BundleError, Manifest, unpack_bundle

log = logging.getLogger(__name__)

# A policy file decodes within these before anything else looks at it: msgpack "bombs" (millions of
# tiny containers) are refused at the 16385th container instead of allocating gigabytes.
POLICY_LIMITS = DecodeLimits(
    max_bin_len=MAX_POLICY_BYTES,
    max_str_len=64 * 1024,
    max_array_len=4096,
    max_map_len=1024,
    max_containers=16384,
)
UPLOADS_KEPT = 4
UPLOAD_MAX_AGE_S = 3600.0
STATUS_CACHE_S = 0.05
TELEMETRY_CACHE_S = 0.01
SUBSCRIBE_INTERVAL_S = (0.01, 10.0)
DAEMON_CALL_TIMEOUT_S = 15.0
MAX_ID_CHARS = 64
RESTORE_WAIT_S = 120.0  # a bound on waiting for the loop's first tick (a loaded machine is slow)
STOP_RANK = {"estop": 2, "disarm": 1}  # stops are served before anything else, e-stops first
_REFUSALS = (PolicyRejected, StoreError, BundleError, DecodeRefused, ValueError, TimeoutError)


class RigRefused(ValueError):
    """A request that names no rig, or one this daemon does not drive, where it must name one."""


Reply = Callable[[dict[str, Any]], None]


class DaemonRefused(RuntimeError):
    """The daemon's side refused or failed a request; the message is its reason."""


def check_policy_bytes(data: bytes) -> None:
    """Refuse a policy file that is too large, or that would decode into more than POLICY_LIMITS."""
    if len(data) > MAX_POLICY_BYTES:
        raise PolicyRejected(f"policy file is {len(data)} bytes, over the {MAX_POLICY_BYTES} limit")
    try:
        bounded_unpackb(data, POLICY_LIMITS)
    except DecodeRefused as exc:
        raise PolicyRejected(f"not a msgpack policy file within the decode limits: {exc}") from None


def _daemon_fields(reply: dict[str, Any]) -> dict[str, Any]:
    """A link reply's result fields, or DaemonRefused with its reason."""
    if not reply.get("ok"):
        raise DaemonRefused(str(reply.get("error") or "the daemon refused"))
    return {k: v for k, v in reply.items() if k not in ("re", "ok")}


class _Cached:
    """One daemon query shared by every client: asked at most every `max_age_s` (and once after each
    change a client made, so a client reads its own change), concurrent askers sharing one answer."""

    def __init__(self, calls: LinkCalls, request: dict[str, Any], max_age_s: float) -> None:
        self._calls = calls
        self._request = request
        self._max_age = max_age_s
        self._value: dict[str, Any] | None = None
        self._value_generation = -1
        self._at = -math.inf
        self._generation = 0
        self._asking: dict[int, list[Reply]] = {}

    def changed(self) -> None:
        """A request changed what this shows (any thread)."""
        self._generation += 1

    def get(self, callback: Reply) -> None:
        generation = self._generation
        fresh = time.monotonic() - self._at < self._max_age
        if self._value is not None and self._value_generation == generation and fresh:
            callback(self._value)
            return
        waiting = self._asking.get(generation)
        if waiting is not None:
            waiting.append(callback)
            return
        self._asking[generation] = [callback]
        self._calls.request(self._request, lambda reply: self._arrived(generation, reply))

    def _arrived(self, generation: int, reply: dict[str, Any]) -> None:
        if reply.get("ok") and generation >= self._value_generation:
            self._value, self._value_generation, self._at = reply, generation, time.monotonic()
        for callback in self._asking.pop(generation, []):
            callback(reply)


class _Stop:
    """One kind of stop (of one rig, or of all): a stop that arrives while one is in flight joins it
    (the one in flight reaches the loop after it arrived), so a flood of stops reaches the daemon one at
    a time; the daemon's bridge answers a repeat from the last one while the rigs are still stopped."""

    def __init__(self, calls: LinkCalls) -> None:
        self._calls = calls
        self._waiting: list[Reply] | None = None

    def ask(self, message: dict[str, Any], callback: Reply) -> None:
        if self._waiting is not None:
            self._waiting.append(callback)
            return
        self._waiting = [callback]
        self._calls.request(message, self._arrived)

    def _arrived(self, reply: dict[str, Any]) -> None:
        waiting, self._waiting = self._waiting or [], None
        for callback in waiting:
            callback(reply)


class ControlService:
    """Request handlers for one daemon; `on_request` is what the server calls for each frame."""

    def __init__(
        self,
        listeners: list[socket.socket],
        calls: LinkCalls,
        store: PolicyStore,
        config: DaemonConfig,
        token: str,
        limits: ServerLimits = DEFAULT_LIMITS,
        verifier: Verifier | None = None,
    ) -> None:
        self.calls = calls
        self.store = store
        self.config = config
        self._token = token.encode()
        self._uploads: collections.OrderedDict[str, int] = collections.OrderedDict()
        self._manifests: dict[str, dict[str, Any]] = {}
        self._status = _Cached(calls, {"op": "status"}, STATUS_CACHE_S)
        self._telemetry = {
            r.name: _Cached(calls, {"op": "telemetry", "rig": r.name}, TELEMETRY_CACHE_S) for r in config.rigs
        }
        self._stops: dict[tuple[str, str | None], _Stop] = {}
        self._jobs: queue.SimpleQueue[tuple[float, str, dict[str, Any], Reply] | None] = queue.SimpleQueue()
        self.server = ControlServer(listeners, self.on_request, self.authenticates, limits, urgent=_stop_rank)
        self._worker = threading.Thread(target=self._work, name="control-store", daemon=True)
        self.verifier = verifier or Verifier(config)
        store.prune_uploads(keep=UPLOADS_KEPT, max_age_s=UPLOAD_MAX_AGE_S, max_bytes=MAX_POLICY_BYTES)

    def start(self) -> None:
        self.verifier.start()
        self._jobs.put((math.inf, "restore_shadows", {}, lambda answer: None))
        self._worker.start()

    def stop(self) -> None:
        self._jobs.put(None)
        self._worker.join(timeout=DAEMON_CALL_TIMEOUT_S)
        self.verifier.close()

    def authenticates(self, message: dict[str, Any]) -> bool:
        token = message.get("token")
        return isinstance(token, str) and hmac.compare_digest(token.encode(), self._token)

    # -- dispatch (server's thread) ---------------------------------------------------------------

    def on_request(self, request: Request) -> None:
        message = request.message
        op, request_id = message.get("op"), message.get("id")
        if not (request_id is None or _small_id(request_id)):
            request_id = None

        def reply(fields: dict[str, Any]) -> None:
            self.server.reply(request.conn_id, request.seq, {"id": request_id, **fields})

        if not isinstance(op, str) or op not in OPS:
            reply({"ok": False, "error": f"unknown op {op!r}; ops are {sorted(OPS)}"})
        elif op in TOKEN_OPS and not self.authenticates(message):
            reply({"ok": False, "error": f"refused: {op} needs the daemon's control token"})
        elif op == "status":
            self._status.get(lambda r: reply(self._status_reply(r)))
        elif op in ("arm", "disarm", "estop", "subscribe"):
            try:
                rig = None if op == "estop" else self._rig(message.get("rig"))
                if op == "subscribe":
                    rig = self._only(rig)
            except RigRefused as exc:
                reply({"ok": False, "error": str(exc)})
                return
            name = rig.name if rig is not None else None
            if op == "arm":
                self.calls.request({"op": "arm", "rig": name}, lambda r: self._changed_then(reply, _relay(r)))
            elif op == "subscribe":
                self._subscribe(request, request_id, reply, rig)  # type: ignore[arg-type]
            else:
                cause = message.get("cause")
                link_message = {"op": op, "rig": name, "cause": cause if isinstance(cause, str) else ""}
                stop = self._stops.setdefault((op, name), _Stop(self.calls))
                stop.ask(link_message, lambda r: self._changed_then(reply, _relay(r)))
        else:
            self._jobs.put((time.monotonic(), op, message, reply))

    # -- rigs ---------------------------------------------------------------------------------------

    def _rig(self, named: Any) -> RigSpec | None:
        """The rig a request names (by name, or by kind), or None when it names none."""
        if named is None:
            return None
        rigs = self.config.rigs
        for spec in rigs:
            if spec.name == named:
                return spec
        for spec in rigs:
            if spec.kind == named:
                return spec
        raise RigRefused(f"no rig {named!r}; rigs are {[r.name for r in rigs]}")

    def _only(self, rig: RigSpec | None) -> RigSpec:
        """The rig named, or the only one; RigRefused when there are several and none is named."""
        if rig is not None:
            return rig
        if len(self.config.rigs) != 1:
            raise RigRefused(
                f"name a rig (rig = NAME): this daemon drives {[r.name for r in self.config.rigs]}"
            )
        return self.config.rigs[0]

    def _rig_for_policy(self, sha: str) -> RigSpec:
        kind = self.store.kind_of(sha)
        spec = self.config.rig_for_kind(kind)
        if spec is None:
            raise PolicyRejected(
                f"policy is for rig {kind!r}; "
                f"this daemon drives {[(r.name, r.kind) for r in self.config.rigs]}"
            )
        return spec

    def _changed_then(self, reply: Reply, fields: dict[str, Any]) -> None:
        """Answer a request that changed the daemon's state: the next status shows the change."""
        self._status.changed()
        reply(fields)

    def _status_reply(self, reply: dict[str, Any]) -> dict[str, Any]:
        """The daemon's status with each rig's rollback target, which only this process's store knows."""
        if not reply.get("ok"):
            return {"ok": False, "error": str(reply.get("error"))}
        status = dict(reply.get("status", {}))
        rigs = {}
        for name, view in (status.get("rigs") or {}).items():
            kind = view.get("kind") if isinstance(view, dict) else None
            previous = self.store.previous(kind) if isinstance(kind, str) else None
            rigs[name] = {**view, "previous": previous} if isinstance(view, dict) else view
        status["rigs"] = rigs
        first = self.config.rigs[0]
        control = {"daemon_pid": os.getppid(), "control_pid": os.getpid(), **self.server.counters()}
        return {"ok": True, **status, "previous": self.store.previous(first.kind), "control": control}

    def _subscribe(self, request: Request, request_id: Any, reply: Reply, rig: RigSpec) -> None:
        """Telemetry rows every `interval_s` until the client goes away or the daemon stops."""
        interval = request.message.get("interval_s", 0.1)
        if isinstance(interval, bool) or not isinstance(interval, int | float) or not math.isfinite(interval):
            lo, hi = SUBSCRIBE_INTERVAL_S
            reply(
                {
                    "ok": False,
                    "error": f"subscribe interval_s must be a number of seconds in {lo}..{hi}, "
                    f"got {interval!r}",
                }
            )
            return
        interval = min(max(float(interval), SUBSCRIBE_INTERVAL_S[0]), SUBSCRIBE_INTERVAL_S[1])
        reply({"ok": True, "subscribed": True, "interval_s": interval, "rig": rig.name})
        conn_id = request.conn_id
        self.server.set_streaming(conn_id)
        telemetry = self._telemetry[rig.name]

        def due() -> None:
            if self.server.is_open(conn_id):
                telemetry.get(send)

        def send(r: dict[str, Any]) -> None:
            if not r.get("ok"):
                self.server.push(conn_id, {"id": request_id, "ok": False, "error": str(r.get("error"))})
                return
            row = r.get("row") or {}
            alive = not row or self.server.push(
                conn_id, {"id": request_id, "ok": True, "event": "telemetry", **row}
            )
            if r.get("finished"):
                self.server.push(conn_id, {"id": request_id, "ok": True, "event": "end"})
            elif alive:
                self.server.call_later(interval, due)

        self.server.call_later(interval, due)

    # -- the store worker -------------------------------------------------------------------------

    def _work(self) -> None:
        deadline_s = self.server.limits.request_deadline_s
        while True:
            job = self._jobs.get()
            if job is None:
                return
            queued, op, message, reply = job
            if op == "restore_shadows":
                self._restore_shadows()
                continue
            if time.monotonic() - queued > deadline_s:
                continue  # the server has already told its client it timed out
            try:
                answer = {"ok": True, **getattr(self, f"op_{op}")(message)}
            except (*_REFUSALS, DaemonRefused) as exc:
                answer = {"ok": False, "error": str(exc) or type(exc).__name__}
            except Exception as exc:  # malformed arguments of any other kind: refuse, keep serving
                log.exception("control request %r failed", op)
                answer = {"ok": False, "error": f"{op} failed: {type(exc).__name__}: {exc}"}
            if op in TOKEN_OPS:
                self._status.changed()
            reply(answer)

    def _restore_shadows(self) -> None:
        """After a restart, each rig's shadow in the store runs again beside its active policy (once the
        loop ticks: the swap happens at a tick boundary)."""
        shadows = [(rig, self.store.shadow(rig.kind)) for rig in self.config.rigs]
        if not any(sha for _, sha in shadows):
            return
        end = time.monotonic() + RESTORE_WAIT_S
        with contextlib.suppress(*_REFUSALS, DaemonRefused):
            while self._daemon({"op": "status"})["status"].get("tick", 0) == 0 and time.monotonic() < end:
                time.sleep(0.1)
        for rig, sha in shadows:
            if sha is None:
                continue
            try:
                self._daemon({"op": "shadow", "sha256": sha})
            except (*_REFUSALS, DaemonRefused) as exc:
                log.error("%s: the stored shadow %s does not run: %s", rig.name, sha[:12], exc)
            else:
                log.info("%s: the stored shadow %s runs again", rig.name, sha[:12])
        self._status.changed()

    def _daemon(self, message: dict[str, Any]) -> dict[str, Any]:
        return _daemon_fields(self.calls.call(message, DAEMON_CALL_TIMEOUT_S))

    def _describe(self, sha: str) -> dict[str, Any]:
        """Name, version and kind of a stored policy, decoded once per file (files never change)."""
        entry = self._manifests.get(sha)
        if entry is None:
            try:
                m = unpack_bundle(self.store.get(sha)).manifest  # stored files were verified
                entry = self._entry(sha, m)
            except (BundleError, StoreError) as exc:
                entry = {"sha256": sha, "error": str(exc)}
            self._manifests[sha] = entry
        return entry

    def _entry(self, sha: str, m: Manifest) -> dict[str, Any]:
        """A stored policy as `list` shows it: `rig` is this daemon's rig of its kind (None if none)."""
        spec = self.config.rig_for_kind(m.rig)
        return {
            "sha256": sha,
            "name": m.name,
            "version": m.version,
            "kind": m.kind,
            "rig": spec.name if spec is not None else None,
            "rig_kind": m.rig,
        }

    def op_list(self, message: dict[str, Any]) -> dict[str, Any]:
        """Every stored policy, and for each rig its active, rollback and shadow policies (the first
        rig's also at top level, all of a one-rig daemon)."""
        store = self.store
        rigs = {
            r.name: {
                "kind": r.kind,
                "active": store.active(r.kind),
                "previous": store.previous(r.kind),
                "shadow": store.shadow(r.kind),
            }
            for r in self.config.rigs
        }
        first = rigs[self.config.rigs[0].name]
        return {
            "policies": [self._describe(sha) for sha in store.list()],
            **{k: first[k] for k in ("active", "previous", "shadow")},
            "rigs": rigs,
        }

    def op_upload_begin(self, message: dict[str, Any]) -> dict[str, Any]:
        size = message.get("size")
        upload_id = check_sha(message.get("sha256"))  # type: ignore[arg-type]
        if isinstance(size, bool) or not isinstance(size, int) or size <= 0:
            raise ValueError(f"upload size must be a positive integer, got {size!r}")
        if size > MAX_POLICY_BYTES:
            raise ValueError(f"policy file is {size} bytes, over the {MAX_POLICY_BYTES} limit")
        self.store.prune_uploads(keep=UPLOADS_KEPT, max_age_s=UPLOAD_MAX_AGE_S, max_bytes=MAX_POLICY_BYTES)
        self._uploads.pop(upload_id, None)
        self._uploads[upload_id] = size
        while len(self._uploads) > UPLOADS_KEPT:  # the oldest upload begun makes room
            stale, _ = self._uploads.popitem(last=False)
            self.store.upload_discard(stale)
        if self.store.has(upload_id):  # already stored (e.g. a commit whose reply was lost): skip to commit
            return {"upload_id": upload_id, "offset": size, "chunk_size": CHUNK_BYTES, "stored": True}
        offset = self.store.upload_offset(upload_id)
        if offset > size:
            self.store.upload_discard(upload_id)
            offset = 0
        return {"upload_id": upload_id, "offset": offset, "chunk_size": CHUNK_BYTES}

    def op_upload_chunk(self, message: dict[str, Any]) -> dict[str, Any]:
        upload_id = check_sha(message.get("upload_id"))  # type: ignore[arg-type]
        size = self._uploads.get(upload_id)
        if size is None:
            raise StoreError(f"no upload {upload_id[:12]}… begun on this daemon: send upload_begin first")
        data, offset, crc = message.get("data"), message.get("offset"), message.get("crc32")
        if not isinstance(data, bytes) or isinstance(offset, bool) or not isinstance(offset, int):
            raise ValueError("upload_chunk needs bytes data and an integer offset")
        if isinstance(crc, bool) or not isinstance(crc, int) or zlib.crc32(data) != crc:
            raise ValueError(f"chunk CRC mismatch at offset {offset}: resend it")
        if offset < 0 or offset + len(data) > size:
            raise ValueError(f"chunk at {offset}..{offset + len(data)} is outside the announced size {size}")
        return {"offset": self.store.upload_append(upload_id, offset, data)}

    def op_upload_commit(self, message: dict[str, Any]) -> dict[str, Any]:
        upload_id = check_sha(message.get("upload_id"))  # type: ignore[arg-type]
        activate, shadow = _flag(message, "activate"), _flag(message, "shadow")
        if activate and shadow:
            raise ValueError("a policy can be activated or shadowed, not both")
        if self.store.has(upload_id) and self.store.upload_offset(upload_id) == 0:
            data = self.store.get(upload_id)  # committed before: verify again and do what is asked
        else:
            data = self.store.upload_bytes(upload_id)
        digest = hashlib.sha256(data).hexdigest()
        try:
            if digest != upload_id:
                raise ValueError(
                    f"upload does not match its announced SHA-256: received {len(data)} bytes hashing to "
                    f"{digest[:12]}…; start again"
                )
            check_policy_bytes(data)
            verified = self.verifier.verify(data)
            m = unpack_bundle(data).manifest  # within the decode limits just checked
        finally:
            self.store.upload_discard(upload_id)
            self._uploads.pop(upload_id, None)
        self.store.put(digest, data)
        self._manifests[digest] = self._entry(digest, m)
        result: dict[str, Any] = {**verified.describe, "activated": False, "shadowed": False}
        if activate:
            result["tick"] = self._activate(digest)["tick"]
            result["activated"] = True
        elif shadow:
            result["tick"] = self._shadow(digest)["tick"]
            result["shadowed"] = True
        return result

    def _shadow(self, sha256: str) -> dict[str, Any]:
        """Start a shadow beside its rig's active policy, in the loop and in the store alike."""
        fields = self._daemon({"op": "shadow", "sha256": sha256})
        self.store.set_shadow(sha256)
        return fields

    def _shadow_off(self, rig: RigSpec) -> dict[str, Any]:
        fields = self._daemon({"op": "shadow", "sha256": None, "rig": rig.name})
        self.store.clear_shadow(rig.kind)
        return fields

    def _activate(self, sha256: str, *, rollback: bool = False) -> dict[str, Any]:
        """Swap it in on its rig, record it as active (or as rolled back to), and stop it shadowing itself."""
        rig = self._rig_for_policy(sha256)
        fields = self._daemon({"op": "activate", "sha256": sha256})
        if rollback:
            self.store.rollback(rig.kind)
        else:
            self.store.set_active(sha256)
        if self.store.shadow(rig.kind) == sha256:
            self._shadow_off(rig)
        return fields

    def op_activate(self, message: dict[str, Any]) -> dict[str, Any]:
        return self._activate(self.store.resolve(message.get("sha256")))  # type: ignore[arg-type]

    def op_shadow(self, message: dict[str, Any]) -> dict[str, Any]:
        sha = message.get("sha256")
        if sha is None:
            return {**self._shadow_off(self._only(self._rig(message.get("rig")))), "shadow": None}
        sha = self.store.resolve(sha)  # type: ignore[arg-type]
        rig, named = self._rig_for_policy(sha), self._rig(message.get("rig"))
        if named is not None and named is not rig:
            raise RigRefused(f"policy {sha[:12]}… is for rig {rig.name}, not {named.name}")
        return self._shadow(sha)

    def op_rollback(self, message: dict[str, Any]) -> dict[str, Any]:
        rig = self._only(self._rig(message.get("rig")))
        previous = self.store.previous(rig.kind)
        if previous is None:
            raise StoreError(f"nothing to roll back to: no previous policy for rig {rig.name}")
        return self._activate(previous, rollback=True)


def _stop_rank(message: dict[str, Any]) -> int:
    op = message.get("op")
    return STOP_RANK.get(op, 0) if isinstance(op, str) else 0


def _relay(reply: dict[str, Any]) -> dict[str, Any]:
    """A link reply as a client reply."""
    if not reply.get("ok"):
        return {"ok": False, "error": str(reply.get("error"))}
    return {k: v for k, v in reply.items() if k != "re"}


def _flag(message: dict[str, Any], key: str) -> bool:
    value = message.get(key)
    if value is not None and not isinstance(value, bool):
        raise ValueError(f"upload_commit {key} must be true or false, got {value!r}")
    return bool(value)


def _small_id(value: Any) -> bool:
    """A request id the reply can echo: an integer (msgpack keeps it in 64 bits) or a short string."""
    if isinstance(value, bool):
        return False
    return isinstance(value, int) or (isinstance(value, str) and len(value) <= MAX_ID_CHARS)
