"""Dynamixel Protocol 2.0 wire codec: packets in and out as bytes, no I/O.

Layouts follow ROBOTIS' Protocol 2.0 e-manual (emanual.robotis.com/docs/en/dxl/protocol2/):
header FF FF FD 00, id, length (u16 LE = stuffed instruction and parameters + 2 CRC bytes),
instruction, parameters, CRC-16 (u16 LE) over everything from the header on. The CRC is ROBOTIS'
`update_crc` (e-manual "CRC Calculation": polynomial 0x8005, initial value 0, not reflected, the
catalogue's CRC-16/UMTS a.k.a. BUYPASS). Byte stuffing inserts FD after every FF FF FD of the
instruction and parameters, before the length and CRC are computed. Decoders never raise: a bad
packet is a counted fault, so a noisy bus cannot stop the loop.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from spinal.firmware_host.protocols.kernel import Fault, fault_counts

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC
STATUS = 0x55
ALERT_BIT = 0x80
ERROR_NUMBER_MASK = 0x7F
# The largest packet ROBOTIS' SDK sends or accepts (TXPACKET_MAX_LEN / RXPACKET_MAX_LEN).
MAX_PACKET_BYTES = 1024
# Header (4), id, length (2) before the body; CRC (2) after it.
PREFIX_BYTES = 7
CRC_BYTES = 2
INSTRUCTION_OVERHEAD = PREFIX_BYTES + 1 + CRC_BYTES
STATUS_OVERHEAD = PREFIX_BYTES + 2 + CRC_BYTES
# RS-485 8N1: a start bit, eight data bits and a stop bit per byte.
BITS_PER_BYTE = 10
# Clear's only defined option (0x01, reset multi-turn) is followed by these fixed bytes.
CLEAR_MULTI_TURN = b"\x01\x44\x58\x4c\x22"

_PATTERN = b"\xff\xff\xfd"
_STUFFED = b"\xff\xff\xfd\xfd"


class Instruction(IntEnum):
    """Protocol 2.0 instruction bytes (e-manual table "Instruction")."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93


class ErrorNumber(IntEnum):
    """The status packet's error number (bits 0-6 of its error byte); bit 7 is the alert flag."""

    NONE = 0x00
    RESULT_FAIL = 0x01
    INSTRUCTION = 0x02
    CRC = 0x03
    DATA_RANGE = 0x04
    DATA_LENGTH = 0x05
    DATA_LIMIT = 0x06
    ACCESS = 0x07


class FactoryResetOption(IntEnum):
    """Factory Reset's parameter: what survives the reset."""

    ALL = 0xFF
    EXCEPT_ID = 0x01
    EXCEPT_ID_AND_BAUD = 0x02


class FrameFault(Fault):
    """Why the framer dropped bytes; each has its counter."""

    CRC = "crc"
    LENGTH = "length"


@dataclass(frozen=True, slots=True)
class InstructionPacket:
    """Host → device: an instruction and its (unstuffed) parameters."""

    id: int
    instruction: int
    params: bytes = b""


@dataclass(frozen=True, slots=True)
class StatusPacket:
    """Device → host: the error byte and the (unstuffed) parameters."""

    id: int
    error: int = 0
    params: bytes = b""

    @property
    def alert(self) -> bool:
        """Hardware alert: the device's Hardware Error Status is non-zero."""
        return bool(self.error & ALERT_BIT)

    @property
    def error_number(self) -> int:
        """The processing error (an ErrorNumber value), without the alert flag."""
        return self.error & ERROR_NUMBER_MASK


@dataclass(frozen=True, slots=True)
class CorruptPacket:
    """A packet whose framing held but whose check failed; kept so a device can answer a CRC error."""

    id: int
    instruction: int
    fault: FrameFault


Packet = InstructionPacket | StatusPacket


# --- CRC and stuffing -----------------------------------------------------------------------


def _crc_table() -> np.ndarray:
    """The byte-wise table of ROBOTIS' update_crc: the register after shifting in one byte from zero."""
    crc = np.arange(256, dtype=np.uint32) << 8
    for _ in range(8):
        crc = np.where(crc & 0x8000, (crc << 1) ^ 0x8005, crc << 1) & 0xFFFF
    return crc


def _word_table(byte_table: np.ndarray) -> list[int]:
    """Two bytes per step: a 16-bit register fed 16 bits is T(register ^ word), T the 2-byte CRC from zero.

    Indexed by the word as memoryview.cast("H") reads it natively, and holding the register in that
    same byte order, so the loop is one XOR and one lookup per two bytes.
    """
    v = np.arange(65536, dtype=np.uint32)
    first = byte_table[v >> 8]
    t16 = ((first << 8) & 0xFF00) ^ byte_table[(first >> 8) ^ (v & 0xFF)]
    if sys.byteorder == "big":
        return t16.tolist()
    swapped = ((v & 0xFF) << 8) | (v >> 8)
    out = t16[swapped]
    return (((out & 0xFF) << 8) | (out >> 8)).tolist()


_BYTE_TABLE = _crc_table()
_CRC_TABLE: tuple[int, ...] = tuple(_BYTE_TABLE.tolist())
_WORD_TABLE = _word_table(_BYTE_TABLE)
_NATIVE_LITTLE = sys.byteorder == "little"


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """ROBOTIS update_crc over data, continuing from crc (hand-written: no stdlib CRC has poly 0x8005)."""
    view = memoryview(data).cast("B")
    n = len(view)
    even = n & ~1
    reg = ((crc & 0xFF) << 8 | crc >> 8) if _NATIVE_LITTLE else crc
    table = _WORD_TABLE
    for word in view[:even].cast("H"):
        reg = table[reg ^ word]
    crc = ((reg & 0xFF) << 8 | reg >> 8) if _NATIVE_LITTLE else reg
    if n != even:
        crc = ((crc << 8) & 0xFF00) ^ _CRC_TABLE[(crc >> 8) ^ view[even]]
    return crc


def stuff(body: bytes) -> bytes:
    """Insert FD after each FF FF FD; the pattern cannot overlap itself, so one replace is exact."""
    return body.replace(_PATTERN, _STUFFED) if _PATTERN in body else body


def unstuff(body: bytes) -> bytes:
    """Undo `stuff`: FF FF FD FD back to FF FF FD.

    A lone FF FF FD is kept, as ROBOTIS' receivers keep it (e-manual "Processing Order of Reception",
    SDK removeStuffing): dynamixel-sdk 4.1.0's Python txPacket sends bodies unstuffed.
    """
    return body.replace(_STUFFED, _PATTERN) if _STUFFED in body else body


# --- encoding -------------------------------------------------------------------------------

_PREFIX = struct.Struct("<4sBH")
_U16 = struct.Struct("<H")
_U16_U16 = struct.Struct("<HH")


def _check_id(dxl_id: int, *, broadcast: bool) -> int:
    if 0 <= dxl_id <= MAX_ID or (broadcast and dxl_id == BROADCAST_ID):
        return dxl_id
    raise ValueError(f"id {dxl_id} outside 0..{MAX_ID}{' or broadcast 0xFE' if broadcast else ''}")


def encode_packet(dxl_id: int, body: bytes) -> bytes:
    """Frame a body (instruction byte onwards, unstuffed): stuff, set the length, append the CRC."""
    stuffed = stuff(body)
    length = len(stuffed) + CRC_BYTES
    if PREFIX_BYTES + length > MAX_PACKET_BYTES:
        raise ValueError(f"packet of {PREFIX_BYTES + length} bytes exceeds {MAX_PACKET_BYTES}")
    raw = _PREFIX.pack(HEADER, dxl_id, length) + stuffed
    return raw + _U16.pack(crc16(raw))


def encode_instruction(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """One instruction packet; raises ValueError on ids or sizes the wire cannot carry."""
    _check_id(dxl_id, broadcast=True)
    if not 0 <= instruction <= 0xFF or instruction == STATUS:
        raise ValueError(f"instruction {instruction:#x} is not an instruction")
    return encode_packet(dxl_id, bytes((instruction,)) + bytes(params))


def encode_status(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    """One status packet (instruction 0x55) with its error byte."""
    _check_id(dxl_id, broadcast=False)
    if not 0 <= error <= 0xFF:
        raise ValueError(f"error byte {error} outside 0..255")
    return encode_packet(dxl_id, bytes((STATUS, error)) + bytes(params))


def _u16(value: int, what: str) -> int:
    if not 0 <= value <= 0xFFFF:
        raise ValueError(f"{what} {value} outside 0..65535")
    return value


def ping(dxl_id: int) -> bytes:
    """Ping one device, or every device with BROADCAST_ID; answered whatever the status return level."""
    return encode_instruction(dxl_id, Instruction.PING)


def read(dxl_id: int, address: int, length: int) -> bytes:
    """Read `length` bytes of the control table from `address`."""
    params = _U16_U16.pack(_u16(address, "address"), _u16(length, "length"))
    return encode_instruction(_check_id(dxl_id, broadcast=False), Instruction.READ, params)


def write(dxl_id: int, address: int, data: bytes) -> bytes:
    """Write data (little-endian field values) to the control table from `address`."""
    return encode_instruction(dxl_id, Instruction.WRITE, _U16.pack(_u16(address, "address")) + bytes(data))


def reg_write(dxl_id: int, address: int, data: bytes) -> bytes:
    """Register a write to run on the next Action."""
    params = _U16.pack(_u16(address, "address")) + bytes(data)
    return encode_instruction(dxl_id, Instruction.REG_WRITE, params)


def action(dxl_id: int = BROADCAST_ID) -> bytes:
    """Run the writes registered by Reg Write (usually broadcast, so devices move together)."""
    return encode_instruction(dxl_id, Instruction.ACTION)


def factory_reset(dxl_id: int, option: int = FactoryResetOption.EXCEPT_ID_AND_BAUD) -> bytes:
    """Reset the control table to factory values; option says whether ID and baud rate survive."""
    if option not in FactoryResetOption._value2member_map_:
        raise ValueError(f"factory reset option {option:#x} is not 0x01, 0x02 or 0xFF")
    return encode_instruction(dxl_id, Instruction.FACTORY_RESET, bytes((option,)))


def reboot(dxl_id: int) -> bytes:
    """Reboot the device (the only way to clear a hardware-error shutdown)."""
    return encode_instruction(dxl_id, Instruction.REBOOT)


def clear(dxl_id: int, params: bytes = CLEAR_MULTI_TURN) -> bytes:
    """Clear: by default option 0x01 with its fixed bytes, resetting the multi-turn count."""
    return encode_instruction(dxl_id, Instruction.CLEAR, params)


def sync_read(address: int, length: int, ids: Sequence[int]) -> bytes:
    """One broadcast Sync Read: every listed device answers in the order listed."""
    head = _U16_U16.pack(_u16(address, "address"), _u16(length, "length"))
    body = bytes(_check_id(i, broadcast=False) for i in ids)
    return encode_instruction(BROADCAST_ID, Instruction.SYNC_READ, head + body)


def sync_write(address: int, length: int, items: Iterable[tuple[int, bytes]]) -> bytes:
    """One broadcast Sync Write of `length` bytes at `address` per device: (id, data) pairs."""
    parts = [_U16_U16.pack(_u16(address, "address"), _u16(length, "length"))]
    for dxl_id, data in items:
        if len(data) != length:
            raise ValueError(f"id {dxl_id}: {len(data)} bytes for a {length}-byte sync write")
        parts.append(bytes((_check_id(dxl_id, broadcast=False),)) + bytes(data))
    return encode_instruction(BROADCAST_ID, Instruction.SYNC_WRITE, b"".join(parts))


def bulk_read(items: Iterable[tuple[int, int, int]]) -> bytes:
    """One broadcast Bulk Read: (id, address, length) per device, answered in the order listed."""
    params = b"".join(
        bytes((_check_id(i, broadcast=False),)) + _U16_U16.pack(_u16(a, "address"), _u16(n, "length"))
        for i, a, n in items
    )
    return encode_instruction(BROADCAST_ID, Instruction.BULK_READ, params)


def bulk_write(items: Iterable[tuple[int, int, bytes]]) -> bytes:
    """One broadcast Bulk Write: (id, address, data) per device."""
    params = b"".join(
        bytes((_check_id(i, broadcast=False),))
        + _U16_U16.pack(_u16(a, "address"), _u16(len(d), "length"))
        + bytes(d)
        for i, a, d in items
    )
    return encode_instruction(BROADCAST_ID, Instruction.BULK_WRITE, params)


# --- parameter parsing (device side) ---------------------------------------------------------

_PING_REPLY = struct.Struct("<HB")


def parse_read(params: bytes) -> tuple[int, int] | None:
    """Read's (address, length), or None if the parameters are not exactly four bytes."""
    return _U16_U16.unpack(params) if len(params) == 4 else None


def parse_write(params: bytes) -> tuple[int, bytes] | None:
    """Write's or Reg Write's (address, data), or None without an address."""
    if len(params) < 2:
        return None
    return _U16.unpack_from(params)[0], bytes(params[2:])


def parse_sync_read(params: bytes) -> tuple[int, int, bytes] | None:
    """Sync Read's (address, length, ids)."""
    if len(params) < 5:
        return None
    address, length = _U16_U16.unpack_from(params)
    return address, length, bytes(params[4:])


def parse_sync_write(params: bytes) -> tuple[int, int, list[tuple[int, bytes]]] | None:
    """Sync Write's (address, length, [(id, data)]), or None if the blocks do not divide evenly."""
    if len(params) < 4:
        return None
    address, length = _U16_U16.unpack_from(params)
    block = length + 1
    rest = len(params) - 4
    if length == 0 or rest == 0 or rest % block:
        return None
    blocks = [(params[i], bytes(params[i + 1 : i + block])) for i in range(4, len(params), block)]
    return address, length, blocks


def parse_bulk_read(params: bytes) -> list[tuple[int, int, int]] | None:
    """Bulk Read's [(id, address, length)]."""
    if not params or len(params) % 5:
        return None
    return [(params[i], *_U16_U16.unpack_from(params, i + 1)) for i in range(0, len(params), 5)]


def parse_bulk_write(params: bytes) -> list[tuple[int, int, bytes]] | None:
    """Bulk Write's [(id, address, data)], or None if a block runs past the end."""
    items = []
    i, n = 0, len(params)
    while i < n:
        if n - i < 5:
            return None
        address, length = _U16_U16.unpack_from(params, i + 1)
        end = i + 5 + length
        if length == 0 or end > n:
            return None
        items.append((params[i], address, bytes(params[i + 5 : end])))
        i = end
    return items or None


def parse_ping_reply(params: bytes) -> tuple[int, int] | None:
    """A Ping status's (model number, firmware version)."""
    return _PING_REPLY.unpack(params) if len(params) == 3 else None


# --- decoding ---------------------------------------------------------------------------------


def _valid_id(dxl_id: int) -> bool:
    return dxl_id <= MAX_ID or dxl_id == BROADCAST_ID


def decode(raw: bytes | bytearray | memoryview) -> InstructionPacket | StatusPacket | FrameFault:
    """Parse exactly one packet; never raises, returns the FrameFault that rejects it instead."""
    try:
        raw = bytes(raw)
    except TypeError:
        return FrameFault.LENGTH
    if len(raw) < INSTRUCTION_OVERHEAD or not raw.startswith(HEADER):
        return FrameFault.LENGTH
    dxl_id = raw[4]
    length = raw[5] | raw[6] << 8
    if not _valid_id(dxl_id) or length < 3 or PREFIX_BYTES + length != len(raw):
        return FrameFault.LENGTH
    if crc16(raw[:-CRC_BYTES]) != raw[-2] | raw[-1] << 8:
        return FrameFault.CRC
    return _build(dxl_id, raw[PREFIX_BYTES:-CRC_BYTES])


def _build(dxl_id: int, stuffed_body: bytes) -> InstructionPacket | StatusPacket | FrameFault:
    body = unstuff(stuffed_body)
    if body[0] == STATUS:
        if len(body) < 2 or dxl_id > MAX_ID:
            return FrameFault.LENGTH
        return StatusPacket(dxl_id, body[1], body[2:])
    return InstructionPacket(dxl_id, body[0], body[1:])


def _header_start_at_end(buf: bytearray) -> int:
    """How many trailing bytes could begin a header split across reads (FF, FF FF or FF FF FD)."""
    if buf.endswith(_PATTERN):
        return 3
    if buf.endswith(b"\xff\xff"):
        return 2
    return int(buf.endswith(b"\xff"))


@dataclass(slots=True)
class FramerCounters:
    """What the framer passed and dropped, for telemetry."""

    packets: int = 0
    discarded_bytes: int = 0
    faults: dict[FrameFault, int] = field(default_factory=lambda: fault_counts(FrameFault))

    @property
    def total_errors(self) -> int:
        return sum(self.faults.values())

    def as_dict(self) -> dict[str, int]:
        return {
            "packets": self.packets,
            "discarded_bytes": self.discarded_bytes,
            **{fault.value: n for fault, n in self.faults.items()},
            "total_errors": self.total_errors,
        }


class Framer:
    """Cuts a byte stream into packets: resynchronises on the next header after garbage, never raises.

    A header whose packet is still incomplete is abandoned as soon as a later complete, CRC-valid
    packet is buffered (a stuffed body cannot contain a header, and a false one would need its CRC to
    match by chance), so a false header in noise delays nothing that arrived whole. With
    keep_corrupt, packets whose CRC fails come back as CorruptPacket so an emulated device can answer
    them with a CRC error.
    """

    def __init__(self, *, max_packet: int = MAX_PACKET_BYTES, keep_corrupt: bool = False) -> None:
        if not INSTRUCTION_OVERHEAD <= max_packet <= MAX_PACKET_BYTES:
            raise ValueError(f"max_packet {max_packet} outside {INSTRUCTION_OVERHEAD}..{MAX_PACKET_BYTES}")
        self._max = max_packet
        self._keep_corrupt = keep_corrupt
        self._buf = bytearray()
        self.counters = FramerCounters()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    @staticmethod
    def encode(packet: Packet) -> bytes:
        """The bytes of one packet on the wire (the serial transports' framer interface)."""
        if isinstance(packet, StatusPacket):
            return encode_status(packet.id, packet.error, packet.params)
        return encode_instruction(packet.id, packet.instruction, packet.params)

    def reset(self) -> None:
        """Forget a partial packet (e.g. after reopening the port)."""
        self.counters.discarded_bytes += len(self._buf)
        self._buf.clear()

    def _check(self, h: int) -> int:
        """Total size of the packet whose header is at h; 0 if it is still incomplete, -1 if impossible."""
        buf = self._buf
        if len(buf) - h < PREFIX_BYTES:
            return 0
        length = buf[h + 5] | buf[h + 6] << 8
        if not _valid_id(buf[h + 4]) or length < 3 or PREFIX_BYTES + length > self._max:
            return -1
        total = PREFIX_BYTES + length
        return total if len(buf) - h >= total else 0

    def _crc_ok(self, h: int, total: int) -> bool:
        buf = self._buf
        end = h + total
        return crc16(memoryview(buf)[h : end - CRC_BYTES]) == buf[end - 2] | buf[end - 1] << 8

    def _complete_after(self, h: int) -> int:
        """Start of the first complete, CRC-valid packet after h, or -1."""
        buf = self._buf
        q = buf.find(HEADER, h + 1)
        while q >= 0:
            total = self._check(q)
            if total > 0 and self._crc_ok(q, total):
                return q
            q = buf.find(HEADER, q + 1)
        return -1

    def feed(self, data: bytes | bytearray | memoryview) -> list[Packet | CorruptPacket]:
        """Append received bytes; return every packet they complete, in order."""
        out: list[Packet | CorruptPacket] = []
        try:
            self._buf += data
        except TypeError:
            return out
        buf = self._buf
        n = len(buf)
        counters = self.counters
        faults = counters.faults
        pos = 0
        while True:
            h = buf.find(HEADER, pos)
            if h < 0:
                cut = max(pos, n - _header_start_at_end(buf))
                counters.discarded_bytes += cut - pos
                pos = cut
                break
            counters.discarded_bytes += h - pos
            pos = h
            if n - h < PREFIX_BYTES:
                break
            dxl_id = buf[h + 4]
            length = buf[h + 5] | buf[h + 6] << 8
            end = h + PREFIX_BYTES + length
            if (dxl_id > MAX_ID and dxl_id != BROADCAST_ID) or length < 3 or end - h > self._max:
                faults[FrameFault.LENGTH] += 1
                counters.discarded_bytes += 1
                pos = h + 1
                continue
            if end > n:
                later = self._complete_after(h)
                if later < 0:
                    break
                faults[FrameFault.LENGTH] += 1
                counters.discarded_bytes += later - h
                pos = later
                continue
            with memoryview(buf) as view:
                crc_ok = crc16(view[h : end - CRC_BYTES]) == buf[end - 2] | buf[end - 1] << 8
                body = view[h + PREFIX_BYTES : end - CRC_BYTES].tobytes() if crc_ok else b""
            if not crc_ok:
                faults[FrameFault.CRC] += 1
                if self._keep_corrupt:
                    out.append(CorruptPacket(dxl_id, buf[h + PREFIX_BYTES], FrameFault.CRC))
                counters.discarded_bytes += 1
                pos = h + 1
                continue
            pos = end
            if _STUFFED in body:
                body = body.replace(_STUFFED, _PATTERN)
            if body[0] != STATUS:
                out.append(InstructionPacket(dxl_id, body[0], body[1:]))
            elif len(body) >= 2 and dxl_id <= MAX_ID:
                out.append(StatusPacket(dxl_id, body[1], body[2:]))
            else:
                faults[FrameFault.LENGTH] += 1
                counters.discarded_bytes += end - h
                continue
            counters.packets += 1
        del buf[:pos]
        return out


# --- the loop's per-tick fast paths -----------------------------------------------------------

_FIELD_CODES = {
    (1, False): "B",
    (1, True): "b",
    (2, False): "H",
    (2, True): "h",
    (4, False): "I",
    (4, True): "i",
}


def field_format(size: int, signed: bool) -> str:
    """The struct code of a little-endian control table item of 1, 2 or 4 bytes."""
    code = _FIELD_CODES.get((size, signed))
    if code is None:
        raise ValueError(f"field size {size} is not 1, 2 or 4 bytes")
    return code


class SyncWriteEncoder:
    """The tick's Sync Write of one field to a fixed list of devices, packed into a reused buffer."""

    def __init__(self, address: int, size: int, ids: Sequence[int], *, signed: bool = False) -> None:
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"sync write needs distinct ids, got {list(ids)}")
        self.address = _u16(address, "address")
        self.size = size
        self.ids = tuple(_check_id(i, broadcast=False) for i in ids)
        code = field_format(size, signed)
        self._struct = struct.Struct("<BHH" + ("B" + code) * len(ids))
        self._id_slots = list(self.ids)
        self._buf = bytearray(PREFIX_BYTES + self._struct.size + CRC_BYTES)
        _PREFIX.pack_into(self._buf, 0, HEADER, BROADCAST_ID, self._struct.size + CRC_BYTES)
        self._args: list[int] = [Instruction.SYNC_WRITE, self.address, size]
        for dxl_id in self.ids:
            self._args += (dxl_id, 0)

    def encode(self, values: Sequence[int]) -> bytes:
        """The packet for these raw field values (one per id, in order); ValueError if one does not fit."""
        args = self._args
        if len(values) != len(self.ids):
            raise ValueError(f"{len(values)} values for {len(self.ids)} ids")
        args[4::2] = values
        buf = self._buf
        try:
            self._struct.pack_into(buf, PREFIX_BYTES, *args)
        except struct.error as exc:
            raise ValueError(f"sync write values {list(values)} do not fit {self.size}-byte fields") from exc
        if buf.find(_PATTERN, PREFIX_BYTES, len(buf) - CRC_BYTES) >= 0:
            return encode_packet(BROADCAST_ID, bytes(buf[PREFIX_BYTES:-CRC_BYTES]))
        _U16.pack_into(buf, len(buf) - CRC_BYTES, crc16(memoryview(buf)[:-CRC_BYTES]))
        return bytes(buf)


class SyncReadPlan:
    """The tick's Sync Read: the request (built once) and the unpacking of each device's reply."""

    def __init__(self, address: int, length: int, ids: Sequence[int], layout: str | None = None) -> None:
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"sync read needs distinct ids, got {list(ids)}")
        self.address = address
        self.length = length
        self.ids = tuple(ids)
        self.request = sync_read(address, length, self.ids)
        self._layout = struct.Struct("<" + (layout or f"{length}s"))
        if self._layout.size != length:
            raise ValueError(f"layout {layout!r} is {self._layout.size} bytes, not {length}")

    def unpack(self, status: StatusPacket) -> tuple | None:
        """Field values of one reply, or None if it carries an error number or the wrong length."""
        if status.error & ERROR_NUMBER_MASK or len(status.params) != self.length:
            return None
        return self._layout.unpack(status.params)


# --- bus time ---------------------------------------------------------------------------------


def wire_time_s(n_bytes: int, baud: int) -> float:
    """Seconds n bytes occupy an RS-485 8N1 line."""
    return n_bytes * BITS_PER_BYTE / baud


def worst_case_stuffed(n_body: int) -> int:
    """Bytes a body of n bytes can grow to: one FD per FF FF FD, so at most one per three bytes."""
    return n_body + n_body // 3


@dataclass(frozen=True, slots=True)
class TickBusTime:
    """What one tick's traffic costs on the half-duplex line, against its period."""

    baud: int
    period_s: float
    tx_bytes: int
    rx_bytes: int
    return_delay_s: float
    wire_s: float
    total_s: float

    @property
    def fits(self) -> bool:
        return self.total_s <= self.period_s

    @property
    def utilisation(self) -> float:
        return self.total_s / self.period_s

    def describe(self) -> str:
        """One line for a refusal or a log: the figure and the budget."""
        return (
            f"{self.total_s * 1e3:.3f} ms per tick at {self.baud} baud ({self.tx_bytes} B out, "
            f"{self.rx_bytes} B back, {self.return_delay_s * 1e3:.3f} ms of return delays) "
            f"against a {self.period_s * 1e3:.3f} ms period"
        )


def tick_bus_time(
    *,
    baud: int,
    period_s: float,
    write_ids: int,
    write_size: int,
    read_ids: int,
    read_size: int,
    return_delays_s: Sequence[float] | float,
    worst_case: bool = True,
) -> TickBusTime:
    """Wire time of one Sync Write, one Sync Read and its replies, with each replier's return delay.

    worst_case counts the most stuffing each packet could need, so a config that fits always fits.
    """
    if baud <= 0 or period_s <= 0:
        raise ValueError("baud and period must be positive")
    if isinstance(return_delays_s, int | float):
        delays = [float(return_delays_s)] * read_ids
    else:
        delays = list(return_delays_s)
    if len(delays) != read_ids:
        raise ValueError(f"{len(delays)} return delays for {read_ids} replying devices")
    grow = worst_case_stuffed if worst_case else (lambda n: n)
    tx = 0
    if write_ids:
        tx += PREFIX_BYTES + grow(1 + 4 + write_ids * (1 + write_size)) + CRC_BYTES
    rx = 0
    if read_ids:
        tx += PREFIX_BYTES + grow(1 + 4 + read_ids) + CRC_BYTES
        rx = read_ids * (PREFIX_BYTES + grow(2 + read_size) + CRC_BYTES)
    wire = wire_time_s(tx + rx, baud)
    delay = float(sum(delays))
    return TickBusTime(baud, period_s, tx, rx, delay, wire, wire + delay)
