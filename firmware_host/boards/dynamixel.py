"""The host side of one Dynamixel Protocol 2.0 bus: what a rig on a half-duplex Dynamixel line reuses
(the soft arm's winches, valves, tracker and probe; a lab's own servos).

The line is half-duplex: each tick carries at most one packet the devices answer (the tick's cyclic
Sync Read, or a start-up step's read in its place), and its replies are read the next tick, matched to
the devices by id; a reply nobody asked for is stray, one with an error number or that its handler
refuses is counted, and every device that did not answer is missed. Broadcast writes, which no device
answers, may go out ahead of the tick's read. A release (torque off) goes out before the tick's read
request, never among its replies: `disarm_after_write` is False.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from spinal.firmware_host.boards import NEVER
from spinal.firmware_host.protocols import dynamixel as dxl
from spinal.firmware_host.transports.serial_transport import SerialPort

# A reply handler gets the device's index and its status packet; False: the reply is malformed.
Handler = Callable[[int, dxl.StatusPacket], bool]


@dataclass(frozen=True)
class BusDevice:
    """One device on the bus: its id, its name (in counters), its label (in causes), what it must be
    (in causes) and the model numbers that may answer for it."""

    id: int
    name: str
    label: str
    kind: str
    models: tuple[int, ...]


class ReplyState:
    """Per device: the tick of its last good cyclic reply, cyclic reads it left unanswered in a row, the
    alert bit of its last status (Hardware Error Status non-zero) and its last error number."""

    def __init__(self, n: int) -> None:
        self.answered_tick = np.full(n, NEVER, dtype=np.int64)
        self.missed = np.zeros(n, dtype=np.int64)
        self.alert = np.zeros(n, dtype=bool)
        self.error_number = np.zeros(n, dtype=np.int64)


class _Transaction:
    """What the packet of one tick expects back: which devices answer, and what to do with each reply."""

    def __init__(
        self,
        name: str,
        indices: list[int],
        handle: Handler,
        on_missing: Callable[[list[int]], None] | None = None,
    ) -> None:
        self.name = name
        self.indices = indices
        self.expected = frozenset(indices)
        self.handle = handle
        self.on_missing = on_missing


class DynamixelMaster:
    """One half-duplex Dynamixel 2.0 line: sends, matches replies to devices, counts what went wrong."""

    disarm_after_write = False

    def __init__(
        self,
        port: SerialPort,
        devices: Sequence[BusDevice],
        replies: ReplyState,
        cyclic: dxl.SyncReadPlan,
        on_cyclic: Handler,
    ) -> None:
        """`cyclic` is the tick's Sync Read (every device, in `devices`' order), `on_cyclic` its handler."""
        self.port = port
        self.devices = tuple(devices)
        self.replies = replies
        self.framer = dxl.Framer()
        self.ids = tuple(d.id for d in self.devices)
        self.all = list(range(len(self.devices)))
        self.cyclic = cyclic
        self._index = {d.id: i for i, d in enumerate(self.devices)}
        self._cyclic = _Transaction("Sync Read", self.all, on_cyclic)
        self._answered = np.zeros(len(self.devices), dtype=bool)
        self._sent: _Transaction | None = None
        self._line_busy = False
        self.tick = 0
        self.decoded = 0
        self.error_replies = 0
        self.bad_replies = 0
        self.stray = 0
        self.write_failures = 0
        self.timeouts = [0] * len(self.devices)

    # -- sending ----------------------------------------------------------------------------------

    def send(self, data: bytes) -> None:
        """Bytes no device answers (broadcast writes), or ahead of the tick's read."""
        if not self.port.write(data):
            self.write_failures += 1

    def expect(
        self,
        name: str,
        indices: list[int],
        handle: Handler,
        packet: bytes,
        on_missing: Callable[[list[int]], None] | None = None,
    ) -> None:
        """Send a packet the devices `indices` answer: it owns the line this tick, in place of the cyclic
        read; next tick each reply goes to `handle`, and `on_missing` hears who did not answer."""
        self.send(packet)
        self._sent = _Transaction(name, indices, handle, on_missing)
        self._line_busy = True

    def sync_read(
        self,
        name: str,
        address: int,
        length: int,
        handle: Handler,
        on_missing: Callable[[list[int]], None] | None = None,
    ) -> None:
        """One Sync Read of every device, answered next tick."""
        self.expect(name, self.all, handle, dxl.sync_read(address, length, self.ids), on_missing)

    def sync_write(self, address: int, values: list[tuple[int, int]]) -> bytes:
        """A Sync Write of a one-byte item: (device index, value) pairs (no device answers it)."""
        return dxl.sync_write(address, 1, [(self.ids[i], bytes((v,))) for i, v in values])

    def ping(self, on_model: Callable[[int, int], None], on_missing: Callable[[list[int]], None]) -> None:
        """Broadcast Ping: each device answers with its model number."""

        def handle(i: int, packet: dxl.StatusPacket) -> bool:
            reply = dxl.parse_ping_reply(packet.params)
            if reply is None:
                return False
            on_model(i, reply[0])
            return True

        self.expect("Ping", self.all, handle, dxl.ping(dxl.BROADCAST_ID), on_missing)

    def model_problem(self, i: int, model: int) -> str | None:
        """Why the device that answered as index `i` with `model` is not the one configured, if it is not."""
        d = self.devices[i]
        if model in d.models:
            return None
        return f"{d.label} is model {model}, expected a {d.kind} ({', '.join(map(str, d.models))})"

    def cycle_free(self) -> bool:
        """Whether the tick's cyclic write and read may go out: not when a start-up step's replies own
        the line this tick (which frees it for the next)."""
        if self._line_busy:
            self._line_busy = False
            return False
        return True

    def cycle(self, before: bytes = b"") -> None:
        """The tick's `before` (its Sync Write) and the cyclic Sync Read, in one port write."""
        self.send(before + self.cyclic.request)
        self._sent = self._cyclic

    # -- receiving --------------------------------------------------------------------------------

    def read(self) -> bool:
        """Drain the line, hand each status packet to the device it is from, count who did not answer;
        True when the replies were the cyclic read's."""
        self.tick += 1
        tx, self._sent = self._sent, None
        data = self.port.read()
        if not data and tx is None:
            return False
        replies = self.replies
        answered = self._answered
        answered.fill(False)
        for packet in self.framer.feed(data) if data else ():
            i = self._index.get(packet.id, -1) if type(packet) is dxl.StatusPacket else -1
            if tx is None or i not in tx.expected:
                self.stray += 1
                continue
            replies.alert[i] = bool(packet.error & dxl.ALERT_BIT)
            number = packet.error & dxl.ERROR_NUMBER_MASK
            if number:
                replies.error_number[i] = number
                self.error_replies += 1
            elif tx.handle(i, packet):
                replies.error_number[i] = 0
                answered[i] = True
                self.decoded += 1
            else:
                self.bad_replies += 1
        if tx is self._cyclic:
            self._count_cyclic()
            return True
        if tx is not None and tx.on_missing is not None:
            missing = [i for i in tx.indices if not answered[i]]
            if missing:
                tx.on_missing(missing)
        return False

    def _count_cyclic(self) -> None:
        replies = self.replies
        for i in self.all:
            if self._answered[i]:
                replies.missed[i] = 0
                replies.answered_tick[i] = self.tick
            else:
                replies.missed[i] += 1
                self.timeouts[i] += 1

    def counters(self) -> dict[str, Any]:
        f = self.framer.counters
        return {
            "decoded": self.decoded,
            "total_errors": self.error_replies + self.bad_replies + f.total_errors,
            "error_replies": self.error_replies,
            "bad_replies": self.bad_replies,
            "stray_replies": self.stray,
            "write_failures": self.write_failures,
            "timeouts": {d.name: n for d, n in zip(self.devices, self.timeouts, strict=True)},
            "framer": f.as_dict(),
        }
