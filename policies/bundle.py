"""The policy file: one versioned msgpack map holding a manifest, a payload and the payload's hash.

Layout (version 1): `{"format": "spinal-policy", "version": 1, "manifest": {...},
"payload": <bytes>, "payload_sha256": <hex>, "signature": {"public_key": <32 bytes>,
"signature": <64 bytes>}}` (signature optional). The manifest names the rig, rate, observations and
actions with units, the payload kind, the safety envelope and the trainer's provenance. Kinds add
only a payload codec and an executor (`policies.kinds`); the container stays the same. The
signature is Ed25519 over the canonical manifest and the payload hash (`policies.signing`).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from spinal.policies.contract import Contract, Signal

FORMAT = "spinal-policy"
VERSION = 1
MAX_BUNDLE_BYTES = 64 * 1024 * 1024


class BundleError(ValueError):
    """A policy file that must not be loaded, with the specific reason."""


def error_reason(exc: Exception) -> str:
    """An error as a reason a person reads, never empty (msgpack's StackError, for one, has no text)."""
    if isinstance(exc, msgpack.StackError):
        return "nested deeper than msgpack decodes (more containers inside containers than its stack)"
    return str(exc) or type(exc).__name__


@dataclass(frozen=True)
class Manifest:
    """Everything about a policy except its payload."""

    name: str
    version: str
    rig: str
    rate_hz: float
    kind: str
    observations: tuple[Signal, ...]
    actions: tuple[Signal, ...]
    envelope: dict[str, Any] = field(default_factory=dict)  # checked by the rig it is loaded on
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def contract(self) -> Contract:
        return Contract(self.rig, self.rate_hz, self.observations, self.actions)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "version": self.version,
            "rig": self.rig,
            "rate_hz": self.rate_hz,
            "kind": self.kind,
            "observations": [s.as_dict() for s in self.observations],
            "actions": [s.as_dict() for s in self.actions],
            "envelope": dict(self.envelope),
            "provenance": dict(self.provenance),
        }

    @staticmethod
    def from_dict(raw: Any) -> Manifest:
        if not isinstance(raw, dict):
            raise BundleError("manifest must be a map")
        required = ("name", "version", "rig", "rate_hz", "kind", "observations", "actions")
        missing = [k for k in required if k not in raw]
        if missing:
            raise BundleError(f"manifest lacks {missing}")
        for key in ("name", "version"):
            value = raw[key]
            if not isinstance(value, str) or not value.strip() or len(value) > 200 or "\n" in value:
                raise BundleError(f"manifest {key} = {value!r}: must be a one-line string the builder sets")
        rate = raw["rate_hz"]
        number = isinstance(rate, int | float) and not isinstance(rate, bool)
        if not number or not math.isfinite(rate) or rate <= 0:
            raise BundleError(f"manifest rate_hz = {rate!r}: must be a positive number of Hz")
        try:
            return Manifest(
                name=raw["name"],
                version=raw["version"],
                rig=str(raw["rig"]),
                rate_hz=float(raw["rate_hz"]),
                kind=str(raw["kind"]),
                observations=tuple(Signal.from_dict(s) for s in raw["observations"]),
                actions=tuple(Signal.from_dict(s) for s in raw["actions"]),
                envelope={str(k): v for k, v in dict(raw.get("envelope", {})).items()},
                provenance=dict(raw.get("provenance", {})),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise BundleError(f"manifest malformed: {exc}") from None


@dataclass(frozen=True)
class Signature:
    """An Ed25519 signature and the public key that made it (trust is decided by the loader)."""

    public_key: bytes
    signature: bytes

    @property
    def key_id(self) -> str:
        return hashlib.sha256(self.public_key).hexdigest()[:16]


@dataclass(frozen=True)
class Bundle:
    """A hash-checked policy file in memory: manifest, payload bytes, their hash, maybe a signature."""

    manifest: Manifest
    payload: bytes
    payload_sha256: str
    signature: Signature | None = None
    file_sha256: str = ""


def pack_bundle(manifest: Manifest, payload: bytes, signature: Signature | None = None) -> bytes:
    doc: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "manifest": manifest.as_dict(),
        "payload": payload,
        "payload_sha256": hashlib.sha256(payload).hexdigest(),
    }
    if signature is not None:
        doc["signature"] = {"public_key": signature.public_key, "signature": signature.signature}
    return msgpack.packb(doc, use_bin_type=True)


def _signature(raw: Any) -> Signature | None:
    if raw is None:
        return None
    if (
        not isinstance(raw, dict)
        or not isinstance(raw.get("public_key"), bytes)
        or not isinstance(raw.get("signature"), bytes)
        or len(raw["public_key"]) != 32
        or len(raw["signature"]) != 64
    ):
        raise BundleError("signature block malformed: need a 32-byte public_key and a 64-byte signature")
    return Signature(raw["public_key"], raw["signature"])


def unpack_bundle(data: bytes) -> Bundle:
    """Parse and verify a policy file's bytes; every refusal names what was wrong."""
    if len(data) > MAX_BUNDLE_BYTES:
        raise BundleError(f"policy file is {len(data)} bytes, over the {MAX_BUNDLE_BYTES} limit")
    try:
        doc = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except MemoryError:  # the process's state, not the file's fault
        raise
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise BundleError(f"not a msgpack policy file: {type(exc).__name__}: {error_reason(exc)}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise BundleError(f"not a {FORMAT} file")
    if doc.get("version") != VERSION:
        raise BundleError(f"unsupported policy file version {doc.get('version')!r}; this reads {VERSION}")
    payload = doc.get("payload")
    if not isinstance(payload, bytes):
        raise BundleError("payload missing or not bytes")
    digest = hashlib.sha256(payload).hexdigest()
    if doc.get("payload_sha256") != digest:
        raise BundleError(
            f"payload SHA-256 mismatch: file says {doc.get('payload_sha256')!r}, payload is {digest}"
        )
    unknown = set(doc) - {"format", "version", "manifest", "payload", "payload_sha256", "signature"}
    if unknown:
        raise BundleError(f"policy file has unknown top-level keys {sorted(unknown)}")
    return Bundle(
        Manifest.from_dict(doc.get("manifest")),
        payload,
        digest,
        _signature(doc.get("signature")),
        hashlib.sha256(data).hexdigest(),
    )


def read_bundle(path: Path | str) -> Bundle:
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise BundleError(f"policy file not found: {path}") from None
    return unpack_bundle(data)


def atomic_write(path: Path | str, data: bytes) -> None:
    """Temp file, fsync, rename, fsync the directory: after a crash, the old bytes or the new.

    The file gets 0666 less the umask, as `open()` gives (0644 under the usual 022): the temp file's
    own 0600 would keep a policy from the rest of a shared lab account."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _umask() -> int:
    """The process's umask, read without changing it (os.umask sets it, racing other threads)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022
