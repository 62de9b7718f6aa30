"""The daemon's policy store: verified files by SHA-256; for each rig kind, which one is active, the
history for rollback and which runs in shadow; and partial uploads that survive a dropped connection.

Layout under the root: `blobs/<sha256>.spol`, `state.msgpack` and `uploads/<sha256>.part`. The state
is `{"version": 2, "rigs": {KIND: {"active", "history", "shadow"}}}`, one entry per rig kind (a
policy's manifest names its kind, and a daemon hosts at most one rig of each), so a daemon driving the
finger and the FES elbow keeps an active policy and a rollback history for each. A state file from
before (`{active, history, shadow}`, version 1) is read as well, each policy sorted to the kind its
manifest names, and is written as version 2 at the next change.

Every blob read is checked against the SHA-256 it is stored under (`read_blob`): a policy file swapped
for another, valid one is refused naming it, never run under the other's name. Every file that
matters is written to a temporary name, fsynced, renamed over the old one and the
directory fsynced, and a blob is always complete before the state names it, so a kill -9 at any
instant leaves the previous state readable and the previous policy runnable. Partial uploads are
bounded: `prune_uploads` keeps the newest few and drops those left alone too long.
"""

from __future__ import annotations

import hashlib
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from spinal.policies.bundle import BundleError, atomic_write, unpack_bundle

_SHA = re.compile(r"[0-9a-f]{64}")
_HEX = re.compile(r"[0-9a-f]+")
_KIND = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")
STATE_FILE = "state.msgpack"
STATE_VERSION = 2
HISTORY_LIMIT = 16
MIN_PREFIX = 8


class StoreError(RuntimeError):
    """The store cannot do what was asked (unknown policy, bad upload id, out-of-order chunk), or its
    files are damaged (the message names the file)."""


@dataclass
class RigState:
    """For one rig kind: the stored policy that runs, those that ran before it (most recent last), and
    the one that runs in shadow."""

    active: str | None = None
    history: list[str] = field(default_factory=list)
    shadow: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"active": self.active, "history": self.history[-HISTORY_LIMIT:], "shadow": self.shadow}


@dataclass
class StoreState:
    """Every rig kind's state, by kind."""

    rigs: dict[str, RigState] = field(default_factory=dict)

    def rig(self, kind: str) -> RigState:
        """This kind's state (an empty one, not yet recorded, for a kind the store has not seen)."""
        return self.rigs.get(kind) or RigState()


def check_sha(sha256: str) -> str:
    """`sha256` itself when it is 64 lowercase hex digits and nothing else (no trailing newline)."""
    if not isinstance(sha256, str) or not _SHA.fullmatch(sha256):
        raise StoreError(f"not a SHA-256 hex digest: {sha256!r}")
    return sha256


def blob_path(root: Path, sha256: str) -> Path:
    return root / "blobs" / f"{check_sha(sha256)}.spol"


def read_blob(root: Path, sha256: str) -> bytes:
    """A stored policy's bytes, checked against the SHA-256 it is stored under: a file swapped for
    another (valid) one, or damaged, is refused naming it, never loaded as the policy asked for."""
    path = blob_path(root, sha256)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise StoreError(f"no stored policy {sha256[:12]}…") from None
    except OSError as exc:
        raise StoreError(f"stored policy {path}: cannot read it ({exc.strerror or exc})") from None
    actual = hashlib.sha256(data).hexdigest()
    if actual != sha256:
        try:
            unpack_bundle(data)
        except BundleError as exc:  # not a policy file at all: say that, it is the more telling
            raise StoreError(f"stored policy {path} is damaged: {exc}") from None
        raise StoreError(
            f"stored policy {path} is another policy file: it hashes to {actual[:12]}…, not to the "
            f"{sha256[:12]}… it is stored under: the store is damaged (restore the file, or activate "
            "another policy)"
        )
    return data


def blob_kind(root: Path, sha256: str) -> str:
    """The rig kind a stored policy's manifest names; StoreError naming the blob if it cannot tell."""
    data = read_blob(root, sha256)
    try:
        return unpack_bundle(data).manifest.rig
    except BundleError as exc:
        raise StoreError(f"stored policy {blob_path(root, sha256)} is damaged: {exc}") from None


# -- reading the state file (read only: `spinal config check` and start-up checks use it too) ------


def _sha_field(state: Path, name: str, value: Any) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not _SHA.fullmatch(value):
        raise StoreError(f"policy store state {state}: {name} = {value!r} is not a SHA-256 hex digest")
    return value


def _rig_state(state: Path, where: str, raw: Any) -> RigState:
    """One `{active, history, shadow}` map, checked field by field."""
    if not isinstance(raw, dict):
        raise StoreError(
            f"policy store state {state}: {where or 'the file'} holds a {type(raw).__name__}, "
            "not a map of active, history, shadow"
        )
    prefix = f"{where}." if where else ""
    unknown = sorted(str(k) for k in set(raw) - {"active", "history", "shadow"})
    if unknown:
        raise StoreError(f"policy store state {state}: unknown fields {[prefix + k for k in unknown]}")
    history = raw.get("history", [])
    if not isinstance(history, list):
        raise StoreError(f"policy store state {state}: {prefix}history = {history!r} is not a list")
    past = []
    for i, h in enumerate(history):
        if not isinstance(h, str) or not _SHA.fullmatch(h):
            raise StoreError(
                f"policy store state {state}: {prefix}history[{i}] = {h!r} is not a SHA-256 hex digest"
            )
        past.append(h)
    return RigState(
        _sha_field(state, f"{prefix}active", raw.get("active")),
        past,
        _sha_field(state, f"{prefix}shadow", raw.get("shadow")),
    )


def _named(rs: RigState, where: str) -> list[tuple[str, str]]:
    prefix = f"{where}." if where else ""
    out = [(f"{prefix}history[{i}]", s) for i, s in enumerate(rs.history)]
    out += [(f"{prefix}{k}", s) for k, s in (("active", rs.active), ("shadow", rs.shadow)) if s is not None]
    return out


def _by_kind(root: Path, state: Path, old: RigState) -> dict[str, RigState]:
    """A version-1 state sorted by the kind each policy's manifest names: per kind, the last one made
    active is active and the ones before it are its history."""
    rigs: dict[str, RigState] = {}
    for name, sha in _named(old, ""):
        try:
            kind = blob_kind(root, sha)
        except StoreError as exc:
            raise StoreError(
                f"policy store state {state}: {name} names {blob_path(root, sha)}: {exc}"
            ) from None
        rs = rigs.setdefault(kind, RigState())
        if name == "shadow":
            rs.shadow = sha
            continue
        if rs.active is not None and rs.active != sha:
            rs.history.append(rs.active)
        rs.active = sha
    return rigs


def read_state(root: Path) -> StoreState:
    """The store's state as its file says (empty when there is none yet), changing nothing on disk;
    StoreError naming the file and the field when the file is damaged or names a missing blob."""
    state = root / STATE_FILE
    if not state.exists():
        return StoreState()
    try:
        raw = msgpack.unpackb(state.read_bytes(), raw=False)
    except OSError as exc:
        raise StoreError(f"policy store state {state}: cannot read it ({exc.strerror or exc})") from None
    except Exception as exc:  # msgpack raises several unrelated types for damaged bytes
        raise StoreError(f"policy store state {state}: not a msgpack file ({type(exc).__name__})") from None
    if isinstance(raw, dict) and "version" in raw:
        if raw.get("version") != STATE_VERSION or set(raw) != {"version", "rigs"}:
            raise StoreError(
                f"policy store state {state}: version {raw.get('version')!r} with fields {sorted(raw)}; "
                f"this reads version {STATE_VERSION} ({{version, rigs}}) and the older "
                "{active, history, shadow}"
            )
        kinds = raw["rigs"]
        if not isinstance(kinds, dict):
            raise StoreError(f"policy store state {state}: rigs = {kinds!r} is not a map of rig kinds")
        rigs = {}
        for kind, entry in kinds.items():
            if not isinstance(kind, str) or not _KIND.fullmatch(kind):
                raise StoreError(f"policy store state {state}: rig kind {kind!r} is not a rig kind's name")
            rigs[kind] = _rig_state(state, f"rigs.{kind}", entry)
    else:
        rigs = {"": _rig_state(state, "", raw)}
    for kind, rs in rigs.items():
        for name, sha in _named(rs, f"rigs.{kind}" if kind else ""):
            blob = blob_path(root, sha)
            if not blob.is_file():
                raise StoreError(f"policy store state {state}: {name} names {blob}, which is missing")
    if "" in rigs:
        rigs = _by_kind(root, state, rigs[""])
    return StoreState(rigs)


class PolicyStore:
    """Policies on disk; only verified bytes are ever `put` (the daemon verifies before it stores)."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.blobs = self.root / "blobs"
        self.uploads = self.root / "uploads"
        self.state = read_state(self.root)  # before creating anything: a damaged store stays as it was
        for d in (self.root, self.blobs, self.uploads):
            d.mkdir(parents=True, exist_ok=True)
        self._state_path = self.root / STATE_FILE
        for stray in [*self.root.glob(".*.tmp"), *self.blobs.glob(".*.tmp")]:
            stray.unlink(missing_ok=True)
        self._kinds: dict[str, str] = {}

    def _write_state(self) -> None:
        rigs = {kind: rs.as_dict() for kind, rs in sorted(self.state.rigs.items())}
        doc = {"version": STATE_VERSION, "rigs": rigs}
        atomic_write(self._state_path, msgpack.packb(doc, use_bin_type=True))

    def blob_path(self, sha256: str) -> Path:
        return blob_path(self.root, sha256)

    def has(self, sha256: str) -> bool:
        return self.blob_path(sha256).exists()

    def put(self, sha256: str, data: bytes) -> None:
        """Store verified bytes under their hash (a no-op when already stored)."""
        path = self.blob_path(sha256)
        if not path.exists():
            atomic_write(path, data)

    def get(self, sha256: str) -> bytes:
        """The stored bytes, only if they still hash to `sha256` (StoreError naming the file if not)."""
        return read_blob(self.root, sha256)

    def list(self) -> list[str]:
        return sorted(p.stem for p in self.blobs.glob("*.spol") if _SHA.fullmatch(p.stem))

    def kind_of(self, sha256: str) -> str:
        """The rig kind a stored policy is for (read once per file: stored files never change)."""
        kind = self._kinds.get(sha256)
        if kind is None:
            kind = self._kinds[sha256] = blob_kind(self.root, sha256)
        return kind

    def resolve(self, prefix: str) -> str:
        """The one stored policy whose SHA-256 starts with `prefix` (at least MIN_PREFIX hex digits)."""
        if not isinstance(prefix, str) or not _HEX.fullmatch(prefix.lower()) or len(prefix) > 64:
            raise StoreError(f"not a SHA-256 or a prefix of one: {prefix!r}")
        prefix = prefix.lower()
        if len(prefix) == 64:
            if not self.has(prefix):
                raise StoreError(f"no stored policy {prefix[:12]}…")
            return prefix
        if len(prefix) < MIN_PREFIX:
            raise StoreError(f"SHA-256 prefix {prefix!r} is too short: give at least {MIN_PREFIX} hex digits")
        matches = [sha for sha in self.list() if sha.startswith(prefix)]
        if not matches:
            raise StoreError(f"no stored policy {prefix[:12]}…")
        if len(matches) > 1:
            shown = ", ".join(m[:16] for m in matches[:4])
            raise StoreError(
                f"SHA-256 prefix {prefix} is ambiguous: {len(matches)} stored policies match ({shown}…)"
            )
        return matches[0]

    # -- per rig kind -----------------------------------------------------------------------------

    def active(self, kind: str) -> str | None:
        return self.state.rig(kind).active

    def previous(self, kind: str) -> str | None:
        history = self.state.rig(kind).history
        return history[-1] if history else None

    def shadow(self, kind: str) -> str | None:
        return self.state.rig(kind).shadow

    def set_active(self, sha256: str) -> str:
        """Make `sha256` active for the rig kind its manifest names (returned); the one it replaces goes
        on that kind's rollback history."""
        if not self.has(sha256):
            raise StoreError(f"no stored policy {sha256[:12]}…")
        kind = self.kind_of(sha256)
        rs = self.state.rigs.setdefault(kind, RigState())
        if rs.active is not None and rs.active != sha256:
            rs.history.append(rs.active)
            del rs.history[:-HISTORY_LIMIT]
        rs.active = sha256
        self._write_state()
        return kind

    def rollback(self, kind: str) -> str:
        """Re-activate the kind's previous policy (popping it off its history)."""
        rs = self.state.rigs.get(kind)
        if rs is None or not rs.history:
            raise StoreError(f"nothing to roll back to: no previous {kind} policy")
        rs.active = rs.history.pop()
        self._write_state()
        return rs.active

    def set_shadow(self, sha256: str) -> str:
        """Run `sha256` in shadow for the rig kind its manifest names (returned)."""
        if not self.has(sha256):
            raise StoreError(f"no stored policy {sha256[:12]}…")
        kind = self.kind_of(sha256)
        self.state.rigs.setdefault(kind, RigState()).shadow = sha256
        self._write_state()
        return kind

    def clear_shadow(self, kind: str) -> None:
        rs = self.state.rigs.get(kind)
        if rs is not None and rs.shadow is not None:
            rs.shadow = None
            self._write_state()

    # -- uploads ----------------------------------------------------------------------------------

    def _part(self, upload_id: str) -> Path:
        return self.uploads / f"{check_sha(upload_id)}.part"

    def upload_offset(self, upload_id: str) -> int:
        """Bytes already received for this upload (0 when new): where the sender resumes."""
        part = self._part(upload_id)
        return part.stat().st_size if part.exists() else 0

    def upload_append(self, upload_id: str, offset: int, data: bytes) -> int:
        """Append a chunk at `offset`, which must be where the upload stands; returns the new size."""
        if isinstance(offset, bool) or not isinstance(offset, int):
            raise StoreError(f"chunk offset must be an integer, got {offset!r}")
        part = self._part(upload_id)
        have = part.stat().st_size if part.exists() else 0
        if offset != have:
            raise StoreError(f"chunk at offset {offset}, but the upload stands at {have}: resume from {have}")
        # No fsync: a part file has to outlive the connection and the process, not a power cut (after
        # one, the commit's hash check refuses whatever is left, and the upload starts again).
        with part.open("ab") as f:
            f.write(data)
        return have + len(data)

    def upload_bytes(self, upload_id: str) -> bytes:
        try:
            return self._part(upload_id).read_bytes()
        except FileNotFoundError:
            raise StoreError(f"no upload {upload_id[:12]}… in progress") from None

    def upload_discard(self, upload_id: str) -> None:
        self._part(upload_id).unlink(missing_ok=True)

    def prune_uploads(
        self, *, keep: int, max_age_s: float, max_bytes: int, now: float | None = None
    ) -> list[str]:
        """Drop partial uploads untouched for `max_age_s`, larger than `max_bytes`, or beyond the newest
        `keep`; returns the ids dropped."""
        now = time.time() if now is None else now
        parts = []
        for p in self.uploads.iterdir():
            if p.suffix != ".part" or not _SHA.fullmatch(p.stem):
                continue  # not a name this store writes: leave it alone
            st = p.stat()
            parts.append((st.st_mtime, st.st_size, p))
        parts.sort(reverse=True)
        dropped = []
        for i, (mtime, size, p) in enumerate(parts):
            if i >= keep or now - mtime > max_age_s or size > max_bytes:
                p.unlink(missing_ok=True)
                dropped.append(p.stem)
        return dropped
