"""ScienceMode 4's hot path against the third-party `science_mode_4` host (mutants of sciencemode4.py the
rest of the suite let through): a pulse whose words hold an 81 is escaped (a random test hit it about
3 % of the time), and no code past ±150 mA reaches the wire."""

from __future__ import annotations

import math

import pytest
from test_sciencemode4_peer import their_config, theirs

from spinal.firmware_host.protocols import sciencemode4 as sm


@pytest.mark.parametrize("width_us", [2064, 2070, 2079])
def test_a_pulse_word_holding_81_is_escaped_as_the_peer_escapes_it(width_us: int) -> None:
    # A width of 0x81x µs puts 81 in the top byte of both phases' words.
    ours = sm.encode_biphasic_config(5, 1, 9.0, width_us)
    assert b"\x81\xd4" in ours
    assert ours == theirs(their_config(1, 0, True, sm.biphasic_points(9.0, width_us)), 5)
    assert ours == sm.encode(sm.LlChannelConfig(1, 0, True, sm.biphasic_points(9.0, width_us)), 5)


def test_a_negative_phase_holding_81_is_escaped_too() -> None:
    # 90 mA: the −90 mA phase's code 120 (2·I + 300) with width nibble 8 makes 81 in its word.
    ours = sm.encode_biphasic_config(0, 0, 90.0, 200)
    assert ours == theirs(their_config(0, 0, True, sm.biphasic_points(90.0, 200)), 0)
    assert ours.count(b"\x81\xd4") == 1


def test_the_known_answer_bytes_of_an_escaped_pulse() -> None:
    # By hand: F0, length 27 and CRC 0x315A each as 81, byte ^ 55; 14 02 (packet 5 << 10 | command 2,
    # Ll_Channel_Config), A2 (execute, channel 1, 3 points), then the words 2064 µs << 20 | (18 + 300) << 10
    # = 81 04 F8 00, 100 µs at 0 mA = 06 44 B0 00, and 2064 µs at code 282 = 81 04 68 00, each 81 as 81 D4.
    assert sm.encode_biphasic_config(5, 1, 9.0, 2064) == bytes.fromhex(
        "f0 81 55 81 4e 81 64 81 0f 14 02 a2 81 d4 04 f8 00 06 44 b0 00 81 d4 04 68 00 0f"
    )


@pytest.mark.parametrize("current_ma", [150.5, 151.0, 300.0, 1e6])
def test_no_code_past_150_ma(current_ma: float) -> None:
    with pytest.raises(ValueError, match="outside what the wire carries"):
        sm.encode_biphasic_config(0, 0, current_ma, 200)
    with pytest.raises(ValueError, match=r"not a 0\.5 mA step within"):
        sm.current_code(current_ma)
    with pytest.raises(ValueError, match=r"not a 0\.5 mA step within"):
        sm.current_code(-current_ma)


def test_the_code_range_ends_at_150_ma() -> None:
    assert sm.current_code(150.0) == 600 and sm.current_code(-150.0) == 0 and sm.current_code(0.0) == 300
    assert sm.encode_biphasic_config(0, 0, 150.0, 200) == sm.encode(
        sm.LlChannelConfig(0, 0, True, sm.biphasic_points(150.0, 200)), 0
    )


# --- the hot path's other bounds, the acks, the counters, the budget --------------------------------


@pytest.mark.parametrize(
    "args",
    [
        {"channel": 4},
        {"channel": -1},
        {"connector": 2},
        {"packet_number": 64},
        {"packet_number": -1},
        {"width_us": 4096},
        {"gap_us": 4096},
        {"width_us": -1},
    ],
)
def test_the_hot_path_refuses_each_field_past_its_range_alone(args: dict[str, int]) -> None:
    call = {"packet_number": 0, "channel": 0, "current_ma": 9.0, "width_us": 200, "connector": 0}
    call["gap_us"] = 100
    with pytest.raises(ValueError, match="is outside what the wire carries"):
        sm.encode_biphasic_config(**{**call, **args})


def test_the_hot_path_accepts_each_fields_last_value() -> None:
    for number, channel, connector, width, gap in [(63, 3, 1, 4095, 4095), (0, 0, 0, 0, 0)]:
        shape = sm.biphasic_points(9.0, width, gap)
        assert sm.encode_biphasic_config(number, channel, 9.0, width, connector, gap) == sm.encode(
            sm.LlChannelConfig(channel, connector, True, shape), number
        )


def test_negative_pulse_currents_are_refused_in_words() -> None:
    words = r"^pulse current -1\.0 mA must not be negative \(the shape gives the sign\)$"
    with pytest.raises(ValueError, match=words):
        sm.biphasic_points(-1.0, 200)


def test_quantising_keeps_the_sign_and_never_rounds_up() -> None:
    assert math.copysign(1.0, sm.quantize_current(0.0)) == 1.0
    assert math.copysign(1.0, sm.quantize_current(0.2)) == 1.0
    assert sm.quantize_current(0.7) == 0.5 and sm.quantize_current(-0.7) == -0.5


@pytest.mark.parametrize(
    "args", [(64, 0, 1, 0), (-1, 0, 1, 0), (0, 256, 1, 0), (0, -1, 1, 0), (0, 0, 16, 0), (0, 0, 1, 16)]
)
def test_the_ack_hot_path_refuses_each_field_past_its_range_alone(args: tuple[int, int, int, int]) -> None:
    with pytest.raises(ValueError, match=r"^ack \(.*\) is outside what the wire carries$"):
        sm.encode_channel_config_ack(*args)


def test_the_ack_hot_path_equals_the_general_encoder_at_its_bounds() -> None:
    assert sm.encode_channel_config_ack(5, 0, 2) == sm.encode(sm.LlChannelConfigAck(0, 2, 0), 5)
    assert sm.encode_channel_config_ack(63, 255, 15, 15) == sm.encode(sm.LlChannelConfigAck(255, 15, 15), 63)


def result_only(command: int, data: bytes) -> object:
    (packet,) = sm.Framer().feed(sm.encode_packet(command, 1, data))
    return sm.decode(packet)


def test_result_only_acks_take_their_first_byte() -> None:
    assert result_only(sm.Cmd.LL_STOP_ACK, b"\x05\x07") == sm.LlStopAck(5)
    assert result_only(sm.Cmd.RESET_ACK, b"\x00") == sm.ResetAck(0)
    assert isinstance(result_only(sm.Cmd.LL_STOP_ACK, b""), sm.DecodeError)


def test_counters_count_and_report_under_their_names() -> None:
    framer = sm.Framer()
    good = sm.encode(sm.LlStop(), 1)
    bad = bytearray(good)
    bad[6] ^= 0x01  # the CRC's high byte (bytes 1-8: 81, value ^ 55 for length and CRC)
    framer.feed(b"\x00" + good + bytes(bad) + good)
    assert framer.counters.as_dict() == {
        "packets": 2,
        "bad_crc": 1,
        "bad_length": 0,
        "bad_stuffing": 0,
        "oversize": 0,
        "skipped_bytes": 1 + len(bad) - 1,  # the 00, and the dropped frame after its start byte
        "errors": 1,
    }
    counters = sm.DecodeCounters()
    for result in (sm.LlStop(), sm.LlStop(), sm.DecodeError(sm.DecodeFault.WRONG_LENGTH, 0, 0, b"")) * 2:
        counters.record(result)
    assert counters.decoded == 4 and counters.errors[sm.DecodeFault.WRONG_LENGTH] == 2


def test_the_serial_budget_without_acks_and_at_its_best_case() -> None:
    # 3 points: 13 data bytes, 15 in the body; its ack 3 data bytes, 5 in the body.
    assert sm.serial_bytes_per_tick(2, with_acks=False) == 2 * 40
    assert sm.serial_bytes_per_tick(2, worst_case=False) == 2 * ((10 + 15) + (10 + 5))
    assert sm.serial_bytes_per_tick(1, 1, worst_case=False, with_acks=False) == 10 + 7
    for baud, bits in [(0, 11), (-1, 11), (115_200, 0)]:
        with pytest.raises(ValueError, match=r"^baud and bits per character must be positive$"):
            sm.serial_time_s(10, baud, bits)
    assert sm.serial_time_s(10, 1, 1) == 10.0


def test_a_shapes_leading_phase() -> None:
    pt = sm.Point
    assert sm.pulse_current_width(()) == (0.0, 0)
    assert sm.pulse_current_width((pt(100, 0.0),)) == (0.0, 0), "no current: no width"
    assert sm.pulse_current_width((pt(100, 0.0), pt(200, 5.0), pt(50, 0.0))) == (5.0, 200)
    assert sm.pulse_current_width((pt(100, -5.0), pt(150, -5.0), pt(100, 0.0), pt(90, -5.0))) == (5.0, 250)


def test_the_serial_budget_uses_the_points_and_the_character_size_given() -> None:
    # One point: 5 data bytes, 7 in the body (10 + 14 worst case); its ack 10 + 10.
    assert sm.serial_budget(2, 25.0, points_per_config=1).bytes_per_tick == 2 * ((10 + 14) + (10 + 10))
    budget = sm.serial_budget(2, 25.0, baud=1000, bits_per_char=10)
    assert budget.seconds_per_tick == pytest.approx(120 * 10 / 1000) and budget.period_s == 0.04


def test_an_ack_holding_f0_is_escaped_as_the_general_encoder_does() -> None:
    for result, channel, connector in [(0xF0, 0, 0), (0, 0, 0xF), (0x0F, 1, 0)]:
        ours = sm.encode_channel_config_ack(1, result, channel, connector)
        assert ours == sm.encode(sm.LlChannelConfigAck(result, channel, connector), 1)
        assert ours.count(0xF0) == 1 and ours.count(0x0F) == 1, "only the frame's own start and stop"


def test_a_measurement_ack_short_of_its_samples_is_a_decode_error() -> None:
    data = bytes((0, 0x01, int(sm.Measurement.STIM_CURRENT))) + bytes(2 + 2 * 127)
    result = result_only(sm.Cmd.LL_CHANNEL_CONFIG_ACK, data)
    assert isinstance(result, sm.DecodeError)


def test_a_version_of_the_wrong_shape_is_refused_in_words() -> None:
    with pytest.raises(ValueError, match=r"^a version is \(major, minor, revision\), got \(1, 2\)$"):
        sm.encode(sm.GetExtendedVersionAck(0, (1, 2), (4, 0, 0)), 1)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("channel", "connector", "points", "words"),
    [
        (4, 0, (sm.Point(200, 9.0),), r"^4 outside 0\.\.3$"),
        (0, 2, (sm.Point(200, 9.0),), r"^2 outside 0\.\.1$"),
        (0, 0, (sm.Point(4096, 9.0),), r"^point duration 4096 µs outside 0\.\.4095$"),
        (0, 0, (sm.Point(200, 9.0, 4),), r"^interpolation 4 does not fit 2 bits$"),
    ],
)
def test_the_general_encoder_refuses_a_config_the_wire_cannot_carry(
    channel: int, connector: int, points: tuple[sm.Point, ...], words: str
) -> None:
    with pytest.raises(ValueError, match=words):
        sm.encode(sm.LlChannelConfig(channel, connector, True, points), 0)


def test_the_general_encoder_takes_each_fields_last_value() -> None:
    wire = sm.encode(sm.LlChannelConfig(3, 1, True, (sm.Point(4095, 9.0, 3),)), 0)
    (packet,) = sm.Framer().feed(wire)
    assert sm.decode(packet) == sm.LlChannelConfig(3, 1, True, (sm.Point(4095, 9.0, 3),))


@pytest.mark.parametrize(
    ("ack", "words"),
    [
        (sm.LlChannelConfigAck(0, 16, 0), r"^16 outside 0\.\.15$"),
        (sm.LlChannelConfigAck(0, 0, 16), r"^16 outside 0\.\.15$"),
        (
            sm.LlChannelConfigAck(0, 0, 0, sm.Measurement.STIM_CURRENT, 10, (0,) * 127),
            r"^a measurement carries 128 samples, got 127$",
        ),
    ],
)
def test_the_general_ack_encoder_refuses_what_the_wire_cannot_carry(
    ack: sm.LlChannelConfigAck, words: str
) -> None:
    with pytest.raises(ValueError, match=words):
        sm.encode(ack, 0)


def test_decode_errors_keep_the_packet_they_refused() -> None:
    unknown = result_only(0x06, b"\x01\x02")
    assert unknown == sm.DecodeError(sm.DecodeFault.UNKNOWN_COMMAND, 0x06, 1, b"\x01\x02")
    short = result_only(sm.Cmd.LL_STOP_ACK, b"")
    assert short == sm.DecodeError(sm.DecodeFault.WRONG_LENGTH, int(sm.Cmd.LL_STOP_ACK), 1, b"")


def header(length: int, marks: tuple[int, int, int, int] = (0x81, 0x81, 0x81, 0x81)) -> bytes:
    """A frame start and header claiming `length`, with the given bytes where the four 81s belong."""
    hi, lo = (length >> 8) ^ 0x55, (length & 0xFF) ^ 0x55
    return bytes((0xF0, marks[0], hi, marks[1], lo, marks[2], 0x55, marks[3], 0x55))


@pytest.mark.parametrize(
    "marks", [(0x00, 0x81, 0x81, 0x81), (0x81, 0x00, 0x81, 0x81), (0x81, 0x81, 0x81, 0x00)]
)
def test_a_header_missing_one_81_is_bad_stuffing_and_the_next_packet_arrives(marks: tuple[int, ...]) -> None:
    framer = sm.Framer()
    good = sm.encode(sm.LlStop(), 3)
    (packet,) = framer.feed(header(12, marks) + good)  # type: ignore[arg-type]
    assert sm.decode(packet) == sm.LlStop() and packet.number == 3
    assert (framer.counters.bad_stuffing, framer.counters.errors) == (1, 1)
    framer.feed(header(12, marks) + header(12, marks) + good)  # type: ignore[arg-type]
    assert framer.counters.bad_stuffing == 3


def test_an_oversize_length_is_counted_once_and_the_largest_allowed_waits_for_its_bytes() -> None:
    framer = sm.Framer()
    good = sm.encode(sm.LlStop(), 4)
    (packet,) = framer.feed(header(sm.MAX_PACKET_SIZE + 1) + good)
    assert packet.number == 4 and framer.counters.oversize == 1
    framer.feed(header(sm.MAX_PACKET_SIZE + 1) + header(sm.MAX_PACKET_SIZE + 1) + good)
    assert framer.counters.oversize == 3
    waiting = sm.Framer()
    assert waiting.feed(header(sm.MAX_PACKET_SIZE)) == []
    assert waiting.counters.oversize == 0 and waiting.counters.errors == 0


def test_a_stray_start_byte_right_before_a_packet_loses_nothing() -> None:
    framer = sm.Framer()
    (packet,) = framer.feed(b"\xf0" + sm.encode(sm.LlStop(), 5))
    assert packet.number == 5 and framer.counters.bad_stuffing == 1
