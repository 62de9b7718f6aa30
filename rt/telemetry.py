"""Telemetry ring buffer: the loop fills preallocated rows, a writer thread drains them to a file.

File format (``.tlm``), all integers little-endian::

    offset 0   8 bytes   magic b"SPNLTLM1"
    offset 8   u32       header length H in bytes
    offset 12  H bytes   msgpack map {"format": "spinal-telemetry", "version": 1,
                                      "dtype": <numpy dtype descr, tuples as lists>,
                                      "meta": <caller's header dict>}
    offset 12+H          records, raw little-endian rows of that dtype, back to back

The header holds nothing time-varying unless the caller's ``meta`` does, so two identical lockstep
runs produce byte-identical files (same SHA-256). A file cut short by a crash reads back with its
last partial row ignored.

Ring protocol (single producer = the loop, single consumer = the writer thread)
--------------------------------------------------------------------------------
Rows are numbered 0, 1, 2, ...; row ``n`` lives in slot ``n % capacity``. Three Python-int counters,
each written by one thread only (atomic under the GIL):

* ``_claimed`` (producer): set to ``n + 1`` by ``claim()`` *before* row ``n`` is written;
* ``_head`` (producer): set to ``n + 1`` by ``commit()`` *after* row ``n`` is written;
* ``_tail`` (consumer): rows below it have been written to the file or counted as dropped.

The consumer copies committed rows ``[tail, head)`` into a private scratch array and only then
re-reads ``_claimed``. Any row ``r`` with ``r < claimed - capacity`` may have been overwritten
(fully or partly) while it was being copied, because the producer claims before writing; those rows
are discarded and counted in ``dropped``. Every other copied row was committed before the copy began
and its slot was not claimed again before the copy ended, so it is intact. This is a seqlock check
on the slot, and it does not depend on numpy holding the GIL during the copy (it does not always).

Overflow policy: ``"drop"`` (real time) never blocks the loop; rows lapped by the producer are lost
and counted. ``"flush"`` (lockstep) makes ``claim()`` write pending rows itself, on the caller's
thread, when the ring is full, so no row is ever lost and output does not depend on thread timing.

A write that fails (disk full, file-size limit, I/O error) never reaches the loop: the file keeps the
rows written before it (its last row may be cut, which readers ignore), every later row is counted in
``rows_not_written`` instead of written, and ``failure`` says which file, what failed and what was
lost. The file is written unbuffered, so the digest and the counts are those of the bytes on disk.
"""

from __future__ import annotations

import errno
import hashlib
import io
import logging
import os
import struct
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Literal

import msgpack
import numpy as np
from numpy.lib.format import descr_to_dtype

from spinal.rt.exclusive import Hold, open_output
from spinal.rt.process import below_the_loop

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAGIC",
    "TelemetryRing",
    "WriteFailure",
    "encode_header",
    "parse_telemetry",
    "read_telemetry",
]

log = logging.getLogger(__name__)

MAGIC = b"SPNLTLM1"
FORMAT_NAME = "spinal-telemetry"
FORMAT_VERSION = 1
_LEN = struct.Struct("<I")
# The struct code of each fixed-size little-endian numpy kind a row may hold.
_STRUCT_CODES = {
    "|u1": "B",
    "|i1": "b",
    "<u2": "H",
    "<i2": "h",
    "<u4": "I",
    "<i4": "i",
    "<u8": "Q",
    "<i8": "q",
    "<f4": "f",
    "<f8": "d",
    "|b1": "?",
}


@dataclass(frozen=True)
class WriteFailure:
    """A record file the disk stopped taking: which, and what the system said (with its errno name)."""

    path: str
    error: str

    @staticmethod
    def of(path: Path | str, exc: OSError) -> WriteFailure:
        name = errno.errorcode.get(exc.errno or 0, "")
        return WriteFailure(str(path), f"{exc.strerror or exc}" + (f" ({name})" if name else ""))


def _to_plain(obj: Any) -> Any:
    """Tuples become lists so the descr survives msgpack unchanged."""
    if isinstance(obj, tuple | list):
        return [_to_plain(x) for x in obj]
    return obj


def _descr_from_plain(descr: list[Any]) -> list[tuple[Any, ...]]:
    """Inverse of ``_to_plain`` on a dtype descr (names, nested structs, subarray shapes)."""
    fields: list[tuple[Any, ...]] = []
    for entry in descr:
        name = tuple(entry[0]) if isinstance(entry[0], list) else entry[0]
        kind = _descr_from_plain(entry[1]) if isinstance(entry[1], list) else entry[1]
        if len(entry) > 2:
            fields.append((name, kind, tuple(entry[2])))
        else:
            fields.append((name, kind))
    return fields


def _file_dtype(dtype: np.dtype | Any) -> np.dtype:
    dt = np.dtype(dtype)
    if dt.names is None:
        raise ValueError("telemetry needs a structured dtype (named fields)")
    if dt.hasobject:
        raise ValueError("telemetry dtype cannot hold Python objects")
    return dt.newbyteorder("<")


def encode_header(dtype: np.dtype | Any, meta: dict[str, Any]) -> bytes:
    """Magic, length and msgpack header exactly as written at the start of a telemetry file."""
    dt = _file_dtype(dtype)
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "dtype": _to_plain(dt.descr),
        "meta": meta,
    }
    packed = msgpack.packb(header, use_bin_type=True)
    return MAGIC + _LEN.pack(len(packed)) + packed


def parse_telemetry(data: bytes) -> tuple[dict[str, Any], np.ndarray]:
    """Decode a whole telemetry file held in memory; returns (full header, structured rows)."""
    if data[: len(MAGIC)] != MAGIC:
        raise ValueError(f"not a spinal telemetry file (it does not start with {MAGIC!r})")
    start = len(MAGIC) + _LEN.size
    if len(data) < start:
        raise ValueError("truncated telemetry header")
    (hlen,) = _LEN.unpack_from(data, len(MAGIC))
    if len(data) < start + hlen:
        raise ValueError("truncated telemetry header")
    try:
        header = msgpack.unpackb(data[start : start + hlen], raw=False)
    except Exception as exc:  # msgpack raises several unrelated types for damaged bytes
        raise ValueError(f"telemetry header is not msgpack ({type(exc).__name__})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise ValueError(f"unexpected format {found!r}")
    if header.get("version") != FORMAT_VERSION:
        raise ValueError(f"unsupported telemetry version {header.get('version')!r}")
    try:
        dt = descr_to_dtype(_descr_from_plain(header["dtype"]))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ValueError(f"telemetry header's row layout is damaged ({exc})") from None
    if dt.names is None or dt.itemsize == 0:
        raise ValueError("telemetry header's row layout has no named fields")
    body = len(data) - start - hlen
    count, partial = divmod(body, dt.itemsize)
    if partial:
        log.warning("telemetry: ignoring %d trailing bytes of a partial row", partial)
    rows = np.frombuffer(data, dtype=dt, count=count, offset=start + hlen).copy()
    return header, rows


def read_telemetry(path: Path | str) -> tuple[dict[str, Any], np.ndarray]:
    """Read a ``.tlm`` file; the caller's header dict is ``header["meta"]``."""
    return parse_telemetry(Path(path).read_bytes())


class TelemetryRing:
    """Lets the loop log every tick without blocking or allocating; see the module docstring."""

    def __init__(
        self,
        dtype: np.dtype | Any,
        capacity: int,
        path: Path | str | None,
        header: dict[str, Any],
        *,
        overflow: Literal["drop", "flush"] = "drop",
        drain_interval_s: float = 0.02,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if overflow not in ("drop", "flush"):
            raise ValueError(f"overflow must be 'drop' or 'flush', got {overflow!r}")
        if drain_interval_s <= 0:
            raise ValueError(f"drain_interval_s must be > 0, got {drain_interval_s}")
        dt = _file_dtype(dtype)
        header_bytes = encode_header(dt, header)
        self._dtype = dt
        self._capacity = int(capacity)
        self._flush = overflow == "flush"
        self._overflow = overflow
        self._interval = float(drain_interval_s)
        self._path = None if path is None else Path(path)
        self.buf = np.zeros(self._capacity, dtype=dt)
        self.raw = memoryview(self.buf.view(np.uint8))
        self._scratch = np.zeros(self._capacity, dtype=dt)
        self._columns = {name: self.buf[name] for name in dt.names or ()}

        self._claimed = 0
        self._head = 0
        self._tail = 0
        self._dropped = 0
        self._rows_written = 0
        self._rows_not_written = 0
        self._bytes_written = 0

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._failure: WriteFailure | None = None
        self._digest: str | None = None
        self._memory: bytes | None = None
        self._sha = hashlib.sha256()
        self._fh: BinaryIO
        self._hold: Hold | None = None
        if self._path is None:
            self._fh = io.BytesIO()
        else:
            fd, self._hold = open_output(self._path)  # refused before truncating another run's log
            self._fh = os.fdopen(fd, "wb", buffering=0)
        self._header_written = False
        if not self._write_bytes(header_bytes):  # a disk that is full before the run refuses the run
            self._fh.close()
            if self._hold is not None:
                self._hold.release()
            why = self._failure.error if self._failure else "?"
            raise OSError(f"telemetry file {self._path}: cannot write its header ({why})")
        self._header_written = True

    # -- producer side (the loop) -------------------------------------------------------------

    def claim(self) -> int:
        """Slot to fill for the next row; in ``flush`` mode a full ring is written out first."""
        head = self._head
        if self._flush and head - self._tail >= self._capacity:
            self._drain()
        self._claimed = head + 1
        return head % self._capacity

    def commit(self) -> None:
        """Publish the claimed row to the writer; calling it without a claim is a no-op."""
        self._head = self._claimed

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Precomputed per-field views of ``buf``: ``cols[name][i] = v`` stores one field."""
        return self._columns

    def row_struct(self, names: Sequence[str]) -> struct.Struct:
        """A struct laid out as the row's first fields `names` (subarrays flattened), so that
        ``s.pack_into(ring.raw, slot * ring.dtype.itemsize, *values)`` writes them with one call:
        a column store per field costs several times more."""
        dt = self._dtype
        if tuple(names) != (dt.names or ())[: len(names)]:
            raise ValueError(f"{list(names)} are not the first fields of the row")
        fmt = "<"
        for name in names:
            field_dt, offset = dt.fields[name][:2]  # type: ignore[index]
            if offset != struct.calcsize(fmt):
                raise ValueError(f"the row has padding before field {name!r}")
            base, shape = field_dt.subdtype or (field_dt, ())
            if base.str not in _STRUCT_CODES:
                raise ValueError(f"field {name!r} of kind {base.str} has no struct code")
            fmt += _STRUCT_CODES[base.str] * int(np.prod(shape, dtype=np.int64))
        return struct.Struct(fmt)

    # -- consumer side --------------------------------------------------------------------------

    def start(self, loop_priority: int | None = None) -> None:
        """Start the writer thread (optional in ``flush`` mode, where ``claim`` can write); with the
        loop's SCHED_FIFO priority it runs one step below it (`rt.process.below_the_loop` says why)."""
        if self._thread is not None:
            raise RuntimeError("telemetry writer already started")
        if self._digest is not None:
            raise RuntimeError("telemetry ring is closed")
        self._thread = threading.Thread(
            target=self._writer_loop, args=(loop_priority,), name="telemetry-writer", daemon=True
        )
        self._thread.start()

    def _writer_loop(self, loop_priority: int | None) -> None:
        below_the_loop(loop_priority)
        while not self._stop.wait(self._interval):
            self._drain()

    def _write_bytes(self, data: bytes | memoryview) -> bool:
        """Write all of `data`, or as much as the disk takes; False (and `failure` set) if it stopped."""
        if self._failure is not None:
            return False
        view = memoryview(data).cast("B")
        done = 0
        try:
            while done < len(view):
                done += self._fh.write(view[done:]) or 0  # an unbuffered write may take a part
        except OSError as exc:
            self._fail(exc)
        finally:
            if done:
                self._sha.update(view[:done])
                self._bytes_written += done
        return self._failure is None

    def _fail(self, exc: OSError) -> None:
        self._failure = WriteFailure.of(self._path or "<memory>", exc)
        if not self._header_written:
            return  # the constructor refuses the run, and says why
        log.error(
            "telemetry: writing %s failed (%s); the run goes on, its later rows are counted, not written",
            self._failure.path,
            self._failure.error,
        )

    def _drain(self) -> None:
        """Write the committed rows ``[tail, head)`` proven intact; count the others as dropped."""
        with self._lock:
            tail = self._tail
            head = self._head
            n = head - tail
            if n <= 0:
                return
            cap = self._capacity
            if n > cap:
                self._dropped += n - cap
                tail = head - cap
                n = cap
            if self._failure is not None:  # the disk stopped taking rows: count them, copy nothing
                self._rows_not_written += n
                self._tail = head
                return
            start = tail % cap
            first = min(n, cap - start)
            scratch = self._scratch
            scratch[:first] = self.buf[start : start + first]
            if first < n:
                scratch[first:n] = self.buf[: n - first]
            skip = 0
            if not self._flush:
                valid_from = self._claimed - cap
                if valid_from > tail:
                    skip = min(valid_from, head) - tail
                    self._dropped += skip
            if skip < n:
                before = self._bytes_written
                if self._write_bytes(memoryview(scratch[skip:n].view(np.uint8))):
                    self._rows_written += n - skip
                else:  # whole rows that reached the file count as written; a cut last row does not
                    whole = (self._bytes_written - before) // self._dtype.itemsize
                    self._rows_written += whole
                    self._rows_not_written += n - skip - whole
            self._tail = head

    def close(self) -> str:
        """Stop the writer, write what is left, fsync, and return the SHA-256 hex digest of what the
        file holds (a failed write is in `failure`, never raised)."""
        if self._digest is not None:
            return self._digest
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        try:
            self._drain()
            if isinstance(self._fh, io.BytesIO):
                self._memory = self._fh.getvalue()
            elif self._failure is None:
                try:
                    os.fsync(self._fh.fileno())
                except OSError as exc:  # written, but the disk may not hold it: said, not raised
                    self._fail(exc)
        finally:
            self._fh.close()  # unbuffered: nothing is left to write that could fail here
            if self._hold is not None:
                self._hold.release()
        self._digest = self._sha.hexdigest()
        return self._digest

    def __enter__(self) -> TelemetryRing:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- introspection --------------------------------------------------------------------------

    @property
    def dtype(self) -> np.dtype:
        """Row dtype as stored (little-endian)."""
        return self._dtype

    @property
    def capacity(self) -> int:
        """Rows the ring holds before the producer laps the writer."""
        return self._capacity

    @property
    def overflow(self) -> str:
        """``"drop"`` or ``"flush"``."""
        return self._overflow

    @property
    def path(self) -> Path | None:
        """Output file, or ``None`` for an in-memory ring."""
        return self._path

    @property
    def rows_committed(self) -> int:
        """Rows the producer has published so far."""
        return self._head

    @property
    def rows_written(self) -> int:
        """Rows written to the file so far."""
        return self._rows_written

    @property
    def rows_not_written(self) -> int:
        """Rows committed after a write failed (disk full): counted, not in the file; exact after close()."""
        return self._rows_not_written

    @property
    def failure(self) -> WriteFailure | None:
        """The write that failed (which file, what the system said), or None while the disk took all."""
        return self._failure

    @property
    def dropped(self) -> int:
        """Rows lost to overflow; exact after ``close()``, a live estimate while running."""
        return self._dropped + max(0, self._head - self._capacity - self._tail)

    def data(self) -> bytes:
        """Whole file image of an in-memory ring (``path=None``), available after ``close()``."""
        if self._memory is None:
            raise RuntimeError("data() is for in-memory rings, after close()")
        return self._memory

    def read(self) -> tuple[dict[str, Any], np.ndarray]:
        """Read back what this ring wrote (file or memory), after ``close()``."""
        if self._digest is None:
            raise RuntimeError("close() the ring before reading it back")
        if self._path is None:
            return parse_telemetry(self.data())
        return read_telemetry(self._path)
