"""Known answers for the Lawicel frame-line codec both ends share (spinal.firmware_host.protocols.slcan).

The vectors are the examples of a Lawicel-compatible adapter's manual (EasySYNC USB2-F-7x01 user guide,
ES_000005 v1.3, 4.1.10 and 4.1.11: `t34580123456789ABCDEF`, `t4560`, `T1234567880123456789ABCDEF`,
`T123456780`) and of ICP DAS' I-7530 manual 4.1 (`t03F6112233445566`).
"""

from __future__ import annotations

import can
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from spinal.device_sim.slcan_adapter import decode_frame, encode_frame
from spinal.firmware_host.protocols.kernel import ERROR, EXTENDED, REMOTE
from spinal.firmware_host.protocols.slcan import (
    SlcanSyntaxError,
    format_frame,
    parse_frame,
    parse_line,
    parse_plain_eight,
)

MANUAL_VECTORS = [
    (b"t34580123456789ABCDEF", (0x345, bytes.fromhex("0123456789ABCDEF"), 0)),
    (b"t4560", (0x456, b"", 0)),
    (b"T1234567880123456789ABCDEF", (0x12345678, bytes.fromhex("0123456789ABCDEF"), EXTENDED)),
    (b"T123456780", (0x12345678, b"", EXTENDED)),
    (b"t03F6112233445566", (0x03F, bytes.fromhex("112233445566"), 0)),
]


@pytest.mark.parametrize(("line", "frame"), MANUAL_VECTORS)
def test_the_manuals_examples_parse_and_format(line: bytes, frame: tuple[int, bytes, int]) -> None:
    assert parse_frame(line) == frame
    assert format_frame(*frame) == line


def test_remote_frames_carry_their_length_and_no_data() -> None:
    assert parse_frame(b"r1232") == (0x123, bytes(2), REMOTE)
    assert parse_frame(b"R000007FF8") == (0x7FF, bytes(8), EXTENDED | REMOTE)
    assert format_frame(0x123, bytes(2), REMOTE) == b"r1232"
    with pytest.raises(SlcanSyntaxError):
        parse_frame(b"r1232AABB")


@pytest.mark.parametrize(
    "line",
    [
        b"t1232aabbcc",
        b"t12",
        b"t1239" + b"00" * 9,
        b"t800",
        b"T200000000",
        b"tG230",
        b"t1231GG",
        b"x1230",
        b"",
    ],
)
def test_malformed_lines_are_refused(line: bytes) -> None:
    with pytest.raises(SlcanSyntaxError):
        parse_frame(line)


def test_acknowledgements_are_not_frames() -> None:
    assert [parse_line(a) for a in (b"", b"z", b"Z")] == [None, None, None]


def test_what_slcan_cannot_carry_is_refused_on_formatting() -> None:
    for args in ((0x800, b"", 0), (0x20000000, b"", EXTENDED), (0x1, bytes(9), 0), (0x1, b"", ERROR)):
        with pytest.raises(ValueError):
            format_frame(*args)
    assert format_frame(0x1, b"\xab", 0, timestamp_ms=60_001) == b"t0011AB0001"


@given(st.binary(min_size=21, max_size=21))
@example(b"t7FF8" + b"F" * 16)
@example(b"t8008" + b"0" * 16)
@example(b"t1238" + b"0" * 15 + b"G")
def test_the_one_step_path_agrees_with_the_full_parser(line: bytes) -> None:
    fast = parse_plain_eight(line)
    if fast is not None:
        assert fast == parse_frame(line)
    elif line[:1] == b"t" and line[4:5] == b"8":
        with pytest.raises(SlcanSyntaxError):
            parse_frame(line)


@given(
    st.integers(0, 0x7FF),
    st.binary(max_size=8),
    st.booleans(),
)
def test_the_adapter_reads_what_the_host_writes(arb_id: int, data: bytes, extended: bool) -> None:
    """Both ends use one codec: a host line decodes in the adapter to the same frame, and back."""
    flags = EXTENDED if extended else 0
    msg = decode_frame(format_frame(arb_id, data, flags))
    assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id) == (arb_id, data, extended)
    assert encode_frame(can.Message(arbitration_id=arb_id, data=data, is_extended_id=extended)) == (
        format_frame(arb_id, data, flags)
    )
