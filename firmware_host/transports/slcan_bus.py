"""python-can's slcan interface with a buffered reader and batched writes, for every `slcan:` address.

Stock `slcanBus._read` makes one `read(1)` system call per byte (about 2 ms of receive per 5 ms tick
for the finger's frames on a pty), and `send` writes and drains the port once per frame. This
subclass keeps python-can's protocol and its `send`/`recv` for everyone else, and adds the loop's fast
path: `drain_frames` reads whatever is waiting with one non-blocking `read` and parses the Lawicel
lines straight into `(id, data, flags)` tuples in one pass; `send_frame` queues a line and `flush_tx`
writes a tick's lines with one non-blocking `write`. A port that takes only part of them keeps the rest
for the next tick (a line is never cut: the adapter would splice two), up to a bound past which whole
lines are dropped and counted; the loop never waits on the port. A malformed line (bad hex, a length
digit that disagrees with its data, a non-ASCII byte) is counted and skipped instead of wedging the
decoder until a flush.
"""

from __future__ import annotations

import binascii
import errno
import os
import re
import select

import serial
from can.interfaces.slcan import slcanBus

from spinal.firmware_host.protocols.slcan import format_frame, parse_line, parse_plain_eight
from spinal.firmware_host.transports.frames import Batch, Frame

_TERMINATORS = re.compile(rb"[\r\a]")
READ_CHUNK = 8192  # bytes one drain reads at most, the rest next tick: ~9 ticks' worth of a saturated bus;
# a 64 KiB read costs ~3 µs more on a pty than this for the ~200 bytes a tick brings
TX_BACKLOG_BYTES = 1024  # unwritten bytes kept for the next tick; beyond, the oldest lines are dropped


def format_line(arb_id: int, data: bytes, flags: int) -> bytes:
    """The Lawicel line for a frame, with its CR."""
    return format_frame(arb_id, data, flags) + b"\r"


class BufferedSlcanBus(slcanBus):
    """The same protocol as python-can's slcan; the loop's reads and writes are batched."""

    bad_lines = 0

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._fd = self.serialPortOrig.fileno()
        self._hangup = select.poll()  # asked only after an empty read
        self._hangup.register(self._fd, select.POLLIN)
        os.set_blocking(self._fd, False)  # pyserial opens it so; said here because the loop relies on it
        self._tx: list[bytes] = []
        self._heads: dict[tuple[tuple[int, ...], int], list[bytes]] = {}  # "tIIIL" of a batch's frames
        self._backlog = bytearray()
        self._head_cut = False  # the backlog begins inside a line whose start is already on the wire
        self.tx_dropped = 0

    def _line_end(self) -> int:
        buf = self._buffer
        ends = [i for i in (buf.find(b"\r"), buf.find(b"\a")) if i >= 0]
        return min(ends) if ends else -1

    def _read(self, timeout: float | None) -> str | None:
        deadline = serial.Timeout(timeout)
        port = self.serialPortOrig
        buf = self._buffer
        while True:
            end = self._line_end()
            if end >= 0:
                line = buf[: end + 1].decode("ascii", errors="replace")
                del buf[: end + 1]
                return line
            waiting = port.in_waiting
            if waiting:
                buf.extend(port.read(waiting))
                continue
            if deadline.expired():
                return None
            chunk = port.read(1)
            if chunk:
                buf.extend(chunk)

    def pending(self) -> bool:
        """Whether a line is buffered or bytes are waiting (a None from recv may be an OK reply)."""
        return self._line_end() >= 0 or self.serialPortOrig.in_waiting > 0

    # -- the loop's fast path -------------------------------------------------------------------

    def drain_frames(self, out: list[Frame], limit: int = 1 << 30) -> int:
        """Parse every complete line waiting into `out` (one read, one pass); malformed lines are
        counted in `bad_lines`. An OSError (the adapter unplugged) is the caller's to count."""
        buf = self._buffer
        try:
            chunk = os.read(self._fd, READ_CHUNK)
        except BlockingIOError:
            chunk = b""
        else:
            if not chunk:  # raw mode reads b"" when idle too: only a hang-up says the adapter is gone
                events = self._hangup.poll(0)
                if events and events[0][1] & (select.POLLHUP | select.POLLERR):
                    raise OSError(errno.EIO, "the adapter hung up (its port is closed)")
        if buf:
            buf += chunk
            chunk = bytes(buf)
            buf.clear()
        if not chunk:
            return 0
        lines = chunk.split(b"\r") if b"\a" not in chunk else _TERMINATORS.split(chunk)
        rest = lines.pop()  # after the last terminator: a line still arriving
        if rest:
            buf += rest
        n = 0
        append = out.append
        for line in lines:
            if line == b"z":  # the adapter's acknowledgement of each frame we sent
                continue
            frame = parse_plain_eight(line)  # the usual line in one step; None: parse it in full
            if frame is not None:
                append(frame)
                n += 1
                continue
            try:
                frame = parse_line(line)
            except (ValueError, IndexError):
                self.bad_lines += 1
                continue
            if frame is not None:
                append(frame)
                n += 1
        return n

    def send_frame(self, arb_id: int, data: bytes, flags: int = 0) -> None:
        """Queue a frame's line; `flush_tx` puts the tick's lines on the wire together."""
        self._tx.append(format_line(arb_id, data, flags))

    def send_batch(self, batch: Batch) -> None:
        """The batch's lines, formatted as `format_line` does with one hexlify for all of them."""
        ids, payload, size = batch
        heads = self._heads.get((ids, size))
        if heads is None:
            heads = self._heads[(ids, size)] = [b"t%03X%d" % (arb_id, size) for arb_id in ids]
        hexed = binascii.hexlify(payload).upper()
        width = 2 * size
        self._tx.extend([head + hexed[k * width : (k + 1) * width] + b"\r" for k, head in enumerate(heads)])

    def flush_tx(self) -> None:
        """Write what earlier ticks left and this tick's lines with one non-blocking write; keep what
        the port did not take for the next tick, dropping (and counting) the oldest whole lines past
        `TX_BACKLOG_BYTES`. An OSError other than a full port is the caller's to count."""
        lines = self._tx
        backlog = self._backlog
        if lines:
            backlog += b"".join(lines)
            lines.clear()
        if not backlog:
            return
        try:
            written = os.write(self._fd, backlog)
        except BlockingIOError:
            written = 0
        if written:
            self._head_cut = backlog[written - 1] != 0x0D
            del backlog[:written]
        if len(backlog) > TX_BACKLOG_BYTES:
            self._trim()

    def _trim(self) -> None:
        """Drop whole lines from the front of the backlog until it fits, keeping the rest of a line the
        port has begun (the adapter would splice two lines otherwise)."""
        backlog = self._backlog
        start = backlog.find(b"\r") + 1 if self._head_cut else 0
        while len(backlog) > TX_BACKLOG_BYTES:
            end = backlog.find(b"\r", start)
            if end < 0:
                break
            del backlog[start : end + 1]
            self.tx_dropped += 1
