"""ScienceMode 4 wire codec (Hasomed P24-class stimulators over USB CDC serial): bytes in, dataclasses out.

Layouts follow Hasomed's own ScienceMode 4 C library (smpt_packet_internal.c, smpt_ll_packet_client.c,
smpt_ll_packet_server.c, smpt_packet_server.c, smpt_definitions_data_types.h):

    F0 | 81 L1^55 81 L0^55 | 81 C1^55 81 C0^55 | stuffed body | 0F

L is the packet length (every byte from F0 to 0F), C the CRC-16/XMODEM of the stuffed body, both
big-endian and always stuffed. The body is a big-endian word, packet number (6 bits) over command
(10 bits), then the command's data; a body byte F0, 0F or 81 goes on the wire as 81, byte ^ 55.
Pure functions and one incremental `Framer`, no I/O and no asyncio: the control loop calls them.
Decoding never raises; a bad frame or packet becomes a count or a `DecodeError`.
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

from spinal.firmware_host.protocols import kernel
from spinal.firmware_host.protocols.kernel import Fault

START = 0xF0
STOP = 0x0F
STUFFING = 0x81
STUFFING_KEY = 0x55
HEADER_SIZE = 9  # start byte + the four stuffed length and checksum bytes
MIN_PACKET_SIZE = 12  # header, a command word that needs no stuffing, stop byte
MAX_PACKET_SIZE = 1200  # Smpt_Length_Max_Packet_Size
PACKET_NUMBER_MODULO = 64
MAX_COMMAND = 0x3FF
MAX_POINTS = 16
MAX_POINT_DURATION_US = 4095
MAX_WIRE_CURRENT_MA = 150.0  # what the 10-bit code (2·I + 300) carries in the owner's range
DEVICE_ID_LENGTH = 10
DEFAULT_INTERPHASE_GAP_US = 100  # the owner's single-pulse example: 200 µs, 100 µs pause, 200 µs


class Cmd(IntEnum):
    """Command numbers (Smpt_Cmd) spinal speaks; an acknowledgement is its request's number + 1."""

    LL_INIT = 0
    LL_INIT_ACK = 1
    LL_CHANNEL_CONFIG = 2
    LL_CHANNEL_CONFIG_ACK = 3
    LL_STOP = 4
    LL_STOP_ACK = 5
    GET_DEVICE_ID = 52
    GET_DEVICE_ID_ACK = 53
    RESET = 58
    RESET_ACK = 59
    GET_STIM_STATUS = 62
    GET_STIM_STATUS_ACK = 63
    GENERAL_ERROR = 66
    UNKNOWN_COMMAND = 67
    GET_EXTENDED_VERSION = 68
    GET_EXTENDED_VERSION_ACK = 69


class Result(IntEnum):
    """Smpt_Result: the result byte every acknowledgement starts with."""

    SUCCESSFUL = 0
    TRANSFER_ERROR = 1  # checksum or length mismatch
    PARAMETER_ERROR = 2  # a parameter value is wrong or missing
    PROTOCOL_ERROR = 3
    UC_STIM_TIMEOUT_ERROR = 4
    EMG_TIMEOUT_ERROR = 5
    EMG_REGISTER_ERROR = 6
    NOT_INITIALIZED_ERROR = 7  # the level is not initialised (or another level is active)
    HV_ERROR = 8
    DEMUX_TIMEOUT_ERROR = 9
    ELECTRODE_ERROR = 10
    INVALID_CMD_ERROR = 11  # the device cannot process the command
    DEMUX_PARAMETER_ERROR = 12
    DEMUX_NOT_INITIALIZED_ERROR = 13
    DEMUX_TRANSFER_ERROR = 14
    DEMUX_UNKNOWN_ACK_ERROR = 15
    PULSE_TIMEOUT_ERROR = 16
    FUEL_GAUGE_ERROR = 17
    LIVE_SIGNAL_ERROR = 18
    FILE_TRANSMISSION_TIMEOUT = 19
    FILE_NOT_FOUND = 20
    BUSY = 21
    FILE_ERROR = 22
    FLASH_ERASE_ERROR = 23
    FLASH_WRITE_ERROR = 24
    UNKNOWN_CONTROLLER_ERROR = 25
    FIRMWARE_TOO_LARGE_ERROR = 26
    FUEL_GAUGE_NOT_PROGRAMMED = 27
    PULSE_LOW_CURRENT_ERROR = 28


class StimStatus(IntEnum):
    """Smpt_Stim_Status, reported by Get_Stim_Status_Ack."""

    UNINITIALIZED = 0
    LL_INITIALIZED = 1
    ML_INITIALIZED = 2
    ML_RUNNING = 3


class HighVoltage(IntEnum):
    """Smpt_High_Voltage: the level Ll_Init asks for and Get_Stim_Status_Ack reports."""

    DEFAULT = 0
    OFF = 1
    V30 = 2
    V60 = 3
    V90 = 4
    V120 = 5
    V150 = 6


class Measurement(IntEnum):
    """Smpt_Measurement: what Ll_Init asks the device to sample during each pulse."""

    NONE = 0
    STIM_CURRENT = 1
    STIM_VOLTAGE = 2
    HIGH_VOLTAGE = 3


class Channel(IntEnum):
    """Smpt_Channel: the four channels of a connector, by cable colour."""

    RED = 0
    BLUE = 1
    BLACK = 2
    WHITE = 3


class Connector(IntEnum):
    """Smpt_Connector: the two 4-channel connectors of a P24."""

    YELLOW = 0
    GREEN = 1


class Interpolation(IntEnum):
    """Smpt_Ll_Interpolation_Mode of a point (linear is listed by the owner as not yet implemented)."""

    JUMP = 0
    LINEAR = 1


class DecodeFault(Fault):
    """Why a framed packet did not decode; the loop counts these instead of raising."""

    UNKNOWN_COMMAND = "unknown_command"
    WRONG_LENGTH = "wrong_length"


# --- framing --------------------------------------------------------------------------------


def stuff(data: bytes) -> bytes:
    """Escape F0, 0F and 81 as 81, byte ^ 55 (81 first, so the escapes added after are not re-escaped)."""
    return (
        bytes(data).replace(b"\x81", b"\x81\xd4").replace(b"\xf0", b"\x81\xa5").replace(b"\x0f", b"\x81\x5a")
    )


def unstuff(data: bytes) -> bytes | None:
    """Undo `stuff`; None when an 81 is not followed by one of the three escapes or ends the data."""
    raw = bytes(data)
    if 0x81 not in raw:
        return raw
    escapes = raw.count(b"\x81\xa5") + raw.count(b"\x81\x5a") + raw.count(b"\x81\xd4")
    if escapes != raw.count(0x81):
        return None
    # 81 D4 last: the 81s it puts back must not pair with what follows.
    return raw.replace(b"\x81\xa5", b"\xf0").replace(b"\x81\x5a", b"\x0f").replace(b"\x81\xd4", b"\x81")


def crc16_xmodem(data: bytes, crc: int = 0) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0, not reflected), as smpt_compute_checksum; stdlib C code."""
    return crc_hqx(data, crc)


def _frame(body: bytes) -> bytes:
    length = len(body) + 10
    if length > MAX_PACKET_SIZE:
        raise ValueError(f"packet of {length} bytes exceeds the {MAX_PACKET_SIZE}-byte maximum")
    crc = crc_hqx(body, 0)
    header = bytes(
        (
            START,
            STUFFING,
            (length >> 8) ^ STUFFING_KEY,
            STUFFING,
            (length & 0xFF) ^ STUFFING_KEY,
            STUFFING,
            (crc >> 8) ^ STUFFING_KEY,
            STUFFING,
            (crc & 0xFF) ^ STUFFING_KEY,
        )
    )
    return header + body + b"\x0f"


_WORD = struct.Struct(">H")


def encode_packet(command: int, packet_number: int, data: bytes = b"") -> bytes:
    """One whole packet on the wire: command word and data stuffed, length and CRC filled in."""
    if not 0 <= command <= MAX_COMMAND:
        raise ValueError(f"command {command} outside 0..{MAX_COMMAND}")
    if not 0 <= packet_number < PACKET_NUMBER_MODULO:
        raise ValueError(f"packet number {packet_number} outside 0..{PACKET_NUMBER_MODULO - 1}")
    return _frame(stuff(_WORD.pack(packet_number << 10 | command) + bytes(data)))


class Packet(NamedTuple):
    """A framed packet that passed length, CRC and stuffing checks: its command, number and data.

    A NamedTuple, not a frozen dataclass: one is built per received frame and costs a third as much.
    """

    command: int
    number: int
    data: bytes


@dataclass(slots=True)
class FramerCounters:
    """What a `Framer` has seen, so a noisy line shows up in telemetry rather than in a traceback."""

    packets: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    bad_stuffing: int = 0
    oversize: int = 0
    skipped_bytes: int = 0

    @property
    def errors(self) -> int:
        """Frames dropped, whatever the reason (skipped bytes outside frames are not frames)."""
        return self.bad_crc + self.bad_length + self.bad_stuffing + self.oversize

    def as_dict(self) -> dict[str, int]:
        return {
            "packets": self.packets,
            "bad_crc": self.bad_crc,
            "bad_length": self.bad_length,
            "bad_stuffing": self.bad_stuffing,
            "oversize": self.oversize,
            "skipped_bytes": self.skipped_bytes,
            "errors": self.errors,
        }


class Framer:
    """Turns a byte stream, in chunks of any size, into packets; resynchronises on garbage.

    The length field says where a frame ends, so a frame is taken whole or not at all: a raw F0 or
    0F inside it (never legal in a stuffed body), a missing stop byte, a bad CRC or a bad escape drops
    the candidate, counts it, and the search resumes one byte after its start byte. Bytes outside any
    frame are skipped and counted. `feed` never raises and keeps at most one packet's bytes.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counters = FramerCounters()

    def reset(self) -> None:
        """Forget any partial frame (e.g. after the port was reopened)."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[Packet]:
        """Packets completed by `data`, in order."""
        buf = self._buf
        buf += data
        out: list[Packet] = []
        c = self.counters
        n = len(buf)
        pos = 0
        while True:
            start = buf.find(START, pos)
            if start < 0:
                c.skipped_bytes += n - pos
                pos = n
                break
            c.skipped_bytes += start - pos
            if n - start < HEADER_SIZE:
                pos = start
                break
            if not (
                buf[start + 1] == STUFFING
                and buf[start + 3] == STUFFING
                and buf[start + 5] == STUFFING
                and buf[start + 7] == STUFFING
            ):
                c.bad_stuffing += 1
                pos = start + 1
                continue
            length = (buf[start + 2] ^ STUFFING_KEY) << 8 | (buf[start + 4] ^ STUFFING_KEY)
            if length > MAX_PACKET_SIZE:
                c.oversize += 1
                pos = start + 1
                continue
            if length < MIN_PACKET_SIZE:
                c.bad_length += 1
                pos = start + 1
                continue
            end = start + length
            body_end = min(end - 1, n)
            if (
                buf.find(START, start + HEADER_SIZE, body_end) >= 0
                or buf.find(STOP, start + HEADER_SIZE, body_end) >= 0
            ):
                c.bad_length += 1
                pos = start + 1
                continue
            if n < end:
                pos = start
                break
            if buf[end - 1] != STOP:
                c.bad_length += 1
                pos = start + 1
                continue
            body = bytes(buf[start + HEADER_SIZE : end - 1])
            crc = (buf[start + 6] ^ STUFFING_KEY) << 8 | (buf[start + 8] ^ STUFFING_KEY)
            if crc_hqx(body, 0) != crc:
                c.bad_crc += 1
                pos = start + 1
                continue
            payload = unstuff(body)
            if payload is None or len(payload) < 2:
                c.bad_stuffing += 1
                pos = start + 1
                continue
            word = payload[0] << 8 | payload[1]
            out.append(Packet(word & MAX_COMMAND, word >> 10, payload[2:]))
            c.packets += 1
            pos = end
        del buf[:pos]
        return out


# --- messages ------------------------------------------------------------------------------


class Point(NamedTuple):
    """One corner of a pulse shape: hold `current_ma` (0.5 mA steps, sign = polarity) for `duration_us`.

    A NamedTuple for the same reason as `Packet`: a decoded channel config builds one per point.
    """

    duration_us: int
    current_ma: float
    interpolation: int = Interpolation.JUMP


@dataclass(frozen=True, slots=True)
class GetDeviceId:
    """Host → device: ask for the 10-character serial."""


@dataclass(frozen=True, slots=True)
class GetExtendedVersion:
    """Host → device: ask for firmware and ScienceMode versions and the firmware hash."""


@dataclass(frozen=True, slots=True)
class GetStimStatus:
    """Host → device: which level is initialised, and the high-voltage level."""


@dataclass(frozen=True, slots=True)
class Reset:
    """Host → device: reset the stimulator."""


@dataclass(frozen=True, slots=True)
class LlInit:
    """Host → device: enter the low level (one pulse per Ll_Channel_Config)."""

    high_voltage: int = HighVoltage.DEFAULT
    measurement: int = Measurement.NONE


@dataclass(frozen=True, slots=True)
class LlChannelConfig:
    """Host → device: one pulse of `points` on (connector, channel), delivered at once when `execute`.

    As in the owner's library, points travel only with `execute`; without it the packet is the
    configuration byte alone and carries no pulse.
    """

    channel: int
    connector: int = Connector.YELLOW
    execute: bool = True
    points: tuple[Point, ...] = ()


@dataclass(frozen=True, slots=True)
class LlStop:
    """Host → device: leave the low level."""


@dataclass(frozen=True, slots=True)
class GetDeviceIdAck:
    """Device → host: result and the device id (10 ASCII characters, trailing NULs dropped)."""

    result: int
    device_id: str


@dataclass(frozen=True, slots=True)
class GetExtendedVersionAck:
    """Device → host: firmware and ScienceMode versions (major, minor, revision) and the firmware hash."""

    result: int
    firmware: tuple[int, int, int]
    science_mode: tuple[int, int, int]
    firmware_hash: int = 0
    hash_type: int = 0
    hash_valid: int = 0


@dataclass(frozen=True, slots=True)
class GetStimStatusAck:
    """Device → host: result, StimStatus and HighVoltage level."""

    result: int
    stim_status: int
    high_voltage: int


@dataclass(frozen=True, slots=True)
class ResetAck:
    result: int


@dataclass(frozen=True, slots=True)
class LlInitAck:
    result: int


@dataclass(frozen=True, slots=True)
class LlChannelConfigAck:
    """Device → host: result for one channel config; measurement samples only when Ll_Init asked."""

    result: int
    channel: int
    connector: int = Connector.YELLOW
    measurement: int = Measurement.NONE
    sampling_time_us: int = 0
    samples: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class LlStopAck:
    result: int


@dataclass(frozen=True, slots=True)
class GeneralError:
    """Device → host, unsolicited: something went wrong that no acknowledgement reports."""

    result: int


@dataclass(frozen=True, slots=True)
class UnknownCommand:
    """Device → host: the command number is not one the device processes."""

    result: int


Message = (
    GetDeviceId
    | GetExtendedVersion
    | GetStimStatus
    | Reset
    | LlInit
    | LlChannelConfig
    | LlStop
    | GetDeviceIdAck
    | GetExtendedVersionAck
    | GetStimStatusAck
    | ResetAck
    | LlInitAck
    | LlChannelConfigAck
    | LlStopAck
    | GeneralError
    | UnknownCommand
)


@dataclass(frozen=True, slots=True)
class DecodeError(kernel.DecodeError):
    """A packet that framed but did not decode (`reason`, a DecodeFault), kept whole for the log."""

    command: int
    number: int
    data: bytes


class DecodeCounters(kernel.FrameCounters):
    """Tallies of decoded packets and decode faults, for telemetry next to the framer's."""

    __slots__ = ()
    FAULTS = DecodeFault


# --- points --------------------------------------------------------------------------------

_U32 = struct.Struct(">I")
_MEASUREMENT_SAMPLES = 128


def current_code(current_ma: float) -> int:
    """The 10-bit wire code 2·I + 300; refuses currents off the 0.5 mA grid or beyond ±150 mA."""
    doubled = current_ma * 2.0
    if not -300.0 <= doubled <= 300.0 or int(doubled) != doubled:  # NaN and ±inf fail the first test
        raise ValueError(f"current {current_ma} mA is not a 0.5 mA step within ±{MAX_WIRE_CURRENT_MA} mA")
    return int(doubled) + 300


def quantize_current(current_ma: float) -> float:
    """The 0.5 mA step at or below |current_ma| (towards zero), so quantising never raises a cap."""
    steps = int(abs(current_ma) * 2.0)
    return steps / 2.0 if current_ma >= 0 else -steps / 2.0


def _point_word(point: Point) -> int:
    if not 0 <= point.duration_us <= MAX_POINT_DURATION_US:
        raise ValueError(f"point duration {point.duration_us} µs outside 0..{MAX_POINT_DURATION_US}")
    if not 0 <= point.interpolation <= 3:
        raise ValueError(f"interpolation {point.interpolation} does not fit 2 bits")
    return point.duration_us << 20 | current_code(point.current_ma) << 10 | point.interpolation << 5


def _point(word: int) -> Point:
    return Point(word >> 20, (((word >> 10) & 0x3FF) - 300) / 2.0, (word >> 5) & 0x3)


def biphasic_points(
    current_ma: float, width_us: int, gap_us: int = DEFAULT_INTERPHASE_GAP_US
) -> tuple[Point, Point, Point]:
    """The usual charge-balanced pulse: +I for the width, a gap at 0 mA, −I for the width."""
    if current_ma < 0:
        raise ValueError(f"pulse current {current_ma} mA must not be negative (the shape gives the sign)")
    return (Point(width_us, current_ma), Point(gap_us, 0.0), Point(width_us, -current_ma))


def pulse_current_width(points: tuple[Point, ...] | list[Point]) -> tuple[float, int]:
    """(current mA, width µs) of a shape's leading phase: the first run of points at one non-zero current."""
    width = 0
    current = 0.0
    for p in points:
        if current == 0.0:
            current = p.current_ma
            width = p.duration_us if current else 0
        elif p.current_ma == current:
            width += p.duration_us
        else:
            break
    return abs(current), width


# --- encoding ------------------------------------------------------------------------------


def _u8(value: int, top: int = 0xFF) -> int:
    if not 0 <= value <= top:
        raise ValueError(f"{value} outside 0..{top}")
    return value


def _channel_byte(channel: int, connector: int, execute: bool, n_points: int) -> int:
    _u8(channel, 3)
    _u8(connector, 1)
    return (0x80 if execute else 0) | channel << 5 | connector << 4 | (n_points - 1 if n_points else 0)


def _channel_config_data(msg: LlChannelConfig) -> bytes:
    n = len(msg.points)
    if msg.execute:
        if not 1 <= n <= MAX_POINTS:
            raise ValueError(f"an executed channel config needs 1..{MAX_POINTS} points, got {n}")
    elif n:
        raise ValueError("points travel only with execute (the owner's library sends none without it)")
    head = bytes((_channel_byte(msg.channel, msg.connector, msg.execute, n),))
    return head + b"".join(_U32.pack(_point_word(p)) for p in msg.points)


def _version(v: tuple[int, int, int]) -> bytes:
    if len(v) != 3:
        raise ValueError(f"a version is (major, minor, revision), got {v!r}")
    return bytes(_u8(x) for x in v)


def _device_id(device_id: str) -> bytes:
    raw = device_id.encode("ascii")
    if len(raw) > DEVICE_ID_LENGTH or raw.endswith(b"\0"):
        raise ValueError(f"device id {device_id!r} is not at most {DEVICE_ID_LENGTH} ASCII characters")
    return raw.ljust(DEVICE_ID_LENGTH, b"\0")


def _payload(msg: Message) -> tuple[int, bytes]:
    """(command, data) of one message."""
    match msg:
        case GetDeviceId():
            return Cmd.GET_DEVICE_ID, b""
        case GetExtendedVersion():
            return Cmd.GET_EXTENDED_VERSION, b""
        case GetStimStatus():
            return Cmd.GET_STIM_STATUS, b""
        case Reset():
            return Cmd.RESET, b""
        case LlInit():
            return Cmd.LL_INIT, bytes((_u8(msg.measurement, 7) << 4 | _u8(msg.high_voltage, 7) << 1,))
        case LlChannelConfig():
            return Cmd.LL_CHANNEL_CONFIG, _channel_config_data(msg)
        case LlStop():
            return Cmd.LL_STOP, b""
        case GetDeviceIdAck():
            return Cmd.GET_DEVICE_ID_ACK, bytes((_u8(msg.result),)) + _device_id(msg.device_id)
        case GetExtendedVersionAck():
            data = (
                bytes((_u8(msg.result),))
                + _version(msg.firmware)
                + _version(msg.science_mode)
                + _U32.pack(msg.firmware_hash)
                + bytes((_u8(msg.hash_type), _u8(msg.hash_valid)))
            )
            return Cmd.GET_EXTENDED_VERSION_ACK, data
        case GetStimStatusAck():
            data = bytes((_u8(msg.result), _u8(msg.stim_status), _u8(msg.high_voltage)))
            return Cmd.GET_STIM_STATUS_ACK, data
        case ResetAck():
            return Cmd.RESET_ACK, bytes((_u8(msg.result),))
        case LlInitAck():
            return Cmd.LL_INIT_ACK, bytes((_u8(msg.result),))
        case LlChannelConfigAck():
            return Cmd.LL_CHANNEL_CONFIG_ACK, _channel_config_ack_data(msg)
        case LlStopAck():
            return Cmd.LL_STOP_ACK, bytes((_u8(msg.result),))
        case GeneralError():
            return Cmd.GENERAL_ERROR, bytes((_u8(msg.result),))
        case UnknownCommand():
            return Cmd.UNKNOWN_COMMAND, bytes((_u8(msg.result),))
    raise TypeError(f"not a ScienceMode 4 message: {msg!r}")


def _channel_config_ack_data(msg: LlChannelConfigAck) -> bytes:
    head = bytes(
        (_u8(msg.result), _u8(msg.connector, 0xF) << 4 | _u8(msg.channel, 0xF), _u8(msg.measurement))
    )
    if msg.measurement == Measurement.NONE:
        if msg.samples or msg.sampling_time_us:
            raise ValueError("measurement samples travel only with a measurement type")
        return head
    if len(msg.samples) != _MEASUREMENT_SAMPLES:
        raise ValueError(f"a measurement carries {_MEASUREMENT_SAMPLES} samples, got {len(msg.samples)}")
    return head + struct.pack(f">H{_MEASUREMENT_SAMPLES}H", msg.sampling_time_us, *msg.samples)


def encode(msg: Message, packet_number: int) -> bytes:
    """Whole packet for one message; raises ValueError on values the wire cannot carry."""
    command, data = _payload(msg)
    return encode_packet(command, packet_number, data)


_BIPHASIC = struct.Struct(">HBIII")
_CONFIG_CMD = int(Cmd.LL_CHANNEL_CONFIG)
_GAP_CODE = 300 << 10


def encode_biphasic_config(
    packet_number: int,
    channel: int,
    current_ma: float,
    width_us: int,
    connector: int = 0,
    gap_us: int = DEFAULT_INTERPHASE_GAP_US,
) -> bytes:
    """Hot path: Ll_Channel_Config of `biphasic_points(current_ma, width_us, gap_us)`, executed.

    Same bytes as `encode(LlChannelConfig(...), n)`, without building any objects: the loop sends one
    per channel per 25 Hz tick.
    """
    doubled = current_ma * 2.0
    if (
        not 0.0 <= doubled <= 300.0  # NaN and ±inf fail it too
        or int(doubled) != doubled
        or not 0 <= width_us <= MAX_POINT_DURATION_US
        or not 0 <= gap_us <= MAX_POINT_DURATION_US
        or not 0 <= channel <= 3
        or not 0 <= connector <= 1
        or not 0 <= packet_number < PACKET_NUMBER_MODULO
    ):
        raise ValueError(
            f"biphasic pulse ({current_ma} mA, {width_us} µs, gap {gap_us} µs) on channel {channel}, "
            f"connector {connector}, packet {packet_number} is outside what the wire carries"
        )
    code = int(doubled)
    width = width_us << 20
    raw = _BIPHASIC.pack(
        packet_number << 10 | _CONFIG_CMD,
        0x82 | channel << 5 | connector << 4,
        width | (code + 300) << 10,
        gap_us << 20 | _GAP_CODE,
        width | (300 - code) << 10,
    )
    return _frame(
        raw.replace(b"\x81", b"\x81\xd4").replace(b"\xf0", b"\x81\xa5").replace(b"\x0f", b"\x81\x5a")
    )


_ACK_HEAD = struct.Struct(">HBBB")
_CONFIG_ACK_CMD = int(Cmd.LL_CHANNEL_CONFIG_ACK)


def encode_channel_config_ack(packet_number: int, result: int, channel: int, connector: int = 0) -> bytes:
    """Hot path: Ll_Channel_Config_Ack without measurement, for the emulated device's every pulse."""
    if not (
        0 <= packet_number < PACKET_NUMBER_MODULO
        and 0 <= result <= 0xFF
        and 0 <= channel <= 0xF
        and 0 <= connector <= 0xF
    ):
        raise ValueError(
            f"ack ({packet_number}, {result}, {channel}, {connector}) is outside what the wire carries"
        )
    raw = _ACK_HEAD.pack(packet_number << 10 | _CONFIG_ACK_CMD, result, connector << 4 | channel, 0)
    return _frame(
        raw.replace(b"\x81", b"\x81\xd4").replace(b"\xf0", b"\x81\xa5").replace(b"\x0f", b"\x81\x5a")
    )


# --- decoding ------------------------------------------------------------------------------


def _text(raw: bytes) -> str:
    return raw.rstrip(b"\0").decode("latin-1")


def _decode_channel_config(data: bytes) -> LlChannelConfig | None:
    if not data:
        return None
    head = data[0]
    execute = bool(head & 0x80)
    channel, connector = (head >> 5) & 0x3, (head >> 4) & 0x1
    if not execute:
        return LlChannelConfig(channel, connector, False, ())
    n = (head & 0x0F) + 1
    if len(data) != 1 + 4 * n:
        return None
    words = struct.unpack_from(f">{n}I", data, 1)
    return LlChannelConfig(channel, connector, True, tuple(_point(w) for w in words))


def _decode_channel_config_ack(data: bytes) -> LlChannelConfigAck | None:
    if len(data) < 3:
        return None
    result, chan, measurement = data[0], data[1], data[2]
    if measurement == Measurement.NONE:
        return LlChannelConfigAck(result, chan & 0x0F, chan >> 4)
    if len(data) < 3 + 2 + 2 * _MEASUREMENT_SAMPLES:
        return None
    values = struct.unpack_from(f">H{_MEASUREMENT_SAMPLES}H", data, 3)
    return LlChannelConfigAck(result, chan & 0x0F, chan >> 4, measurement, values[0], values[1:])


def _decode_extended_version_ack(data: bytes) -> GetExtendedVersionAck | None:
    if len(data) < 13:
        return None
    fw_hash = _U32.unpack_from(data, 7)[0]
    return GetExtendedVersionAck(
        data[0], (data[1], data[2], data[3]), (data[4], data[5], data[6]), fw_hash, data[11], data[12]
    )


def _result_only(cls: Callable[[int], Message]) -> Callable[[bytes], Message | None]:
    def build(data: bytes) -> Message | None:
        return cls(data[0]) if data else None

    return build


# command -> builder from data, None when the data is too short for the message.
_DECODERS: dict[int, Callable[[bytes], Message | None]] = {
    Cmd.GET_DEVICE_ID: lambda d: GetDeviceId(),
    Cmd.GET_EXTENDED_VERSION: lambda d: GetExtendedVersion(),
    Cmd.GET_STIM_STATUS: lambda d: GetStimStatus(),
    Cmd.RESET: lambda d: Reset(),
    Cmd.LL_INIT: lambda d: LlInit((d[0] >> 1) & 0x7, (d[0] >> 4) & 0x7) if d else None,
    Cmd.LL_CHANNEL_CONFIG: _decode_channel_config,
    Cmd.LL_STOP: lambda d: LlStop(),
    Cmd.GET_DEVICE_ID_ACK: lambda d: GetDeviceIdAck(d[0], _text(d[1:11])) if len(d) >= 11 else None,
    Cmd.GET_EXTENDED_VERSION_ACK: _decode_extended_version_ack,
    Cmd.GET_STIM_STATUS_ACK: lambda d: GetStimStatusAck(d[0], d[1], d[2]) if len(d) >= 3 else None,
    Cmd.RESET_ACK: _result_only(ResetAck),
    Cmd.LL_INIT_ACK: _result_only(LlInitAck),
    Cmd.LL_CHANNEL_CONFIG_ACK: _decode_channel_config_ack,
    Cmd.LL_STOP_ACK: _result_only(LlStopAck),
    Cmd.GENERAL_ERROR: _result_only(GeneralError),
    Cmd.UNKNOWN_COMMAND: _result_only(UnknownCommand),
}


def decode(packet: Packet) -> Message | DecodeError:
    """The message a framed packet carries; never raises.

    Data longer than a message needs is accepted, as the owner's extractors read only what they need,
    except an executed channel config, whose points must be exactly as many as its count says: a
    pulse shape is never guessed at.
    """
    build = _DECODERS.get(packet.command)
    if build is None:
        return DecodeError(DecodeFault.UNKNOWN_COMMAND, packet.command, packet.number, packet.data)
    msg = build(packet.data)
    if msg is None:
        return DecodeError(DecodeFault.WRONG_LENGTH, packet.command, packet.number, packet.data)
    return msg


# --- serial time -----------------------------------------------------------------------------

# Hasomed's library opens the port at B3000000, 8 data bits, 2 stop bits (CSTOPB), no parity.
DEFAULT_BAUD = 3_000_000
BITS_PER_CHAR = 11  # start + 8 data + 2 stop


def packet_bytes(data_len: int, *, worst_case: bool = True) -> int:
    """Wire bytes of a packet with `data_len` data bytes; worst case stuffs every body byte."""
    body = 2 + data_len
    return 10 + (2 * body if worst_case else body)


def serial_bytes_per_tick(
    n_configs: int, points_per_config: int = 3, *, with_acks: bool = True, worst_case: bool = True
) -> int:
    """Bytes on the line in one tick: `n_configs` executed channel configs and, if asked, their acks
    (both directions summed, which overstates a full-duplex line)."""
    request = packet_bytes(1 + 4 * points_per_config, worst_case=worst_case)
    ack = packet_bytes(3, worst_case=worst_case) if with_acks else 0
    return n_configs * (request + ack)


def serial_time_s(n_bytes: int, baud: int = DEFAULT_BAUD, bits_per_char: int = BITS_PER_CHAR) -> float:
    """Seconds `n_bytes` take at `baud` with `bits_per_char` per byte.

    Over USB CDC the baud rate is nominal (USB full speed moves the bytes in 1 ms frames), so this is
    the budget the configured rate implies, as a UART bridge would impose it, not a USB latency.
    """
    if baud <= 0 or bits_per_char <= 0:
        raise ValueError("baud and bits per character must be positive")
    return n_bytes * bits_per_char / baud


@dataclass(frozen=True, slots=True)
class SerialBudget:
    """Serial time per tick for the stimulator, checked at load against the tick period."""

    bytes_per_tick: int
    seconds_per_tick: float
    period_s: float

    @property
    def share(self) -> float:
        return self.seconds_per_tick / self.period_s


def serial_budget(
    n_configs: int,
    rate_hz: float,
    baud: int = DEFAULT_BAUD,
    points_per_config: int = 3,
    bits_per_char: int = BITS_PER_CHAR,
) -> SerialBudget:
    """Worst-case serial time per tick for `n_configs` configs and acks at `rate_hz`."""
    n = serial_bytes_per_tick(n_configs, points_per_config)
    return SerialBudget(n, serial_time_s(n, baud, bits_per_char), 1.0 / rate_hz)
