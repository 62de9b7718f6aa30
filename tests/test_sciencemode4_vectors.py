"""Known-answer vectors for the ScienceMode 4 codec, written from Hasomed's public C library.

Each expected packet is spelled out byte by byte from the owner's layouts (smpt_packet_internal.c:
F0, length and checksum always stuffed, stuffed body, 0F; smpt_ll_packet_client.c: the point
packing), and its checksum is checked against a bit-by-bit CRC-16/XMODEM written here from the
algorithm's definition, not against the codec's own CRC.
"""

from __future__ import annotations

import pytest

from spinal.firmware_host.protocols import sciencemode4 as sm


def reference_crc(data: bytes) -> int:
    """CRC-16/XMODEM by its definition: poly 0x1021, init 0, MSB first, no reflection, no final xor."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def header_crc(packet: bytes) -> int:
    return (packet[6] ^ 0x55) << 8 | (packet[8] ^ 0x55)


def header_length(packet: bytes) -> int:
    return (packet[2] ^ 0x55) << 8 | (packet[4] ^ 0x55)


def test_crc_check_value() -> None:
    assert reference_crc(b"123456789") == 0x31C3
    assert sm.crc16_xmodem(b"123456789") == 0x31C3
    assert sm.crc16_xmodem(b"") == 0


@pytest.mark.parametrize(
    ("raw", "stuffed"),
    [
        (b"", b""),
        (b"\x00\x01\x02", b"\x00\x01\x02"),
        (b"\xf0", b"\x81\xa5"),  # F0 ^ 55 = A5
        (b"\x0f", b"\x81\x5a"),  # 0F ^ 55 = 5A
        (b"\x81", b"\x81\xd4"),  # 81 ^ 55 = D4
        (b"\x81\xa5", b"\x81\xd4\xa5"),  # an escape-looking pair in the data is not an escape
        (b"\x12\xf0\x0f\x81\x34", b"\x12\x81\xa5\x81\x5a\x81\xd4\x34"),
    ],
)
def test_stuffing_examples(raw: bytes, stuffed: bytes) -> None:
    assert sm.stuff(raw) == stuffed
    assert sm.unstuff(stuffed) == raw


@pytest.mark.parametrize("bad", [b"\x81", b"\x00\x81", b"\x81\x00", b"\x81\x81\xd4", b"\x81\xf0"])
def test_bad_escapes_are_refused(bad: bytes) -> None:
    assert sm.unstuff(bad) is None


# Get_Device_Id (52), packet number 1: word 1 << 10 | 52 = 0x0434, no data, length 12 = 0x000C.
GET_DEVICE_ID_1 = bytes.fromhex("f0 8155 8159 81ef 8146 0434 0f")

# Ll_Init (0), packet number 60, default high voltage, no measurement: word 60 << 10 = 0xF000, whose
# first byte is the start byte and goes out as 81 A5; data byte 0x00; length 14 = 0x000E; the CRC
# covers the stuffed body 81 A5 00 00: 0xFDE0.
LL_INIT_60 = bytes.fromhex("f0 8155 815b 81a8 81b5 81a5 00 00 0f")

# Ll_Channel_Config (2), packet number 2, blue channel (1), yellow connector, executed, the owner's
# example pulse: +20 mA for 200 µs, 0 mA for 100 µs, −20 mA for 200 µs.
#   word 2 << 10 | 2 = 0x0802; config byte 0x80 | 1 << 5 | 0 << 4 | (3 − 1) = 0xA2
#   point = time << 20 | (2·I + 300) << 10 | interpolation << 5:
#     200 µs, 340 -> 0C 85 50 00;  100 µs, 300 -> 06 44 B0 00;  200 µs, 260 -> 0C 84 10 00
#   15 body bytes, none special; length 25 = 0x0019.
LL_CONFIG_2 = bytes.fromhex("f0 8155 814c 81aa 811e 0802 a2 0c855000 0644b000 0c841000 0f")

# Ll_Channel_Config_Ack (3), packet number 2, successful, blue channel, yellow connector, no measurement.
LL_CONFIG_ACK_2 = bytes.fromhex("f0 8155 815a 81ff 8195 0803 00 01 00 0f")

# Get_Stim_Status (62), packet number 0: the 12-byte packet science_mode_4's scan misses.
GET_STIM_STATUS_0 = bytes.fromhex("f0 8155 8159 8182 81c8 003e 0f")

# The loop's hot path, where a point word carries the stuffing byte 81 itself:
# Ll_Channel_Config, packet 5, red channel, yellow connector, 10 mA for 2064 µs (0x810), gap 100 µs:
#   word 5 << 10 | 2 = 0x1402; config byte 0x82;
#   points 2064 << 20 | 320 << 10 = 81 05 00 00 and 2064 << 20 | 280 << 10 = 81 04 60 00: each 81 goes
#   out as 81 D4; 17 stuffed body bytes, length 27 = 0x001B.
LL_CONFIG_81_IN_TIME = bytes.fromhex("f0 8155 814e 81e3 8171 1402 82 81d4050000 0644b000 81d4046000 0f")
# Packet 9, channel 2 (black), green connector, 100 mA for 200 µs: the falling phase's code
# 300 − 200 = 100 puts 81 in the middle of its word, 200 << 20 | 100 << 10 = 0C 81 90 00;
#   config byte 0x82 | 2 << 5 | 1 << 4 = 0xD2; rising 200 << 20 | 500 << 10 = 0C 87 D0 00; length 26.
LL_CONFIG_81_IN_CODE = bytes.fromhex("f0 8155 814f 8176 81b8 2402 d2 0c87d000 0644b000 0c81d49000 0f")
# Packet 1, blue channel, the wire's largest current, 150 mA (code 600) for 300 µs; length 25.
LL_CONFIG_150_MA = bytes.fromhex("f0 8155 814c 8150 814b 0402 a2 12c96000 0644b000 12c00000 0f")
HOT_PATH_VECTORS = [
    ((5, 0, 10.0, 2064, 0), LL_CONFIG_81_IN_TIME),
    ((9, 2, 100.0, 200, 1), LL_CONFIG_81_IN_CODE),
    ((1, 1, 150.0, 300, 0), LL_CONFIG_150_MA),
]


@pytest.mark.parametrize(
    "packet",
    [
        GET_DEVICE_ID_1,
        LL_INIT_60,
        LL_CONFIG_2,
        LL_CONFIG_ACK_2,
        GET_STIM_STATUS_0,
        LL_CONFIG_81_IN_TIME,
        LL_CONFIG_81_IN_CODE,
        LL_CONFIG_150_MA,
    ],
)
def test_vectors_are_consistent_with_the_spec(packet: bytes) -> None:
    """The literals above carry the right length and the CRC of their stuffed body."""
    assert header_length(packet) == len(packet)
    assert header_crc(packet) == reference_crc(packet[9:-1])
    assert packet[0] == 0xF0 and packet[-1] == 0x0F
    assert all(packet[i] == 0x81 for i in (1, 3, 5, 7))


@pytest.mark.parametrize(
    ("msg", "number", "packet"),
    [
        (sm.GetDeviceId(), 1, GET_DEVICE_ID_1),
        (sm.LlInit(), 60, LL_INIT_60),
        (
            sm.LlChannelConfig(sm.Channel.BLUE, sm.Connector.YELLOW, True, sm.biphasic_points(20, 200)),
            2,
            LL_CONFIG_2,
        ),
        (
            sm.LlChannelConfigAck(sm.Result.SUCCESSFUL, sm.Channel.BLUE, sm.Connector.YELLOW),
            2,
            LL_CONFIG_ACK_2,
        ),
        (sm.GetStimStatus(), 0, GET_STIM_STATUS_0),
    ],
)
def test_encode_and_decode_vectors(msg: sm.Message, number: int, packet: bytes) -> None:
    assert sm.encode(msg, number) == packet
    framer = sm.Framer()
    (got,) = framer.feed(packet)
    assert got.number == number
    assert sm.decode(got) == msg
    assert framer.counters.errors == 0 and framer.counters.skipped_bytes == 0


def test_channel_config_points_decode_to_the_documented_values() -> None:
    (packet,) = sm.Framer().feed(LL_CONFIG_2)
    assert packet.command == sm.Cmd.LL_CHANNEL_CONFIG
    msg = sm.decode(packet)
    assert isinstance(msg, sm.LlChannelConfig)
    assert [(p.duration_us, p.current_ma) for p in msg.points] == [(200, 20.0), (100, 0.0), (200, -20.0)]
    assert sm.pulse_current_width(msg.points) == (20.0, 200)


def test_hot_path_encoder_gives_the_same_bytes() -> None:
    assert sm.encode_biphasic_config(2, sm.Channel.BLUE, 20.0, 200) == LL_CONFIG_2


@pytest.mark.parametrize(("args", "packet"), HOT_PATH_VECTORS)
def test_hot_path_stuffs_the_stuffing_byte_and_carries_150_ma(
    args: tuple[int, int, float, int, int], packet: bytes
) -> None:
    """A random pulse meets an 81 in its points only now and then: these are the cases, spelled out."""
    number, channel, current, width, connector = args
    assert sm.encode_biphasic_config(number, channel, current, width, connector) == packet
    msg = sm.LlChannelConfig(channel, connector, True, sm.biphasic_points(current, width))
    assert sm.encode(msg, number) == packet
    (got,) = sm.Framer().feed(packet)
    assert sm.decode(got) == msg


@pytest.mark.parametrize(
    "current", [150.5, 151.0, 200.0, 511.5, 1000.0, -0.5, 10.25, float("nan"), float("inf")]
)
def test_currents_the_wire_cannot_carry_are_refused(current: float) -> None:
    """The 10-bit code 2·I + 300 is defined for ±150 mA in 0.5 mA steps; the hot path and the general
    encoder refuse the rest rather than send another current."""
    with pytest.raises(ValueError):
        sm.encode_biphasic_config(0, 0, current, 300)
    if current != -0.5:  # a falling phase's −0.5 mA is a current the wire carries
        with pytest.raises(ValueError):
            sm.current_code(current)


def test_channel_config_header_bits() -> None:
    """Config byte: points − 1 in bits 0–3, connector bit 4, channel bits 5–6, execute bit 7."""
    cfg = sm.LlChannelConfig(sm.Channel.WHITE, sm.Connector.GREEN, True, (sm.Point(10, 1.5),))
    wire = sm.encode(cfg, 0)
    # 0x80 | 3 << 5 | 1 << 4 | 0 = 0xF0, the start byte: it goes out escaped as 81 A5.
    assert wire[11:13] == b"\x81\xa5"
    (packet,) = sm.Framer().feed(wire)
    assert packet.data[0] == 0xF0
    # 10 µs, code 2·1.5 + 300 = 303 = 0x12F: 00 A4 BC 00.
    assert packet.data[1:] == bytes.fromhex("00a4bc00")


def test_channel_config_without_execute_carries_no_points() -> None:
    """smpt_ll_packet_client.c inserts points only when enable_stimulation is set."""
    packet = sm.encode(sm.LlChannelConfig(sm.Channel.RED, execute=False), 5)
    assert packet[11:-1] == b"\x00"
    with pytest.raises(ValueError):
        sm.encode(sm.LlChannelConfig(sm.Channel.RED, execute=False, points=sm.biphasic_points(5, 100)), 5)


def test_point_with_a_special_byte_is_stuffed() -> None:
    """240 µs at 150 mA: 0x0F0 << 20 | 600 << 10 = 0F 09 60 00, and the 0F goes out as 81 5A."""
    p = sm.Point(240, 150.0)
    data = sm.encode(sm.LlChannelConfig(0, 0, True, (p,)), 0)
    assert bytes.fromhex("81 5a 09 60 00") in data
    (packet,) = sm.Framer().feed(data)
    assert sm.decode(packet) == sm.LlChannelConfig(0, 0, True, (p,))


def test_general_acks() -> None:
    ack = sm.GetDeviceIdAck(sm.Result.SUCCESSFUL, "1234567890")
    packet = sm.encode(ack, 7)
    assert packet[11:-1] == b"\x00" + b"1234567890"
    version = sm.GetExtendedVersionAck(0, (1, 2, 3), (4, 0, 0), 0xDEADBEEF, 1, 1)
    assert sm.encode(version, 3)[11:-1] == bytes.fromhex("00 010203 040000 deadbeef 01 01")
    status = sm.GetStimStatusAck(0, sm.StimStatus.LL_INITIALIZED, sm.HighVoltage.V150)
    assert sm.encode(status, 3)[11:-1] == bytes.fromhex("00 01 06")
    for msg, cmd in [
        (sm.ResetAck(0), 59),
        (sm.LlInitAck(7), 1),
        (sm.LlStopAck(0), 5),
        (sm.GeneralError(1), 66),
        (sm.UnknownCommand(11), 67),
    ]:
        packet = sm.encode(msg, 9)
        assert (packet[9] << 8 | packet[10]) == 9 << 10 | cmd
        assert packet[11:-1] == bytes((msg.result,))


def test_ll_init_bits() -> None:
    """smpt_ll_packet_client.c: measurement type in bits 4–6, high-voltage level in bits 1–3."""
    packet = sm.encode(sm.LlInit(sm.HighVoltage.V90, sm.Measurement.STIM_VOLTAGE), 1)
    assert packet[11:-1] == bytes((2 << 4 | 4 << 1,))


def test_result_codes_are_the_owners() -> None:
    assert (sm.Result.TRANSFER_ERROR, sm.Result.PARAMETER_ERROR, sm.Result.NOT_INITIALIZED_ERROR) == (1, 2, 7)
    assert (sm.Result.ELECTRODE_ERROR, sm.Result.INVALID_CMD_ERROR, sm.Result.PULSE_LOW_CURRENT_ERROR) == (
        10,
        11,
        28,
    )


@pytest.mark.parametrize(
    ("current", "code"),
    [(0.0, 300), (0.5, 301), (-0.5, 299), (130.0, 560), (150.0, 600), (-150.0, 0)],
)
def test_current_codes(current: float, code: int) -> None:
    assert sm.current_code(current) == code


@pytest.mark.parametrize("current", [0.25, 150.5, -150.5, 10.3])
def test_currents_off_the_grid_are_refused(current: float) -> None:
    with pytest.raises(ValueError):
        sm.current_code(current)


def test_quantize_never_rounds_up() -> None:
    assert sm.quantize_current(10.3) == 10.0
    assert sm.quantize_current(10.9) == 10.5
    assert sm.quantize_current(-10.9) == -10.5


def test_serial_budget_figures() -> None:
    """A 3-point config has 13 data bytes: 10 + 2·15 = 40 bytes worst case, its ack 10 + 2·5 = 20."""
    assert sm.packet_bytes(13) == 40
    assert sm.packet_bytes(13, worst_case=False) == len(LL_CONFIG_2)
    assert sm.packet_bytes(3, worst_case=False) == len(LL_CONFIG_ACK_2)
    assert sm.serial_bytes_per_tick(2) == 120
    assert sm.serial_time_s(120, 3_000_000, 11) == pytest.approx(440e-6)
    budget = sm.serial_budget(2, 25.0, baud=115_200)
    assert budget.bytes_per_tick == 120
    assert budget.share == pytest.approx(120 * 11 / 115_200 * 25.0)
