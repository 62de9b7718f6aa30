"""Emulated USB-SLCAN (Lawicel ASCII) CAN adapter presented on a pseudo-terminal.

The hardware emulator owns a python-can bus; the daemon, running in another process, opens the pty
slave with python-can's stock ``slcan`` interface exactly as it would open a real USB-CAN adapter.
:class:`SlcanPtyAdapter` sits on the pty master and bridges the Lawicel command set to that bus, so
the daemon's real serial/slcan code path is exercised end to end.

Lawicel behaviour followed here (CANUSB/CAN232 manuals): commands end with CR; OK is CR and an
error is BEL; ``S``/``s``/``Z`` work only while the channel is closed; ``O``/``L`` only while closed
and after a bitrate was set; ``C`` and ``F`` only while open; a transmit is acknowledged with ``z``
(11-bit) or ``Z`` (29-bit). A bare CR is answered with CR because python-can sends one while it sets
the bitrate.
"""

from __future__ import annotations

import enum
import logging
import os
import select
import threading
import time
import tty
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType
from typing import Final, Self

import can

from spinal.firmware_host.protocols.slcan import (
    SHAPES,
    SlcanSyntaxError,
    format_frame,
    parse_frame,
    parse_plain_eight,
)
from spinal.firmware_host.transports.frames import ERROR, EXTENDED, REMOTE, Batch, Frame, flags_of

logger = logging.getLogger(__name__)

OK: Final = b"\r"
BEL: Final = b"\a"
VERSION_REPLY: Final = b"V1013\r"
SERIAL_REPLY: Final = b"NA123\r"
MAX_LINE: Final = 64
"""Longest accepted command in bytes without the CR; the longest classic frame line is 26."""

BITRATES: Final[dict[bytes, int]] = {
    b"0": 10_000,
    b"1": 20_000,
    b"2": 50_000,
    b"3": 100_000,
    b"4": 125_000,
    b"5": 250_000,
    b"6": 500_000,
    b"7": 800_000,
    b"8": 1_000_000,
}
"""Lawicel ``Sn`` codes (python-can labels ``S7`` as 750 kbit/s; the Lawicel manuals say 800)."""

_HEX: Final = frozenset(b"0123456789abcdefABCDEF")
_LINE_ENDS: Final = (b"\r", b"\a")
_TX_ACK: Final = {False: b"z\r", True: b"Z\r"}
_STATUS_DATA_OVERRUN: Final = 0x08


class ChannelState(enum.StrEnum):
    """CAN channel state as the Lawicel ``O``/``L``/``C`` commands drive it."""

    CLOSED = "closed"
    OPEN = "open"
    LISTEN_ONLY = "listen_only"


class Corruption(enum.StrEnum):
    """Kinds of malformed frame lines :meth:`SlcanPtyAdapter.corrupt_next_tx` can inject."""

    BAD_HEX = "bad_hex"
    """Identifier digits replaced by ``G``: python-can's slcan ``recv`` raises ``ValueError``."""
    BAD_DLC = "bad_dlc"
    """Length digit claims one byte more than carried (``9`` for 8 bytes): python-can returns a
    Message whose ``dlc`` disagrees with ``len(data)`` without complaint."""
    NON_ASCII = "non_ascii"
    """First identifier digit replaced by byte 0xFF: python-can raises ``CanOperationError`` and
    keeps raising on every later line until the host calls ``bus.flush()``."""


@dataclass(frozen=True)
class SlcanStats:
    """Snapshot of the adapter's counters and channel settings, for tests and fault reports.

    Directions are named from the pty's point of view: ``rx`` is read from the host, ``tx`` is
    written to the host (matching :meth:`SlcanPtyAdapter.corrupt_next_tx`).
    """

    rx_frames: int
    """Frames the host sent through the pty that were put on the bus."""
    tx_frames: int
    """Bus frames written to the host intact."""
    bad_lines: int
    """Malformed or unknown commands answered with BEL."""
    rejected: int
    """Well-formed commands refused in the current channel state (BEL)."""
    corrupted_tx: int
    """Malformed lines injected by ``corrupt_next_tx`` in place of real frames."""
    dropped_closed: int
    """Bus frames discarded because the channel was closed."""
    unsupported: int
    """Bus frames classic SLCAN cannot express (CAN FD, error frames, bad ids)."""
    overruns: int
    """Lines dropped because the host stopped reading the pty."""
    bus_errors: int
    """Failed ``bus.send``/``bus.recv`` calls."""
    internal_errors: int
    """Unexpected exceptions caught in the worker threads."""
    channel: ChannelState
    bitrate: int | None
    btr: str | None
    timestamps: bool


@dataclass
class _Counters:
    """Mutable counters behind :class:`SlcanStats`; guarded by the adapter's stats lock."""

    rx_frames: int = 0
    tx_frames: int = 0
    bad_lines: int = 0
    rejected: int = 0
    corrupted_tx: int = 0
    dropped_closed: int = 0
    unsupported: int = 0
    overruns: int = 0
    bus_errors: int = 0
    internal_errors: int = 0


def decode_frame(line: bytes) -> can.Message:
    """A frame line the host sent (without CR), parsed by the shared codec, as a Message."""
    arb_id, data, flags = parse_frame(line)
    remote = bool(flags & REMOTE)
    return can.Message(
        arbitration_id=arb_id,
        is_extended_id=bool(flags & EXTENDED),
        is_remote_frame=remote,
        dlc=len(data),
        data=b"" if remote else data,
    )


def encode_frame(msg: can.Message, timestamp_ms: int | None = None) -> bytes:
    """A classic CAN Message as a Lawicel line (without CR); ValueError if it cannot be one."""
    if msg.is_fd:
        raise ValueError("classic SLCAN carries no CAN FD frames")
    data = bytes(msg.dlc) if msg.is_remote_frame else bytes(msg.data)
    return format_frame(msg.arbitration_id, data, flags_of(msg), timestamp_ms)


def corrupt_frame(line: bytes, kind: Corruption) -> bytes:
    """Turn a valid frame line into the malformed variant ``kind`` describes."""
    id_digits = SHAPES[line[0]][0]
    if kind is Corruption.BAD_HEX:
        return line[:1] + b"G" * id_digits + line[1 + id_digits :]
    if kind is Corruption.NON_ASCII:
        return line[:1] + b"\xff" + line[2:]
    pos = 1 + id_digits
    claimed = int(line[pos : pos + 1]) + 1
    return line[:pos] + str(min(claimed, 9)).encode("ascii") + line[pos + 1 :]


def _place_link(link: Path, target: str) -> None:
    """Point ``link`` at ``target`` atomically so a reader never sees a missing or stale link."""
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    os.symlink(target, tmp)
    os.replace(tmp, link)


class SlcanPtyAdapter:
    """Presents a python-can bus as a USB SLCAN adapter on a pty, so a separate process can open
    it with ``can.Bus(interface="slcan", channel=adapter.slave_path, ...)``.

    The bus stays owned by the caller; :meth:`stop` does not shut it down.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        link: Path | None = None,
        write_stall_timeout: float = 0.5,
        poll_interval: float = 0.05,
    ) -> None:
        self._bus = bus
        self._link = link
        self._write_stall_timeout = write_stall_timeout
        self._poll_interval = poll_interval
        self._master, self._slave = os.openpty()
        self._wake_r, self._wake_w = -1, -1
        try:
            # Raw mode: no CR->LF translation, no echo of what the adapter writes back to itself.
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.slave_path: str = os.ttyname(self._slave)
            self._wake_r, self._wake_w = os.pipe()
            if link is not None:
                _place_link(link, self.slave_path)
        except BaseException:
            self._close_fds()
            raise
        self._stop_event = threading.Event()
        self._lifecycle_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._counters = _Counters()
        self._threads: list[threading.Thread] = []
        self._stopped = False
        self._inbuf = bytearray()
        self._discarding_overlong = False
        self._state = ChannelState.CLOSED
        self._bitrate: int | None = None
        self._btr: str | None = None
        self._timestamps = False
        self._overrun_flag = False
        self._host_stalled = False
        self._tail = b""
        self._corrupt_pending: list[Corruption] = []

    # lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the pty->bus and bus->pty threads; the pty is usable from construction on."""
        with self._lifecycle_lock:
            if self._stopped:
                raise RuntimeError("adapter was stopped; create a new one")
            if self._threads:
                return
            self._threads = [
                threading.Thread(target=self._pty_loop, name=f"slcan-pty-rx {self.slave_path}", daemon=True),
                threading.Thread(target=self._bus_loop, name=f"slcan-bus-rx {self.slave_path}", daemon=True),
            ]
            for thread in self._threads:
                thread.start()

    def stop(self) -> None:
        """Stop the threads, close the pty and remove the link; safe to call more than once."""
        with self._lifecycle_lock:
            if self._stopped:
                return
            self._stopped = True
            self._stop_event.set()
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                logger.debug("wake pipe write failed", exc_info=True)
            for thread in self._threads:
                thread.join(timeout=2.0)
            stuck = [t.name for t in self._threads if t.is_alive()]
            if stuck:
                # Leaking the fds beats closing them under a live thread that could then write
                # into whatever file reuses the descriptor number.
                logger.error("%s did not stop within 2 s; leaving the pty open", stuck)
            else:
                self._close_fds()
            if self._link is not None:
                try:
                    if self._link.is_symlink() and os.readlink(self._link) == self.slave_path:
                        self._link.unlink()
                except OSError:
                    logger.warning("could not remove link %s", self._link, exc_info=True)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    logger.debug("closing fd %d failed", fd, exc_info=True)
        self._master = self._slave = self._wake_r = self._wake_w = -1

    # observation and fault hooks ---------------------------------------------------------------

    def stats(self) -> SlcanStats:
        """Return a consistent snapshot of counters and channel settings. Taken under the write lock,
        so every line the host has already read is counted (the counts follow each write)."""
        with self._write_lock, self._stats_lock:
            counters = asdict(self._counters)
        return SlcanStats(
            **counters,
            channel=self._state,
            bitrate=self._bitrate,
            btr=self._btr,
            timestamps=self._timestamps,
        )

    def corrupt_next_tx(self, n: int = 1, *, kind: Corruption = Corruption.BAD_HEX) -> None:
        """Replace the next ``n`` bus frames sent to the host by malformed lines of ``kind``."""
        if n < 0:
            raise ValueError("n must be >= 0")
        with self._write_lock:
            self._corrupt_pending.extend([kind] * n)

    def _count(self, field: str, n: int = 1) -> None:
        with self._stats_lock:
            setattr(self._counters, field, getattr(self._counters, field) + n)

    @property
    def rx_frames(self) -> int:
        """Frames the host sent so far (what `stats()` says, without its snapshot: idle detection)."""
        return self._counters.rx_frames

    # pty -> bus ----------------------------------------------------------------------------------

    def _pty_loop(self) -> None:
        """Read host commands as they arrive; select keeps latency low and stop() prompt."""
        while not self._stop_event.is_set():
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [], self._poll_interval)
                if self._master not in ready or self._stop_event.is_set():
                    continue
                try:
                    chunk = os.read(self._master, 4096)
                except BlockingIOError:
                    continue
                replies = self._feed(chunk)
                if replies:
                    with self._write_lock:
                        self._write_locked(replies)
            except Exception:
                logger.exception("slcan pty reader error")
                self._count("internal_errors")
                self._stop_event.wait(self._poll_interval)

    def _feed(self, chunk: bytes) -> bytes:
        """Split buffered input into CR-terminated commands and return the concatenated replies.

        Well-formed 8-byte standard data frames (a tick's torque commands) are checked in one step
        and handed to the bus together, as one batch where it takes one, before any other command
        runs and at the end of the chunk: the bus sees every frame in the order the host sent it."""
        self._inbuf += chunk
        replies = bytearray()
        pending: list[Frame] = []
        while (end := self._inbuf.find(b"\r")) >= 0:
            # Leading LFs are tolerated so CRLF-terminated input from terminals still works.
            line = bytes(self._inbuf[:end]).lstrip(b"\n")
            del self._inbuf[: end + 1]
            if self._discarding_overlong:
                self._discarding_overlong = False
                self._send_pending(pending, replies)
                replies += self._bad("overlong line", line[-16:])
                continue
            frame = self._plain_frame(line)
            if frame is not None:
                pending.append(frame)
                continue
            self._send_pending(pending, replies)
            replies += self._execute(line)
        self._send_pending(pending, replies)
        if len(self._inbuf) > MAX_LINE:
            self._inbuf.clear()
            self._discarding_overlong = True
        return bytes(replies)

    def _plain_frame(self, line: bytes) -> Frame | None:
        """`t III 8 DD…` on an open channel in one step, or None (then `_transmit` parses it in full)."""
        if self._state is not ChannelState.OPEN:
            return None
        return parse_plain_eight(line)

    def _send_pending(self, pending: list[Frame], replies: bytearray) -> None:
        """Put the frames collected by `_feed` on the bus and acknowledge each (BEL where the bus refuses)."""
        if not pending:
            return
        bus = self._bus
        try:
            send_batch = getattr(bus, "send_batch", None)
            send_frame = getattr(bus, "send_frame", None)
            if send_batch is not None and len(pending) > 1:
                send_batch(Batch(tuple(f[0] for f in pending), b"".join(f[1] for f in pending), 8))
            elif send_frame is not None:
                for frame in pending:
                    send_frame(*frame)
            else:
                for arb_id, data, _ in pending:
                    bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))
        except Exception:
            logger.warning("slcan: bus.send failed for %d frames", len(pending), exc_info=True)
            self._count("bus_errors", len(pending))
            replies += BEL * len(pending)
        else:
            self._count("rx_frames", len(pending))
            replies += _TX_ACK[False] * len(pending)
        pending.clear()

    def _bad(self, reason: str, line: bytes) -> bytes:
        self._count("bad_lines")
        logger.warning("slcan: %s: %r", reason, line[:MAX_LINE])
        return BEL

    def _reject(self, line: bytes) -> bytes:
        self._count("rejected")
        logger.info("slcan: %r refused while channel is %s", line, self._state)
        return BEL

    def _execute(self, line: bytes) -> bytes:
        """Run one command (without CR) and return its reply."""
        if not line:
            return OK
        if len(line) > MAX_LINE:
            return self._bad("overlong line", line)
        cmd, arg = line[:1], line[1:]
        if line[0] in SHAPES:
            return self._transmit(line)
        closed = self._state is ChannelState.CLOSED
        match cmd:
            case b"S":
                if arg not in BITRATES:
                    return self._bad("bad bitrate code", line)
                if not closed:
                    return self._reject(line)
                self._bitrate, self._btr = BITRATES[arg], None
                return OK
            case b"s":
                if len(arg) != 4 or not _HEX.issuperset(arg):
                    return self._bad("bad BTR value", line)
                if not closed:
                    return self._reject(line)
                self._bitrate, self._btr = None, arg.decode("ascii").upper()
                return OK
            case b"O" | b"L" if not arg:
                if not closed or (self._bitrate is None and self._btr is None):
                    return self._reject(line)
                with self._write_lock:
                    self._state = ChannelState.OPEN if cmd == b"O" else ChannelState.LISTEN_ONLY
                return OK
            case b"C" if not arg:
                if closed:
                    return self._reject(line)
                with self._write_lock:
                    self._state = ChannelState.CLOSED
                return OK
            case b"V" if not arg:
                return VERSION_REPLY
            case b"N" if not arg:
                return SERIAL_REPLY
            case b"F" if not arg:
                if closed:
                    return self._reject(line)
                with self._write_lock:
                    flags = _STATUS_DATA_OVERRUN if self._overrun_flag else 0
                    self._overrun_flag = False
                return b"F%02X\r" % flags
            case b"Z":
                if arg not in (b"0", b"1"):
                    return self._bad("bad timestamp switch", line)
                if not closed:
                    return self._reject(line)
                self._timestamps = arg == b"1"
                return OK
            case _:
                return self._bad("unknown command", line)

    def _transmit(self, line: bytes) -> bytes:
        try:
            msg = decode_frame(line)
        except SlcanSyntaxError as exc:
            return self._bad(str(exc), line)
        if self._state is not ChannelState.OPEN:
            return self._reject(line)
        try:
            self._bus.send(msg)
        except Exception:
            logger.warning("slcan: bus.send failed for %r", line, exc_info=True)
            self._count("bus_errors")
            return BEL
        self._count("rx_frames")
        return _TX_ACK[msg.is_extended_id]

    # bus -> pty ----------------------------------------------------------------------------------

    def _bus_loop(self) -> None:
        """Forward bus traffic to the host: what waits after the first frame goes out with it, in one
        write; recv's timeout bounds how long stop() waits."""
        drain = getattr(self._bus, "drain_frames", None)
        waiting: list[Frame | Batch] = []
        while not self._stop_event.is_set():
            try:
                msg = self._bus.recv(timeout=self._poll_interval)
            except Exception:
                logger.warning("slcan: bus.recv failed", exc_info=True)
                self._count("bus_errors")
                self._stop_event.wait(self._poll_interval)
                continue
            if msg is None:
                continue
            frames = [msg]
            try:
                if drain is not None:
                    drain(waiting, 256)
                    for item in waiting:
                        frames.extend(item.frames() if type(item) is Batch else (item,))  # type: ignore[union-attr]
                    waiting.clear()
                self._forward(frames)
            except Exception:
                logger.exception("slcan bus forwarder error")
                self._count("internal_errors")

    def _forward(self, frames: list[can.Message | Frame]) -> None:
        """Messages or `(id, data, flags)` frames as lines to the host, in one write."""
        with self._write_lock:
            if self._state is ChannelState.CLOSED:
                self._count("dropped_closed", len(frames))
                return
            lines: list[bytes] = []
            fields: list[str] = []
            for item in frames:
                if type(item) is tuple and not item[2] and len(item[1]) <= 8 and 0 <= item[0] <= 0x7FF:
                    # a standard data frame, without a Message; in-process frames carry no time (a
                    # Message of theirs would say 0)
                    line = format_frame(item[0], item[1], 0, 0 if self._timestamps else None)
                else:
                    msg = item if isinstance(item, can.Message) else _message(item)  # type: ignore[arg-type]
                    stamp = int(msg.timestamp * 1000) if self._timestamps else None
                    try:
                        line = encode_frame(msg, stamp)
                    except ValueError:
                        self._count("unsupported")
                        logger.debug("slcan: cannot express %s", msg)
                        continue
                if self._corrupt_pending:
                    line = corrupt_frame(line, self._corrupt_pending.pop(0))
                    fields.append("corrupted_tx")
                else:
                    fields.append("tx_frames")
                lines.append(line + b"\r")
            if not lines:
                return
            delivered = self._write_locked(b"".join(lines), len(lines))
            for field in ("tx_frames", "corrupted_tx"):
                n = fields[:delivered].count(field)
                if n:
                    self._count(field, n)

    def _write_locked(self, data: bytes, lines: int = 1) -> int:
        """Write to the master without blocking the data path; caller holds the write lock. Returns
        how many of the `lines` whole lines in `data` will reach the host.

        Like a real adapter whose USB buffer is full, lines are dropped (counted as overruns) once
        the host has made no progress for the stall timeout; after that, drops are immediate
        until the host reads again. A line already partly written is kept and finished first so
        the host never sees two lines spliced together.
        """
        pending = self._tail + data
        tail_len = len(self._tail)
        self._tail = b""
        sent = 0
        wait = 0.0 if self._host_stalled else self._write_stall_timeout
        deadline = time.monotonic() + wait
        while sent < len(pending):
            try:
                sent += os.write(self._master, pending[sent:])
            except BlockingIOError:
                remaining = deadline - time.monotonic()
                if remaining > 0 and not self._stop_event.is_set():
                    select.select([], [self._master], [], min(remaining, self._poll_interval))
                    continue
                kept = self._give_up(pending, sent, tail_len)
                return _ends_in(data, kept - tail_len) if kept < len(pending) else lines
            self._host_stalled = False
            deadline = time.monotonic() + self._write_stall_timeout
        return lines

    def _give_up(self, pending: bytes, sent: int, tail_len: int) -> int:
        """Keep the rest of a started line as the tail, drop the remainder; the bytes of `pending`
        that reach the host (written or kept)."""
        self._host_stalled = True
        mid_line = sent < tail_len or (sent > 0 and pending[sent - 1 : sent] not in _LINE_ENDS)
        keep = sent
        if mid_line:
            ends = [i for i in (pending.find(b"\r", sent), pending.find(b"\a", sent)) if i >= 0]
            keep = min(ends) + 1 if ends else len(pending)
        self._tail = pending[sent:keep]
        if keep >= len(pending):
            return keep
        self._overrun_flag = True
        self._count("overruns")
        return keep


def _ends_in(data: bytes, size: int) -> int:
    """How many lines of `data` end within its first `size` bytes."""
    if size <= 0:
        return 0
    return data.count(b"\r", 0, size) + data.count(b"\a", 0, size)


def _message(frame: Frame) -> can.Message:
    arb_id, data, flags = frame
    return can.Message(
        arbitration_id=arb_id,
        data=data,
        is_extended_id=bool(flags & EXTENDED),
        is_remote_frame=bool(flags & REMOTE),
        is_error_frame=bool(flags & ERROR),
        check=False,
    )
