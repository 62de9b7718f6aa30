"""CAN transports: a python-can bus built from a config address, and the port the loop drains.

Addresses are `INTERFACE:CHANNEL` with any interface python-can knows (`virtual:finger0`,
`slcan:/dev/pts/3`, `socketcan:can0`, `inproc:finger0`, ...), so real and emulated boards differ
only in this string. Recording uses python-can's own writers (candump `.log` and the rest).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import serial

from spinal.firmware_host.transports.frames import Batch, Frame, from_message, to_message
from spinal.firmware_host.transports.slcan_bus import BufferedSlcanBus
from spinal.rt.exclusive import Hold, InUse, hold_fd, hold_in_process, hold_name, open_output
from spinal.rt.process import below_the_loop
from spinal.rt.telemetry import WriteFailure

SLCAN_WRITE_TIMEOUT_S = 0.002  # python-can's own slcan writes (its send, open and close) wait no longer

log = logging.getLogger(__name__)

# Interface-specific keyword arguments; slcan's default 2 s pause is for Arduino-style resets.
_INTERFACE_KWARGS: dict[str, dict[str, Any]] = {
    "slcan": {"sleep_after_open": 0.0},
    "virtual": {"receive_own_messages": False},
}


# python-can's slcan returns None for an adapter's `z` (transmit OK) reply, so there a None from
# recv(0) does not mean the input is empty: these probes say whether more is waiting.
_PENDING: dict[str, Callable[[can.BusABC], bool]] = {"slcan": lambda bus: bus.pending()}  # type: ignore[attr-defined]


class TransportError(RuntimeError):
    """A bus address that cannot be opened, with the reason python-can gave."""


def parse_address(address: str) -> tuple[str, str]:
    """Split `INTERFACE:CHANNEL` and check the interface against python-can's registry."""
    interface, sep, channel = address.partition(":")
    if not sep or not interface or not channel:
        raise TransportError(f"bus address {address!r} must look like INTERFACE:CHANNEL")
    if interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise TransportError(f"unknown CAN interface {interface!r} in {address!r}; known: {known}")
    return interface, channel


def open_port(
    name: str,
    address: str,
    bitrate: int,
    recorder: CanRecorder | None = None,
    clock_s: Callable[[], float] = time.time,
) -> CanPort:
    """A loop-side port on the bus an address names."""
    interface, _ = parse_address(address)
    bus = open_bus(address, bitrate)
    try:
        hold = hold_bus(address, bus)
    except InUse as exc:
        bus.shutdown()
        raise TransportError(str(exc)) from None
    port = CanPort(name, bus, recorder, interface, clock_s)
    port.hold = hold
    return port


def open_bus(address: str, bitrate: int = 1_000_000) -> can.BusABC:
    """Open the python-can bus an address names."""
    interface, channel = parse_address(address)
    kwargs = dict(_INTERFACE_KWARGS.get(interface, {}))
    if interface not in ("virtual", "inproc"):
        kwargs["bitrate"] = bitrate
    try:
        if interface == "slcan":
            bus = BufferedSlcanBus(channel=channel, **kwargs)
            bus.serialPortOrig.write_timeout = SLCAN_WRITE_TIMEOUT_S
            return bus
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # python-can raises many types; the address is what the user fixes
        raise TransportError(f"cannot open {address!r}: {_reason(exc)}") from None


def _reason(exc: Exception) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, FileNotFoundError) or "No such file" in text or "could not open port" in text:
        return f"no such device ({text})"
    errno_ = getattr(exc, "errno", None)
    if errno_ == errno.EAFNOSUPPORT:
        return f"this machine has no SocketCAN (the kernel's can modules are not loaded: {text})"
    if errno_ == errno.ENODEV:
        return f"no such CAN interface (see `ip link`: {text})"
    return text


def hold_bus(address: str, bus: can.BusABC) -> Hold:
    """Exclusive use of the boards behind an address: a second daemon on them is refused."""
    interface, channel = parse_address(address)
    what = f"bus {address}"
    if interface == "slcan":
        return hold_fd(bus.serialPortOrig.fileno(), f"slcan:{channel}", what)  # type: ignore[attr-defined]
    if interface in ("inproc", "virtual"):
        return hold_in_process(address, what)
    return hold_name(address, what)


class CanRecorder:
    """Writes every frame a port sees to a log file from its own thread, so the loop never waits.

    Frames carry their real time (or the simulated time, in lockstep) and their direction: what the
    daemon sent is written as transmitted, what it received as received, as `can.logger` does. A
    write that fails (disk full, file-size limit) stops the log, never the loop: the file keeps the
    frames before it and every later frame is counted in `frames_not_written`. The thread flushes after
    each batch it takes off the queue, so the counts are of frames in the file: exact for a candump
    `.log` (a line a frame: after a failure its whole lines are counted and a cut last one is cut off);
    in other formats the failed batch counts as not written, though some of it may be in the file."""

    def __init__(self, path: Path | str, loop_priority: int | None = None) -> None:
        self.path = Path(path)
        self._loop_priority = loop_priority  # its thread runs one step below the loop (below_the_loop)
        # Refused before another run's log is truncated; the descriptor stays open (closing it would
        # drop the lock) while can.Logger writes through its own.
        self._lock_fd, self._hold = open_output(self.path)
        self._writer: can.Listener | None = can.Logger(str(self.path))
        self._queue: queue.SimpleQueue[tuple[Frame, float, bool, str] | None] = queue.SimpleQueue()
        self.frames_written = 0
        self.frames_not_written = 0
        self.failure: WriteFailure | None = None
        self._flushed_at = 0  # the file's size after the last flush that worked
        self._thread = threading.Thread(target=self._drain, name="can-recorder", daemon=True)
        self._thread.start()

    def record(self, frame: Frame, timestamp: float, is_rx: bool, channel: str) -> None:
        self._queue.put((frame, timestamp, is_rx, channel))

    def _drain(self) -> None:
        below_the_loop(self._loop_priority)
        batch = 0
        while (item := self._queue.get()) is not None:
            writer = self._writer
            if writer is None:  # the disk stopped taking frames: count them
                self.frames_not_written += 1
                continue
            frame, timestamp, is_rx, channel = item
            batch += 1
            try:
                writer.on_message_received(to_message(frame, timestamp, is_rx=is_rx, channel=channel))
                if self._queue.empty():
                    batch = self._flush(batch)
            except OSError as exc:
                self._stop_writing(exc, batch)
                batch = 0
        if self._writer is not None and batch:
            try:
                self._flush(batch)
            except OSError as exc:
                self._stop_writing(exc, batch)

    def _flush(self, batch: int) -> int:
        """Put the batch in the file; from here on its frames count as written."""
        file = getattr(self._writer, "file", None)
        if file is not None:
            file.flush()
            self._flushed_at = os.fstat(self._lock_fd).st_size
        self.frames_written += batch
        return 0

    def _stop_writing(self, exc: OSError, batch: int) -> None:
        self.failure = WriteFailure.of(self.path, exc)
        log.error(
            "CAN log: writing %s failed (%s); the run goes on, its later frames are counted, not written",
            self.path,
            self.failure.error,
        )
        writer, self._writer = self._writer, None
        with contextlib.suppress(OSError):  # it may still put some of what it held in the file
            writer.stop()  # type: ignore[union-attr]
        landed = self._whole_lines_since_flush() if self.path.suffix == ".log" else 0
        landed = min(landed, batch)
        self.frames_written += landed
        self.frames_not_written += batch - landed

    def _whole_lines_since_flush(self) -> int:
        """Frames of the failed batch in a candump log: its whole lines since the last flush; a cut last
        line is cut off, so that every reader (python-can's stops at one) reads the log to its end."""
        try:
            with self.path.open("rb") as f:
                f.seek(self._flushed_at)
                tail = f.read()
            end = tail.rfind(b"\n") + 1
            if end < len(tail):
                os.ftruncate(self._lock_fd, self._flushed_at + end)
            return tail.count(b"\n")
        except OSError:
            return 0

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=5.0)
        if self._writer is not None:
            try:
                self._writer.stop()  # a container format (.blf) writes what it buffered and its end
            except OSError as exc:
                self.failure = WriteFailure.of(self.path, exc)
                log.error("CAN log: closing %s failed (%s): its end is lost", self.path, self.failure.error)
            self._writer = None
        os.close(self._lock_fd)
        self._hold.release()

    def report(self) -> dict[str, Any]:
        """What the log holds and what it lost, for the run summary."""
        return {
            "path": str(self.path),
            "frames": self.frames_written,
            "not_written": self.frames_not_written,
            "error": self.failure.error if self.failure else None,
        }


class CanPort:
    """One bus as the loop sees it: a bounded drain and sends that count failures, never raise.

    Buses with the fast path (`drain_frames`, `send_frame`: our in-process bus and SLCAN reader) move
    plain frame tuples; any other python-can bus goes through Messages, converted here."""

    def __init__(
        self,
        name: str,
        bus: can.BusABC,
        recorder: CanRecorder | None = None,
        interface: str = "",
        clock_s: Callable[[], float] = time.time,
    ) -> None:
        self.name = name
        self.bus = bus
        self._pending = _PENDING.get(interface)
        self.recorder = recorder
        self.clock_s = clock_s
        self._fast_rx = getattr(bus, "drain_frames", None)
        self._fast_tx = getattr(bus, "send_frame", None)
        self._fast_batch = getattr(bus, "send_batch", None)
        self._flush = getattr(bus, "flush_tx", None)
        self._counts_bad_lines = hasattr(bus, "bad_lines")
        self._counts_tx_dropped = hasattr(bus, "tx_dropped")
        self.rx_frames = 0
        self.tx_frames = 0
        self.tx_errors = 0
        self.rx_errors = 0
        self.consecutive_failures = 0
        self.lost = False
        self.hold: Hold | None = None

    def drain(self, out: list[Frame | Batch], limit: int) -> int:
        """Append up to `limit` received frames (or batches of them) to `out`; malformed input is
        counted and skipped."""
        start = len(out)
        if self._fast_rx is not None:
            try:
                self._fast_rx(out, limit)
            except (can.CanError, OSError, serial.SerialException) as exc:
                self._failed(exc)
                return 0
            self.consecutive_failures = 0
            if self._counts_bad_lines and self.bus.bad_lines:  # type: ignore[attr-defined]
                self.rx_errors += self.bus.bad_lines  # type: ignore[attr-defined]
                self.bus.bad_lines = 0  # type: ignore[attr-defined]
        else:
            for _ in range(limit):
                msg = self.recv_nowait()
                if msg is None:
                    break
                out.append(from_message(msg))
        n = len(out) - start
        if not n:
            return 0
        items = out if not start else out[start:]
        frames = 0
        for item in items:
            frames += len(item.ids) if type(item) is Batch else 1  # type: ignore[union-attr]
        self.rx_frames += frames
        if self.recorder is not None:
            now = self.clock_s()
            for item in items:
                for frame in item.frames() if type(item) is Batch else (item,):  # type: ignore[union-attr]
                    self.recorder.record(frame, now, True, self.name)  # type: ignore[arg-type]
        return n

    def recv_nowait(self, max_skips: int = 64) -> can.Message | None:
        """The next frame as a Message, or None once the input is empty (python-can buses)."""
        for _ in range(max_skips):
            try:
                msg = self.bus.recv(0.0)
            except can.CanOperationError as exc:
                self._recover(exc)
                continue
            except (can.CanError, OSError, ValueError, IndexError) as exc:
                self.rx_errors += 1
                log.debug("%s: malformed input skipped: %s", self.name, exc)
                continue
            if msg is None:
                if self._pending is not None and self._pending(self.bus):
                    continue
                return None
            if msg.dlc != len(msg.data) and not msg.is_remote_frame:
                self.rx_errors += 1
                continue
            return msg
        return None

    def _failed(self, exc: Exception) -> None:
        """A receive that failed outright (the adapter unplugged): counted; 20 in a row is a lost bus."""
        self.rx_errors += 1
        self.consecutive_failures += 1
        if self.consecutive_failures >= 20 and not self.lost:
            self.lost = True
            log.error("%s: bus lost: %s", self.name, exc)

    def _recover(self, exc: Exception) -> None:
        """A decoder stuck on bad bytes (slcan on a non-ASCII byte) is only freed by a flush."""
        self.rx_errors += 1
        log.warning("%s: receive failed (%s); flushing the input", self.name, exc)
        flush = getattr(self.bus, "flush", None)
        if callable(flush):
            try:
                flush()
            except (can.CanError, OSError) as flush_exc:
                log.warning("%s: flush failed: %s", self.name, flush_exc)

    def send(self, arb_id: int, data: bytes) -> bool:
        """Send a standard-id data frame; a failure is counted, never raised into the loop."""
        try:
            if self._fast_tx is not None:
                self._fast_tx(arb_id, data, 0)
            else:
                self.bus.send(
                    can.Message(arbitration_id=arb_id, data=data, is_extended_id=False, check=False),
                    timeout=0.0,
                )
        except (can.CanError, OSError, ValueError, serial.SerialException) as exc:
            self.tx_errors += 1
            log.debug("%s: send error %s", self.name, exc)
            return False
        self.tx_frames += 1
        if self.recorder is not None:
            self.recorder.record((arb_id, data, 0), self.clock_s(), False, self.name)
        return True

    def send_batch(self, batch: Batch) -> bool:
        """Send a batch of standard data frames (one entry on the in-process bus; lines elsewhere)."""
        if self._fast_batch is None:
            return all([self.send(arb_id, data) for arb_id, data, _ in batch.frames()])
        try:
            self._fast_batch(batch)
        except (can.CanError, OSError, ValueError, serial.SerialException) as exc:
            self.tx_errors += len(batch.ids)
            log.debug("%s: send error %s", self.name, exc)
            return False
        self.tx_frames += len(batch.ids)
        if self.recorder is not None:
            now = self.clock_s()
            for frame in batch.frames():
                self.recorder.record(frame, now, False, self.name)
        return True

    def flush(self) -> None:
        """Put the tick's queued frames on the wire (one system call on SLCAN; nothing elsewhere); frames
        the bus had to drop count as transmit errors."""
        if self._flush is None:
            return
        try:
            self._flush()
        except (can.CanError, OSError, serial.SerialException) as exc:
            self.tx_errors += 1
            self._failed(exc)
        if self._counts_tx_dropped and self.bus.tx_dropped:  # type: ignore[attr-defined]
            self.tx_errors += self.bus.tx_dropped  # type: ignore[attr-defined]
            self.bus.tx_dropped = 0  # type: ignore[attr-defined]

    def counters(self) -> dict[str, int | bool]:
        return {
            "rx_frames": self.rx_frames,
            "tx_frames": self.tx_frames,
            "rx_errors": self.rx_errors,
            "tx_errors": self.tx_errors,
            "lost": self.lost,
        }

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except (can.CanError, OSError, serial.SerialException) as exc:
            log.warning("%s: closing the bus failed: %s", self.name, exc)
        if self.hold is not None:
            self.hold.release()
            self.hold = None
