"""ODrive CANSimple wire codec (firmware 0.6): bytes in, dataclasses out, no I/O.

Layouts follow ODrive's own odrive-cansimple.dbc for firmware 0.6.x: 11-bit ids
(node << 5 | cmd), little-endian, IEEE-754 binary32 floats. Decoding never raises,
so a malformed frame becomes a counted `DecodeError` instead of a dead control loop.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from spinal.firmware_host.protocols import kernel
from spinal.firmware_host.protocols.kernel import Fault

MAX_NODE_ID = 0x3F
MAX_CMD_ID = 0x1F
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF
MAX_DLC = 8
_U32_MAX = 0xFFFFFFFF
_U8_MAX = 0xFF


class Cmd(IntEnum):
    """CANSimple command ids (the low 5 bits of the arbitration id) that spinal speaks."""

    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_TORQUE = 0x0E
    SET_LIMITS = 0x0F
    GET_IQ = 0x14
    REBOOT = 0x16
    CLEAR_ERRORS = 0x18


class AxisState(IntEnum):
    """ODrive 0.6 AxisState, as the heartbeat reports it and Set_Axis_State requests it."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    # Listed in the 0.6.10 DBC, absent from older 0.6 enum headers.
    SENSORLESS_CONTROL = 5
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14


class ControlMode(IntEnum):
    """ODrive ControlMode under ODrive's names, with short aliases (TORQUE is TORQUE_CONTROL)."""

    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3
    VOLTAGE = 0
    TORQUE = 1
    VELOCITY = 2
    POSITION = 3


class InputMode(IntEnum):
    """ODrive InputMode: how a setpoint is shaped before the controller sees it."""

    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class ProcedureResult(IntEnum):
    """ODrive 0.6 ProcedureResult, reported in the heartbeat after a state request."""

    SUCCESS = 0
    BUSY = 1
    CANCELLED = 2
    DISARMED = 3
    NO_RESPONSE = 4
    POLE_PAIR_CPR_MISMATCH = 5
    PHASE_RESISTANCE_OUT_OF_RANGE = 6
    PHASE_INDUCTANCE_OUT_OF_RANGE = 7
    UNBALANCED_PHASES = 8
    INVALID_MOTOR_TYPE = 9
    ILLEGAL_HALL_STATE = 10
    TIMEOUT = 11
    HOMING_WITHOUT_ENDSTOP = 12
    INVALID_STATE = 13
    NOT_CALIBRATED = 14
    NOT_CONVERGING = 15


class RebootAction(IntEnum):
    """Payload of Reboot (0x16) in firmware 0.6; 0.5 sent Reboot with no payload."""

    REBOOT = 0
    SAVE_CONFIGURATION = 1
    ERASE_CONFIGURATION = 2
    ENTER_DFU_MODE = 3


class AxisError(IntFlag):
    """ODrive 0.6 ODriveError bits (heartbeat Axis_Error, Active_Errors, Disarm_Reason).

    These are not the 0.5 AxisError bits: there WATCHDOG_TIMER_EXPIRED was 0x800,
    which in 0.6 means DC_BUS_OVER_REGEN_CURRENT.
    """

    NONE = 0
    INITIALIZING = 0x00000001
    SYSTEM_LEVEL = 0x00000002
    TIMING_ERROR = 0x00000004
    MISSING_ESTIMATE = 0x00000008
    BAD_CONFIG = 0x00000010
    DRV_FAULT = 0x00000020
    MISSING_INPUT = 0x00000040
    DC_BUS_OVER_VOLTAGE = 0x00000100
    DC_BUS_UNDER_VOLTAGE = 0x00000200
    DC_BUS_OVER_CURRENT = 0x00000400
    DC_BUS_OVER_REGEN_CURRENT = 0x00000800
    CURRENT_LIMIT_VIOLATION = 0x00001000
    MOTOR_OVER_TEMP = 0x00002000
    INVERTER_OVER_TEMP = 0x00004000
    VELOCITY_LIMIT_VIOLATION = 0x00008000
    POSITION_LIMIT_VIOLATION = 0x00010000
    WATCHDOG_TIMER_EXPIRED = 0x01000000
    ESTOP_REQUESTED = 0x02000000
    SPINOUT_DETECTED = 0x04000000
    BRAKE_RESISTOR_DISARMED = 0x08000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


class DecodeFault(Fault):
    """Why a frame was dropped; the loop counts these rather than crashing on them."""

    EXTENDED_ID = "extended_id"
    UNKNOWN_COMMAND = "unknown_command"
    WRONG_LENGTH = "wrong_length"
    NON_FINITE = "non_finite"
    BAD_VALUE = "bad_value"


# --- messages -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """ODrive → host status; axis_error holds AxisError bits, axis_state an AxisState."""

    axis_error: int
    axis_state: int
    procedure_result: int
    # ODrive's DBC makes this a 1-bit signal at bit 48, not a whole byte.
    trajectory_done: int


@dataclass(frozen=True, slots=True)
class Estop:
    """Host → ODrive: disarm now (sets ESTOP_REQUESTED); carries no payload."""


@dataclass(frozen=True, slots=True)
class GetError:
    """ODrive → host: what is wrong now and why the axis last disarmed (AxisError bits)."""

    active_errors: int
    disarm_reason: int


@dataclass(frozen=True, slots=True)
class SetAxisState:
    """Host → ODrive: request an AxisState (e.g. CLOSED_LOOP_CONTROL to arm)."""

    requested_state: int


@dataclass(frozen=True, slots=True)
class EncoderEstimates:
    """ODrive → host: position in turns (ODrive's "rev") and velocity in turns/s."""

    pos_estimate: float
    vel_estimate: float


@dataclass(frozen=True, slots=True)
class SetControllerMode:
    """Host → ODrive: pick the ControlMode and InputMode the setpoints mean."""

    control_mode: int
    input_mode: int


@dataclass(frozen=True, slots=True)
class SetInputTorque:
    """Host → ODrive: torque setpoint in Nm, the message the loop sends every tick."""

    input_torque: float


@dataclass(frozen=True, slots=True)
class SetLimits:
    """Host → ODrive: velocity limit (turns/s) and motor current limit (A)."""

    velocity_limit: float
    current_limit: float


@dataclass(frozen=True, slots=True)
class Iq:
    """ODrive → host: commanded and measured q-axis current in A."""

    iq_setpoint: float
    iq_measured: float


@dataclass(frozen=True, slots=True)
class Reboot:
    """Host → ODrive: reboot, optionally saving or erasing config first (RebootAction)."""

    action: int = RebootAction.REBOOT


@dataclass(frozen=True, slots=True)
class ClearErrors:
    """Host → ODrive: clear errors and disarm reason; identify is ODrive's u8 flag."""

    identify: int = 0


@dataclass(frozen=True, slots=True)
class Request:
    """Host → ODrive: ask for one Get_* message now instead of waiting for its cycle."""

    cmd: int


Message = (
    Heartbeat
    | Estop
    | GetError
    | SetAxisState
    | EncoderEstimates
    | SetControllerMode
    | SetInputTorque
    | SetLimits
    | Iq
    | Reboot
    | ClearErrors
    | Request
)


@dataclass(frozen=True, slots=True)
class Decoded:
    """A frame that parsed: which node sent (or is addressed by) it, and what it says."""

    node_id: int
    msg: Message


@dataclass(frozen=True, slots=True)
class DecodeError(kernel.DecodeError):
    """A frame that did not parse (`reason`, a DecodeFault), kept whole to be logged next to its count."""

    arb_id: int
    data: bytes


# --- ids ------------------------------------------------------------------------------

# Only Get_* messages answer a remote frame (ODrive → host direction in the DBC).
REQUESTABLE: frozenset[int] = frozenset({Cmd.GET_ERROR, Cmd.GET_ENCODER_ESTIMATES, Cmd.GET_IQ})

# DLC ODrive's 0.6 DBC gives each message; ODrive pads with zeros up to it.
DLC: dict[Cmd, int] = dict.fromkeys(Cmd, 8) | {Cmd.ESTOP: 0, Cmd.REBOOT: 1, Cmd.CLEAR_ERRORS: 1}

# Cmd 0 is Get_Version in firmware 0.6, so id 0x7E0 (node 63, cmd 0) is also node 63's
# Get_Version: spinal gives node 63 to the task board and no ODrive may take it.
GET_VERSION = 0x00


@dataclass(frozen=True, slots=True)
class Version:
    """ODrive → host Get_Version (cmd 0, eight u8s), answered to an RTR frame.

    Kept out of `Cmd` and `decode`: the loop never asks for it, and on a finger bus id 0x7E0 is the
    task board's, not node 63's version; `spinal doctor` asks for it with `version_request_id`."""

    protocol_version: int
    hw_version_major: int
    hw_version_minor: int
    hw_version_variant: int
    fw_version_major: int
    fw_version_minor: int
    fw_version_revision: int
    fw_version_unreleased: int

    @property
    def firmware(self) -> str:
        dev = "-dev" if self.fw_version_unreleased else ""
        return f"{self.fw_version_major}.{self.fw_version_minor}.{self.fw_version_revision}{dev}"

    @property
    def hardware(self) -> str:
        return f"{self.hw_version_major}.{self.hw_version_minor}-{self.hw_version_variant}"


_VERSION = struct.Struct("<8B")


def version_request_id(node_id: int) -> int:
    """Id for the RTR frame (DLC 8) asking `node_id` for Get_Version; refused for node 63."""
    if node_id == MAX_NODE_ID:
        raise ValueError("node 63 cmd 0 is the task board's frame on a spinal bus, not a version request")
    return arbitration_id(node_id, GET_VERSION)


def encode_version(node_id: int, version: Version) -> tuple[int, bytes]:
    """(id, payload) of a Get_Version answer."""
    values = [getattr(version, f) for f in Version.__slots__]
    return arbitration_id(node_id, GET_VERSION), _VERSION.pack(*(_u8(v) for v in values))


def decode_version(arb_id: int, data: bytes) -> Decoded | DecodeError:
    """Parse a Get_Version answer; never raises."""
    if not isinstance(arb_id, int) or not 0 <= arb_id <= MAX_STANDARD_ID or arb_id & MAX_CMD_ID:
        return DecodeError(DecodeFault.BAD_VALUE, arb_id if isinstance(arb_id, int) else -1, b"")
    if not isinstance(data, _BYTES_TYPES) or len(data) != _VERSION.size:
        raw = bytes(data) if isinstance(data, _BYTES_TYPES) else b""
        return DecodeError(DecodeFault.WRONG_LENGTH, arb_id, raw)
    return Decoded(arb_id >> 5, Version(*_VERSION.unpack(bytes(data))))


def arbitration_id(node_id: int, cmd: int) -> int:
    """Build the 11-bit id; refuses out-of-range parts so they cannot alias another node."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id {node_id} outside 0..{MAX_NODE_ID}")
    if not 0 <= cmd <= MAX_CMD_ID:
        raise ValueError(f"cmd {cmd} outside 0..{MAX_CMD_ID}")
    return node_id << 5 | cmd


def split_id(arb_id: int) -> tuple[int, int]:
    """Split an 11-bit id into (node_id, cmd)."""
    if not 0 <= arb_id <= MAX_STANDARD_ID:
        raise ValueError(f"arbitration id {arb_id:#x} is not an 11-bit id")
    return arb_id >> 5, arb_id & MAX_CMD_ID


def _check_requestable(cmd: int) -> int:
    if cmd not in REQUESTABLE:
        raise ValueError(f"cmd {cmd:#x} is not a Get_* message ODrive answers")
    return cmd


def encode_request(node_id: int, cmd: int) -> int:
    """Id for an RTR frame asking `node_id` for a Get_* message; send it with DLC[cmd]."""
    return arbitration_id(node_id, _check_requestable(cmd))


# --- encoding -------------------------------------------------------------------------

_SET_INPUT_TORQUE = int(Cmd.SET_INPUT_TORQUE)
_GET_ENCODER_ESTIMATES = int(Cmd.GET_ENCODER_ESTIMATES)
_F32_PAD = struct.Struct("<f4x")
_F32_F32 = struct.Struct("<ff")
_U32_PAD = struct.Struct("<I4x")
_U32_U32 = struct.Struct("<II")
_HEARTBEAT = struct.Struct("<IBBBx")
_U8 = struct.Struct("<B")


def _u32(value: int) -> int:
    if not 0 <= value <= _U32_MAX:
        raise ValueError(f"{value} does not fit a u32")
    return value


def _u8(value: int, top: int = _U8_MAX) -> int:
    if not 0 <= value <= top:
        raise ValueError(f"{value} outside 0..{top}")
    return value


def _pack_floats(packer: struct.Struct, *values: float) -> bytes:
    """Pack finite floats only: a NaN torque must never reach a motor."""
    for value in values:
        if not math.isfinite(value):
            raise ValueError(f"{value} is not finite")
    try:
        return packer.pack(*values)
    except OverflowError as exc:
        raise ValueError(f"{values} overflow float32") from exc


def _heartbeat_payload(
    axis_error: int, axis_state: int, procedure_result: int, trajectory_done: int
) -> bytes:
    # Byte 7 and bits 49-55 stay zero: ODrive's DBC defines nothing there.
    return _HEARTBEAT.pack(_u32(axis_error), _u8(axis_state), _u8(procedure_result), _u8(trajectory_done, 1))


def _hot_id(node_id: int, cmd: int) -> int:
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id {node_id} outside 0..{MAX_NODE_ID}")
    return node_id << 5 | cmd


def encode_input_torque(node_id: int, torque_nm: float) -> tuple[int, bytes]:
    """Hot-path Set_Input_Torque (1,200 a second): checks and pack inlined, no enum lookups."""
    if not math.isfinite(torque_nm):
        raise ValueError(f"{torque_nm} is not finite")
    try:
        return _hot_id(node_id, _SET_INPUT_TORQUE), _F32_PAD.pack(torque_nm)
    except OverflowError as exc:
        raise ValueError(f"{torque_nm} overflows float32") from exc


class TorqueBatch:
    """Set_Input_Torque payloads for several axes, packed by one struct call (a tick's torques)."""

    def __init__(self, n: int) -> None:
        self._packer = struct.Struct("<" + "f4x" * n)

    def pack(self, torques_nm: list[float]) -> bytes:
        """Back-to-back 8-byte payloads; ValueError for a non-finite or float32-overflowing torque."""
        if not math.isfinite(sum(torques_nm)):
            raise ValueError(f"a torque in {torques_nm} is not finite")
        try:
            return self._packer.pack(*torques_nm)
        except (OverflowError, struct.error) as exc:
            raise ValueError(f"a torque in {torques_nm} overflows float32") from exc


class EncoderBatch:
    """Get_Encoder_Estimates payloads for several axes: one struct call each way."""

    def __init__(self, n: int) -> None:
        self._struct = struct.Struct("<" + "ff" * n)
        self.size = self._struct.size

    def pack(self, values: list[float]) -> bytes:
        """`values` is pos0, vel0, pos1, vel1, … (the emulated boards' side)."""
        return self._struct.pack(*values)

    def unpack(self, payload: bytes) -> tuple[float, ...] | None:
        """pos0, vel0, pos1, vel1, …; None if the payload has the wrong size or a value is not finite."""
        if len(payload) != self.size:
            return None
        values = self._struct.unpack(payload)
        return values if math.isfinite(sum(values)) else None


def encode_encoder_estimates(node_id: int, pos: float, vel: float) -> tuple[int, bytes]:
    """Hot-path Get_Encoder_Estimates, sent by the emulated ODrive every feedback tick."""
    if not math.isfinite(pos + vel):
        raise ValueError(f"({pos}, {vel}) is not finite")
    try:
        return _hot_id(node_id, _GET_ENCODER_ESTIMATES), _F32_F32.pack(pos, vel)
    except OverflowError as exc:
        raise ValueError(f"({pos}, {vel}) overflow float32") from exc


def encode_heartbeat(
    node_id: int,
    axis_error: int,
    axis_state: int,
    procedure_result: int = 0,
    trajectory_done: int = 0,
) -> tuple[int, bytes]:
    """Hot-path Heartbeat for the emulated ODrive."""
    payload = _heartbeat_payload(axis_error, axis_state, procedure_result, trajectory_done)
    return arbitration_id(node_id, Cmd.HEARTBEAT), payload


def _payload(msg: Message) -> tuple[int, bytes]:
    """(cmd, payload) for one message, padded to the DBC's DLC."""
    match msg:
        case Heartbeat():
            return Cmd.HEARTBEAT, _heartbeat_payload(
                msg.axis_error, msg.axis_state, msg.procedure_result, msg.trajectory_done
            )
        case Estop():
            return Cmd.ESTOP, b""
        case GetError():
            return Cmd.GET_ERROR, _U32_U32.pack(_u32(msg.active_errors), _u32(msg.disarm_reason))
        case SetAxisState():
            return Cmd.SET_AXIS_STATE, _U32_PAD.pack(_u32(msg.requested_state))
        case EncoderEstimates():
            payload = _pack_floats(_F32_F32, msg.pos_estimate, msg.vel_estimate)
            return Cmd.GET_ENCODER_ESTIMATES, payload
        case SetControllerMode():
            payload = _U32_U32.pack(_u32(msg.control_mode), _u32(msg.input_mode))
            return Cmd.SET_CONTROLLER_MODE, payload
        case SetInputTorque():
            return Cmd.SET_INPUT_TORQUE, _pack_floats(_F32_PAD, msg.input_torque)
        case SetLimits():
            return Cmd.SET_LIMITS, _pack_floats(_F32_F32, msg.velocity_limit, msg.current_limit)
        case Iq():
            return Cmd.GET_IQ, _pack_floats(_F32_F32, msg.iq_setpoint, msg.iq_measured)
        case Reboot():
            return Cmd.REBOOT, _U8.pack(_u8(msg.action))
        case ClearErrors():
            return Cmd.CLEAR_ERRORS, _U8.pack(_u8(msg.identify))
        case Request():
            return _check_requestable(msg.cmd), b""
    raise TypeError(f"not a CANSimple message: {msg!r}")


def encode(node_id: int, msg: Message) -> tuple[int, bytes]:
    """(arbitration id, payload); raises ValueError on values the wire cannot carry.

    A Request encodes to an empty payload and must be sent as an RTR frame.
    """
    cmd, payload = _payload(msg)
    return arbitration_id(node_id, cmd), payload


# --- decoding -------------------------------------------------------------------------

# Unpackers cover only the meaningful bytes: a frame may be longer (ODrive pads to its
# DLC, usually 8) but never shorter than the data it must carry.
_D_NONE = struct.Struct("<")
_D_F32 = struct.Struct("<f")
_D_U32 = struct.Struct("<I")
_D_HEARTBEAT = struct.Struct("<IBBB")
_BYTES_TYPES = (bytes, bytearray, memoryview)


def _heartbeat(values: tuple) -> Heartbeat:
    error, state, result, flags = values
    return Heartbeat(error, state, result, flags & 1)


# cmd -> (unpacker, message builder, payload carries floats)
_DECODERS: dict[int, tuple[struct.Struct, Callable[[tuple], Message], bool]] = {
    Cmd.HEARTBEAT: (_D_HEARTBEAT, _heartbeat, False),
    Cmd.ESTOP: (_D_NONE, lambda _: Estop(), False),
    Cmd.GET_ERROR: (_U32_U32, lambda v: GetError(*v), False),
    Cmd.SET_AXIS_STATE: (_D_U32, lambda v: SetAxisState(*v), False),
    Cmd.GET_ENCODER_ESTIMATES: (_F32_F32, lambda v: EncoderEstimates(*v), True),
    Cmd.SET_CONTROLLER_MODE: (_U32_U32, lambda v: SetControllerMode(*v), False),
    Cmd.SET_INPUT_TORQUE: (_D_F32, lambda v: SetInputTorque(*v), True),
    Cmd.SET_LIMITS: (_F32_F32, lambda v: SetLimits(*v), True),
    Cmd.GET_IQ: (_F32_F32, lambda v: Iq(*v), True),
    Cmd.REBOOT: (_U8, lambda v: Reboot(*v), False),
    Cmd.CLEAR_ERRORS: (_U8, lambda v: ClearErrors(*v), False),
}


def _finite(values: tuple) -> bool:
    # Unpacked float32s cannot overflow a double when summed, so the sum is finite
    # exactly when every value is; one isfinite call instead of one per field.
    return math.isfinite(sum(values))


def decode(
    arb_id: int, data: bytes, *, is_remote: bool = False, is_extended: bool = False
) -> Decoded | DecodeError:
    """Parse one received frame; never raises, whatever it is handed.

    Frames longer than needed (up to 8 bytes) are accepted and the padding ignored,
    since ODrive sends DLC 8. A zero-length data frame on a Get_* id decodes as a
    Request: ODrive's docs accept it in place of an RTR frame.
    """
    safe_id = arb_id if isinstance(arb_id, int) else -1
    if not isinstance(data, _BYTES_TYPES):
        return DecodeError(DecodeFault.BAD_VALUE, safe_id, b"")
    raw = bytes(data)
    if len(raw) > MAX_DLC:
        return DecodeError(DecodeFault.WRONG_LENGTH, safe_id, raw)
    if not 0 <= safe_id <= MAX_EXTENDED_ID:
        return DecodeError(DecodeFault.BAD_VALUE, safe_id, raw)
    if is_extended:
        return DecodeError(DecodeFault.EXTENDED_ID, safe_id, raw)
    if safe_id > MAX_STANDARD_ID:
        return DecodeError(DecodeFault.BAD_VALUE, safe_id, raw)
    node_id, cmd = safe_id >> 5, safe_id & MAX_CMD_ID
    spec = _DECODERS.get(cmd)
    if spec is None:
        return DecodeError(DecodeFault.UNKNOWN_COMMAND, safe_id, raw)
    if is_remote or (not raw and cmd in REQUESTABLE):
        if cmd not in REQUESTABLE:
            return DecodeError(DecodeFault.BAD_VALUE, safe_id, raw)
        return Decoded(node_id, Request(cmd))
    unpacker, build, has_floats = spec
    if len(raw) < unpacker.size:
        return DecodeError(DecodeFault.WRONG_LENGTH, safe_id, raw)
    values = unpacker.unpack_from(raw)
    if has_floats and not _finite(values):
        return DecodeError(DecodeFault.NON_FINITE, safe_id, raw)
    return Decoded(node_id, build(values))


_FAST: dict[int, tuple[struct.Struct, bool]] = {
    cmd: (unpacker, floats) for cmd, (unpacker, _, floats) in _DECODERS.items()
}


def decode_fast(arb_id: int, data: bytes) -> tuple[int, int, tuple] | None:
    """Hot-path decode of a standard data frame to (node, cmd, field values).

    Skips the dataclasses; returns None for anything `decode` would not turn into a
    plain message (call `decode` then to learn and count why). Remote and extended
    frames must not be passed here. Runs ~50,000 times a second in lockstep, so every
    check is one operation: a type error from unpacking stands in for isinstance.
    """
    try:
        cmd = arb_id & MAX_CMD_ID
        spec = _FAST.get(cmd)
        if spec is None or arb_id >> 11 or arb_id < 0:
            return None
        unpacker, has_floats = spec
        n = len(data)
        if n < unpacker.size or n > MAX_DLC:
            return None
        values = unpacker.unpack_from(data)
    except (TypeError, struct.error):
        return None
    if has_floats:
        # One or two float32s: their double sum is finite exactly when each of them is.
        if not math.isfinite(values[0] + values[-1]):
            return None
    elif unpacker is _D_HEARTBEAT:
        values = (values[0], values[1], values[2], values[3] & 1)
    return arb_id >> 5, cmd, values


class FrameCounters(kernel.FrameCounters):
    """CANSimple frames decoded and dropped, by DecodeFault."""

    __slots__ = ()
    FAULTS = DecodeFault


def enum_name(enum_cls: type[IntEnum], value: int) -> str:
    """A field's name for logs and causes, without raising on a value the enum does not know."""
    try:
        return enum_cls(value).name
    except ValueError:
        return f"{enum_cls.__name__}({value})"
