"""The Lawicel (SLCAN) frame lines, for both ends: the daemon's SLCAN bus and the emulated USB adapter.

A frame is one ASCII line: `t` (11-bit id, 3 hex digits) or `T` (29-bit, 8 digits), then the length
digit 0–8 and two hex digits per data byte; `r`/`R` are the remote frames, with a length and no data.
An adapter may append a 4-digit millisecond timestamp (`Z1`). The adapter acknowledges a transmit with
`z` or `Z` and answers a bare CR with CR. Parsing is strict (python-can's parser accepts a length digit
that disagrees with the data); every function here is pure, so the loop can call it.
"""

from __future__ import annotations

import binascii
from typing import Final

from spinal.firmware_host.protocols.kernel import ERROR, EXTENDED, REMOTE, Frame

SHAPES: Final[dict[int, tuple[int, int]]] = {  # first byte: (id digits, flags)
    0x74: (3, 0),  # t
    0x54: (8, EXTENDED),  # T
    0x72: (3, REMOTE),  # r
    0x52: (8, EXTENDED | REMOTE),  # R
}
ACKS: Final = frozenset((b"", b"z", b"Z"))
TIMESTAMP_WRAP_MS: Final = 60_000
_HEX_DIGITS: Final = frozenset(b"0123456789abcdefABCDEF")
_T, _EIGHT = 0x74, 0x38


class SlcanSyntaxError(ValueError):
    """A frame line that does not follow the Lawicel grammar (an adapter answers it with BEL)."""


def parse_frame(line: bytes) -> Frame:
    """One frame line without its terminator, strictly; SlcanSyntaxError if it is not one.

    A remote frame's data is `dlc` zero bytes, so `len(data)` is its length as for a data frame."""
    shape = SHAPES.get(line[0]) if line else None
    if shape is None:
        raise SlcanSyntaxError(f"not a frame line: {line[:12]!r}")
    digits, flags = shape
    end = 1 + digits
    id_digits = line[1:end]
    if len(id_digits) != digits or not _HEX_DIGITS.issuperset(id_digits):
        raise SlcanSyntaxError(f"bad identifier in {line[:12]!r}")
    arb_id = int(id_digits, 16)
    if arb_id > (0x1FFFFFFF if flags & EXTENDED else 0x7FF):
        raise SlcanSyntaxError(f"identifier 0x{arb_id:X} out of range in {line[:12]!r}")
    if len(line) <= end:
        raise SlcanSyntaxError(f"no length digit in {line[:12]!r}")
    dlc = line[end] - 0x30
    if not 0 <= dlc <= 8:
        raise SlcanSyntaxError(f"length digit out of range in {line[:12]!r}")
    if flags & REMOTE:
        if len(line) != end + 1:
            raise SlcanSyntaxError(f"remote frame with data: {line[:12]!r}")
        return arb_id, bytes(dlc), flags
    hex_data = line[end + 1 :]
    if len(hex_data) != 2 * dlc or not _HEX_DIGITS.issuperset(hex_data):
        raise SlcanSyntaxError(f"data {hex_data[:16]!r} does not match length {dlc}")
    return arb_id, binascii.unhexlify(hex_data), flags


def parse_line(line: bytes) -> Frame | None:
    """A line an adapter sends the host: None for an acknowledgement, else `parse_frame`'s frame."""
    if line in ACKS:
        return None
    return parse_frame(line)


def parse_plain_eight(line: bytes) -> Frame | None:
    """The common line `t III 8 DD×8` parsed in one step, or None when the line is any other (then
    `parse_frame` decides; for these lines both give the same answer, a test checks it)."""
    if len(line) != 21 or line[0] != _T or line[4] != _EIGHT:
        return None
    try:
        ident = binascii.unhexlify(b"0" + line[1:4])
        data = binascii.unhexlify(line[5:])
    except (binascii.Error, ValueError):
        return None
    if ident[0] > 7:  # above 0x7FF
        return None
    return ident[0] << 8 | ident[1], data, 0


def format_frame(arb_id: int, data: bytes, flags: int, timestamp_ms: int | None = None) -> bytes:
    """The line for a classic CAN frame, without its CR; ValueError if SLCAN cannot carry it."""
    if flags & ERROR:
        raise ValueError("classic SLCAN carries no error frames")
    extended = flags & EXTENDED
    if not 0 <= arb_id <= (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"identifier 0x{arb_id:X} does not fit a {'29' if extended else '11'}-bit id")
    if len(data) > 8:
        raise ValueError(f"length {len(data)} exceeds classic CAN")
    if flags & REMOTE:
        line = (b"R%08X%d" if extended else b"r%03X%d") % (arb_id, len(data))
    else:
        head = b"T%08X%d" if extended else b"t%03X%d"
        line = head % (arb_id, len(data)) + binascii.hexlify(data).upper()
    if timestamp_ms is not None:
        line += b"%04X" % (timestamp_ms % TIMESTAMP_WRAP_MS)
    return line
