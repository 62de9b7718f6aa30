"""CANopen (CiA 301) wire codec for what the loop needs: NMT, heartbeat, SYNC, SDO, EMCY and PDOs; no I/O.

Frames are (11-bit COB-ID, payload) pairs; multi-byte fields are little-endian as CiA 301 defines them.
The `canopen` package is a complete master, but it runs on its own threads; the loop cannot depend on
those, so this codec is ours (pure functions). Encoders raise ValueError on values the wire cannot
carry; decoders never raise: a malformed frame becomes a counted `DecodeError`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from spinal.firmware_host.protocols import kernel
from spinal.firmware_host.protocols.kernel import Fault

MAX_NODE_ID = 0x7F
MAX_STANDARD_ID = 0x7FF
FUNCTION_MASK = 0x780
NODE_MASK = 0x7F
SDO_DLC = 8
EMCY_DLC = 8
MAX_PDO_BITS = 64
EMCY_VENDOR_BYTES = 5
SEGMENT_BYTES = 7
EXPEDITED_BYTES = 4


class Function(IntEnum):
    """The function code (COB-ID bits 7–10) of CiA 301's pre-defined connection set."""

    NMT = 0x000
    SYNC_EMCY = 0x080  # node 0 is SYNC, nodes 1–127 their EMCY
    TIME = 0x100
    TPDO1 = 0x180
    RPDO1 = 0x200
    TPDO2 = 0x280
    RPDO2 = 0x300
    TPDO3 = 0x380
    RPDO3 = 0x400
    TPDO4 = 0x480
    RPDO4 = 0x500
    SDO_TX = 0x580  # server → client
    SDO_RX = 0x600  # client → server
    HEARTBEAT = 0x700


class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of the frame on COB-ID 0x000)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states as a heartbeat reports them; INITIALISING (0x00) is the boot-up message."""

    INITIALISING = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class SdoAbortCode(IntEnum):
    """CiA 301 SDO abort codes (u32 in bytes 4–7 of an abort frame)."""

    TOGGLE_NOT_ALTERNATED = 0x05030000
    TIMED_OUT = 0x05040000
    COMMAND_SPECIFIER = 0x05040001
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    READ_WRITE_ONLY = 0x06010001
    WRITE_READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    CANNOT_MAP = 0x06040041
    PDO_LENGTH_EXCEEDED = 0x06040042
    PARAMETER_INCOMPATIBLE = 0x06040043
    INTERNAL_INCOMPATIBILITY = 0x06040047
    HARDWARE_ERROR = 0x06060000
    LENGTH_MISMATCH = 0x06070010
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    INVALID_VALUE = 0x06090030
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    MAX_LESS_THAN_MIN = 0x06090036
    NO_SDO_CONNECTION = 0x060A0023
    GENERAL = 0x08000000
    CANNOT_STORE = 0x08000020
    LOCAL_CONTROL = 0x08000021
    DEVICE_STATE = 0x08000022
    NO_OD = 0x08000023


class EmcyCode(IntEnum):
    """CiA 301 emergency error codes (u16, bytes 0–1 of an EMCY frame) that spinal's boards use."""

    NO_ERROR = 0x0000  # error reset: the errors the code named are gone
    GENERIC = 0x1000
    CURRENT = 0x2000
    VOLTAGE = 0x3000
    TEMPERATURE = 0x4000
    HARDWARE = 0x5000
    SOFTWARE = 0x6000
    MONITORING = 0x8000
    COMMUNICATION = 0x8100
    CAN_OVERRUN = 0x8110
    CAN_PASSIVE = 0x8120
    HEARTBEAT = 0x8130  # life guard or heartbeat consumer timeout
    BUS_OFF_RECOVERED = 0x8140
    PROTOCOL = 0x8200
    PDO_LENGTH = 0x8210  # PDO not processed: shorter than its mapping
    PDO_LENGTH_EXCEEDED = 0x8220  # PDO longer than its mapping (processed)
    RPDO_TIMEOUT = 0x8250
    EXTERNAL = 0x9000
    DEVICE_SPECIFIC = 0xFF00


class ErrorRegister(IntFlag):
    """Object 0x1001 bits, sent as byte 2 of every EMCY; GENERIC is set while any error is."""

    NONE = 0
    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    PROFILE = 0x20
    MANUFACTURER = 0x80


class DataType(IntEnum):
    """CiA 301 static data type indices, as EDS files name them in DataType."""

    BOOLEAN = 0x0001
    INTEGER8 = 0x0002
    INTEGER16 = 0x0003
    INTEGER32 = 0x0004
    UNSIGNED8 = 0x0005
    UNSIGNED16 = 0x0006
    UNSIGNED32 = 0x0007
    REAL32 = 0x0008
    VISIBLE_STRING = 0x0009
    OCTET_STRING = 0x000A
    REAL64 = 0x0011
    INTEGER64 = 0x0015
    UNSIGNED64 = 0x001B


class DecodeFault(Fault):
    """Why a frame was dropped; the loop counts these rather than crashing on them."""

    WRONG_LENGTH = "wrong_length"
    BAD_VALUE = "bad_value"
    UNKNOWN_COMMAND = "unknown_command"
    NON_FINITE = "non_finite"


@dataclass(frozen=True, slots=True)
class DecodeError(kernel.DecodeError):
    """A payload that did not parse (`reason`, a DecodeFault), kept whole to be logged next to its count."""

    data: bytes


# --- COB-IDs ---------------------------------------------------------------------------------------------


def _node(node_id: int, lowest: int = 1) -> int:
    if not isinstance(node_id, int) or not lowest <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node id {node_id!r} outside {lowest}..{MAX_NODE_ID}")
    return node_id


_PER_NODE = frozenset(int(f) for f in Function) - {Function.NMT, Function.TIME}


def cob_id(function: int, node_id: int) -> int:
    """COB-ID of a node's object in the pre-defined connection set (e.g. Function.TPDO1, node 0x10)."""
    if function not in _PER_NODE:
        raise ValueError(f"{function!r} is not a per-node function code")
    return function | _node(node_id)


def split_cob_id(cob: int) -> tuple[int, int]:
    """(function code, node id) of an 11-bit COB-ID; the function may be one CiA 301 does not define."""
    if not isinstance(cob, int) or not 0 <= cob <= MAX_STANDARD_ID:
        raise ValueError(f"COB-ID {cob!r} is not an 11-bit id")
    return cob & FUNCTION_MASK, cob & NODE_MASK


def is_restricted_can_id(can_id: int) -> bool:
    """CiA 301's restricted CAN-IDs (NMT, reserved, default SDO and heartbeat ranges): no PDO may use one."""
    return (
        can_id <= 0x7F
        or 0x101 <= can_id <= 0x180
        or 0x581 <= can_id <= 0x5FF
        or 0x601 <= can_id <= 0x67F
        or 0x6E0 <= can_id <= 0x6FF
        or can_id >= 0x701
    )


_BYTES_TYPES = (bytes, bytearray, memoryview)


def _raw(data: object) -> bytes | DecodeError:
    if not isinstance(data, _BYTES_TYPES):
        return DecodeError(DecodeFault.BAD_VALUE, b"")
    return bytes(data)


# --- NMT and heartbeat -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class NmtMessage:
    """Master → nodes: a state change for `node_id` (0 addresses every node)."""

    command: int
    node_id: int


_NMT_COMMANDS = frozenset(int(c) for c in NmtCommand)
_NMT_STATES = frozenset(int(s) for s in NmtState)


def encode_nmt(command: int, node_id: int) -> tuple[int, bytes]:
    """NMT frame on COB-ID 0x000: command specifier, node id (0 = all nodes)."""
    if command not in _NMT_COMMANDS:
        raise ValueError(f"{command!r} is not an NMT command")
    return Function.NMT, bytes((command, _node(node_id, lowest=0)))


def decode_nmt(data: bytes) -> NmtMessage | DecodeError:
    """Parse the 2-byte NMT frame; never raises."""
    raw = _raw(data)
    if isinstance(raw, DecodeError):
        return raw
    if len(raw) != 2:
        return DecodeError(DecodeFault.WRONG_LENGTH, raw)
    if raw[0] not in _NMT_COMMANDS:
        return DecodeError(DecodeFault.UNKNOWN_COMMAND, raw)
    if raw[1] > MAX_NODE_ID:
        return DecodeError(DecodeFault.BAD_VALUE, raw)
    return NmtMessage(raw[0], raw[1])


def encode_heartbeat(node_id: int, state: int) -> tuple[int, bytes]:
    """Heartbeat (or, with INITIALISING, boot-up) frame: one byte, the NMT state."""
    if state not in _NMT_STATES:
        raise ValueError(f"{state!r} is not an NMT state")
    return Function.HEARTBEAT | _node(node_id), bytes((state,))


def decode_heartbeat(data: bytes) -> int | DecodeError:
    """The NMT state a heartbeat reports (0x00 is boot-up); never raises."""
    raw = _raw(data)
    if isinstance(raw, DecodeError):
        return raw
    if len(raw) != 1:
        return DecodeError(DecodeFault.WRONG_LENGTH, raw)
    if raw[0] not in _NMT_STATES:  # bit 7 is reserved in the heartbeat (it toggles only in node guarding)
        return DecodeError(DecodeFault.BAD_VALUE, raw)
    return raw[0]


# --- SYNC ------------------------------------------------------------------------------------------------

SYNC_COB_ID = int(Function.SYNC_EMCY)  # CiA 301's default COB-ID SYNC (object 0x1005)
MAX_SYNC_COUNTER = 240


def encode_sync(counter: int = 0) -> tuple[int, bytes]:
    """SYNC frame on 0x080: no data, or (counter 1..240, where 0x1019 enables it) the counter byte."""
    if counter == 0:
        return SYNC_COB_ID, b""
    if not isinstance(counter, int) or not 1 <= counter <= MAX_SYNC_COUNTER:
        raise ValueError(f"SYNC counter {counter!r} outside 1..{MAX_SYNC_COUNTER}")
    return SYNC_COB_ID, bytes((counter,))


def decode_sync(data: bytes) -> int | DecodeError:
    """The SYNC's counter (0 when it carries none); never raises."""
    raw = _raw(data)
    if isinstance(raw, DecodeError):
        return raw
    if not raw:
        return 0
    if len(raw) != 1:
        return DecodeError(DecodeFault.WRONG_LENGTH, raw)
    if not 1 <= raw[0] <= MAX_SYNC_COUNTER:
        return DecodeError(DecodeFault.BAD_VALUE, raw)
    return raw[0]


# --- EMCY ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Emcy:
    """Node → all: an error event (code), the error register after it, 5 manufacturer bytes."""

    code: int
    register: int
    vendor: bytes = bytes(EMCY_VENDOR_BYTES)


_EMCY = struct.Struct("<HB5s")


def encode_emcy(node_id: int, code: int, register: int, vendor: bytes = b"") -> tuple[int, bytes]:
    """EMCY frame on 0x080 + node: u16 code, u8 error register, vendor bytes zero-padded to 5."""
    if not 0 <= code <= 0xFFFF:
        raise ValueError(f"EMCY code {code!r} is not a u16")
    if not 0 <= register <= 0xFF:
        raise ValueError(f"error register {register!r} is not a u8")
    if len(vendor) > EMCY_VENDOR_BYTES:
        raise ValueError(f"EMCY carries {EMCY_VENDOR_BYTES} vendor bytes, not {len(vendor)}")
    return Function.SYNC_EMCY | _node(node_id), _EMCY.pack(code, register, bytes(vendor))


def decode_emcy(data: bytes) -> Emcy | DecodeError:
    """Parse an 8-byte EMCY; never raises. A wrong-length frame on an EMCY id still means trouble."""
    raw = _raw(data)
    if isinstance(raw, DecodeError):
        return raw
    if len(raw) != EMCY_DLC:
        return DecodeError(DecodeFault.WRONG_LENGTH, raw)
    return Emcy(*_EMCY.unpack(raw))


# --- SDO -------------------------------------------------------------------------------------------------

# Command specifiers (bits 5–7 of byte 0). Client → server: ccs; server → client: scs.
_CCS_DOWNLOAD_SEGMENT = 0
_CCS_INITIATE_DOWNLOAD = 1
_CCS_INITIATE_UPLOAD = 2
_CCS_UPLOAD_SEGMENT = 3
_CS_ABORT = 4
_SCS_UPLOAD_SEGMENT = 0
_SCS_DOWNLOAD_SEGMENT = 1
_SCS_INITIATE_UPLOAD = 2
_SCS_INITIATE_DOWNLOAD = 3
_EXPEDITED = 0x02
_SIZE = 0x01
_LAST = 0x01

_SDO_HEAD_U32 = struct.Struct("<BHBI")
_SDO_HEAD_DATA = struct.Struct("<BHB4s")


@dataclass(frozen=True, slots=True)
class SdoUploadRequest:
    """Client → server: read index:subindex (initiate upload)."""

    index: int
    subindex: int


@dataclass(frozen=True, slots=True)
class SdoDownloadRequest:
    """Client → server: expedited write of 1–4 bytes (4 when the client gave no size)."""

    index: int
    subindex: int
    data: bytes
    size_indicated: bool = True


@dataclass(frozen=True, slots=True)
class SdoSegmentedDownloadRequest:
    """Client → server: start a segmented write of `size` bytes (None: size not given)."""

    index: int
    subindex: int
    size: int | None


@dataclass(frozen=True, slots=True)
class SdoDownloadSegment:
    """Client → server: one segment of a segmented write."""

    toggle: int
    data: bytes
    last: bool


@dataclass(frozen=True, slots=True)
class SdoUploadSegmentRequest:
    """Client → server: send the next segment of a segmented read."""

    toggle: int


@dataclass(frozen=True, slots=True)
class SdoUploadResponse:
    """Server → client: expedited read answer (0x4F/0x4B/0x47/0x43 for 1/2/3/4 bytes)."""

    index: int
    subindex: int
    data: bytes
    size_indicated: bool = True


@dataclass(frozen=True, slots=True)
class SdoSegmentedUploadResponse:
    """Server → client: the value is longer than 4 bytes; `size` bytes follow in segments."""

    index: int
    subindex: int
    size: int | None


@dataclass(frozen=True, slots=True)
class SdoUploadSegment:
    """Server → client: one segment (1–7 bytes) of a segmented read; `last` ends the transfer."""

    toggle: int
    data: bytes
    last: bool


@dataclass(frozen=True, slots=True)
class SdoDownloadResponse:
    """Server → client: the write of index:subindex succeeded."""

    index: int
    subindex: int


@dataclass(frozen=True, slots=True)
class SdoDownloadSegmentResponse:
    """Server → client: segment `toggle` of a segmented write was taken."""

    toggle: int


@dataclass(frozen=True, slots=True)
class SdoAbort:
    """Either direction: the transfer of index:subindex ends with a CiA 301 abort code."""

    index: int
    subindex: int
    code: int


SdoRequest = (
    SdoUploadRequest
    | SdoDownloadRequest
    | SdoSegmentedDownloadRequest
    | SdoDownloadSegment
    | SdoUploadSegmentRequest
    | SdoAbort
)
SdoResponse = (
    SdoUploadResponse
    | SdoSegmentedUploadResponse
    | SdoUploadSegment
    | SdoDownloadResponse
    | SdoDownloadSegmentResponse
    | SdoAbort
)


def _mux(index: int, subindex: int) -> None:
    if not 0 <= index <= 0xFFFF or not 0 <= subindex <= 0xFF:
        raise ValueError(f"{index!r}:{subindex!r} is not an index:subindex")


def _sdo_rx(node_id: int) -> int:
    return Function.SDO_RX | _node(node_id)


def _sdo_tx(node_id: int) -> int:
    return Function.SDO_TX | _node(node_id)


def _expedited_byte(cs: int, data: bytes) -> int:
    if not 1 <= len(data) <= EXPEDITED_BYTES:
        raise ValueError(f"an expedited transfer carries 1..4 bytes, not {len(data)}")
    return cs << 5 | (EXPEDITED_BYTES - len(data)) << 2 | _EXPEDITED | _SIZE


def _toggle_bit(toggle: int) -> int:
    if toggle not in (0, 1):
        raise ValueError(f"toggle must be 0 or 1, not {toggle!r}")
    return toggle << 4


def _segment_byte(cs: int, toggle: int, data: bytes, last: bool) -> int:
    if not 0 <= len(data) <= SEGMENT_BYTES:
        raise ValueError(f"a segment carries 0..7 bytes, not {len(data)}")
    return cs << 5 | _toggle_bit(toggle) | (SEGMENT_BYTES - len(data)) << 1 | (_LAST if last else 0)


def encode_sdo_upload_request(node_id: int, index: int, subindex: int) -> tuple[int, bytes]:
    """Client → server 0x600+node: `40 idx_lo idx_hi sub 00 00 00 00`."""
    _mux(index, subindex)
    return _sdo_rx(node_id), _SDO_HEAD_U32.pack(_CCS_INITIATE_UPLOAD << 5, index, subindex, 0)


def encode_sdo_download_request(node_id: int, index: int, subindex: int, data: bytes) -> tuple[int, bytes]:
    """Client → server: expedited write with size indicated (0x2F/0x2B/0x27/0x23 for 1/2/3/4 bytes)."""
    _mux(index, subindex)
    head = _expedited_byte(_CCS_INITIATE_DOWNLOAD, data)
    return _sdo_rx(node_id), _SDO_HEAD_DATA.pack(head, index, subindex, bytes(data))


def encode_sdo_upload_segment_request(node_id: int, toggle: int) -> tuple[int, bytes]:
    """Client → server: next segment please (0x60, then 0x70, alternating)."""
    return _sdo_rx(node_id), bytes((_CCS_UPLOAD_SEGMENT << 5 | _toggle_bit(toggle),)) + bytes(7)


def encode_sdo_upload_response(node_id: int, index: int, subindex: int, data: bytes) -> tuple[int, bytes]:
    """Server → client 0x580+node: expedited answer with size indicated, data zero-padded to 4 bytes."""
    _mux(index, subindex)
    head = _expedited_byte(_SCS_INITIATE_UPLOAD, data)
    return _sdo_tx(node_id), _SDO_HEAD_DATA.pack(head, index, subindex, bytes(data))


def encode_sdo_segmented_upload_response(
    node_id: int, index: int, subindex: int, size: int
) -> tuple[int, bytes]:
    """Server → client: 0x41 with the value's length in bytes 4–7; segments follow on request."""
    _mux(index, subindex)
    if not 0 <= size <= 0xFFFFFFFF:
        raise ValueError(f"size {size!r} is not a u32")
    return _sdo_tx(node_id), _SDO_HEAD_U32.pack(_SCS_INITIATE_UPLOAD << 5 | _SIZE, index, subindex, size)


def encode_sdo_upload_segment(node_id: int, toggle: int, data: bytes, last: bool) -> tuple[int, bytes]:
    """Server → client: one segment of 0–7 bytes, zero-padded; n in byte 0 counts the unused bytes."""
    head = _segment_byte(_SCS_UPLOAD_SEGMENT, toggle, data, last)
    return _sdo_tx(node_id), bytes((head,)) + bytes(data).ljust(SEGMENT_BYTES, b"\0")


def encode_sdo_download_response(node_id: int, index: int, subindex: int) -> tuple[int, bytes]:
    """Server → client: `60 idx_lo idx_hi sub 00 00 00 00`, the write succeeded."""
    _mux(index, subindex)
    return _sdo_tx(node_id), _SDO_HEAD_U32.pack(_SCS_INITIATE_DOWNLOAD << 5, index, subindex, 0)


def encode_sdo_abort(
    node_id: int, index: int, subindex: int, code: int, *, from_server: bool = True
) -> tuple[int, bytes]:
    """Abort (0x80) with its u32 code, on the server's id (0x580+node) or the client's (0x600+node)."""
    _mux(index, subindex)
    if not 0 <= code <= 0xFFFFFFFF:
        raise ValueError(f"abort code {code!r} is not a u32")
    cob = _sdo_tx(node_id) if from_server else _sdo_rx(node_id)
    return cob, _SDO_HEAD_U32.pack(_CS_ABORT << 5, index, subindex, code)


def _sdo_frame(data: object) -> bytes | DecodeError:
    raw = _raw(data)
    if isinstance(raw, DecodeError):
        return raw
    if len(raw) != SDO_DLC:  # CiA 301 fixes every SDO frame at 8 bytes
        return DecodeError(DecodeFault.WRONG_LENGTH, raw)
    return raw


def _expedited_data(head: int, raw: bytes) -> tuple[bytes, bool]:
    if head & _SIZE:
        return raw[4 : 4 + EXPEDITED_BYTES - (head >> 2 & 0x3)], True
    return raw[4:8], False


def _segment(head: int, raw: bytes) -> tuple[int, bytes, bool]:
    return head >> 4 & 1, raw[1 : 1 + SEGMENT_BYTES - (head >> 1 & 0x7)], bool(head & _LAST)


def decode_sdo_request(data: bytes) -> SdoRequest | DecodeError:
    """Parse a client → server frame (what an SDO server receives on 0x600+node); never raises.

    Block transfers (ccs 5 and 6) come back as UNKNOWN_COMMAND: a server answers them with abort
    COMMAND_SPECIFIER, which CiA 301 allows.
    """
    raw = _sdo_frame(data)
    if isinstance(raw, DecodeError):
        return raw
    head = raw[0]
    ccs = head >> 5
    if ccs == _CCS_UPLOAD_SEGMENT:
        return SdoUploadSegmentRequest(head >> 4 & 1)
    if ccs == _CCS_DOWNLOAD_SEGMENT:
        return SdoDownloadSegment(*_segment(head, raw))
    _, index, subindex, value = _SDO_HEAD_U32.unpack(raw)
    if ccs == _CCS_INITIATE_UPLOAD:
        return SdoUploadRequest(index, subindex)
    if ccs == _CS_ABORT:
        return SdoAbort(index, subindex, value)
    if ccs == _CCS_INITIATE_DOWNLOAD:
        if head & _EXPEDITED:
            payload, sized = _expedited_data(head, raw)
            return SdoDownloadRequest(index, subindex, payload, sized)
        return SdoSegmentedDownloadRequest(index, subindex, value if head & _SIZE else None)
    return DecodeError(DecodeFault.UNKNOWN_COMMAND, raw)


def decode_sdo_response(data: bytes) -> SdoResponse | DecodeError:
    """Parse a server → client frame (what an SDO client receives on 0x580+node); never raises."""
    raw = _sdo_frame(data)
    if isinstance(raw, DecodeError):
        return raw
    head = raw[0]
    scs = head >> 5
    if scs == _SCS_UPLOAD_SEGMENT:
        return SdoUploadSegment(*_segment(head, raw))
    if scs == _SCS_DOWNLOAD_SEGMENT:
        return SdoDownloadSegmentResponse(head >> 4 & 1)
    _, index, subindex, value = _SDO_HEAD_U32.unpack(raw)
    if scs == _SCS_INITIATE_DOWNLOAD:
        return SdoDownloadResponse(index, subindex)
    if scs == _CS_ABORT:
        return SdoAbort(index, subindex, value)
    if scs == _SCS_INITIATE_UPLOAD:
        if head & _EXPEDITED:
            payload, sized = _expedited_data(head, raw)
            return SdoUploadResponse(index, subindex, payload, sized)
        return SdoSegmentedUploadResponse(index, subindex, value if head & _SIZE else None)
    return DecodeError(DecodeFault.UNKNOWN_COMMAND, raw)


# --- values of the CiA 301 data types --------------------------------------------------------------------

_SIGNED = frozenset({DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32, DataType.INTEGER64})
_REAL = {DataType.REAL32: struct.Struct("<f"), DataType.REAL64: struct.Struct("<d")}

# Size in bits of each fixed-size type (BOOLEAN occupies one byte outside a PDO).
TYPE_BITS: dict[int, int] = {
    DataType.BOOLEAN: 8,
    DataType.INTEGER8: 8,
    DataType.INTEGER16: 16,
    DataType.INTEGER32: 32,
    DataType.INTEGER64: 64,
    DataType.UNSIGNED8: 8,
    DataType.UNSIGNED16: 16,
    DataType.UNSIGNED32: 32,
    DataType.UNSIGNED64: 64,
    DataType.REAL32: 32,
    DataType.REAL64: 64,
}


def _int_range(data_type: int, bits: int) -> tuple[int, int]:
    if data_type in _SIGNED:
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return 0, (1 << bits) - 1


def _check_int(data_type: int, bits: int, value: object) -> int:
    if data_type == DataType.BOOLEAN:
        if value not in (0, 1) or isinstance(value, float):
            raise ValueError(f"{value!r} is not a BOOLEAN")
        return int(value)  # type: ignore[call-overload]
    if not isinstance(value, int):
        raise ValueError(f"{value!r} is not an integer")
    low, high = _int_range(data_type, bits)
    if not low <= value <= high:
        raise ValueError(f"{value} outside {low}..{high} for {bits} bits")
    return value


def encode_value(data_type: int, value: int | float | bool | str | bytes) -> bytes:
    """A value's bytes as SDO carries them (little-endian; strings as they are)."""
    if data_type == DataType.VISIBLE_STRING:
        if not isinstance(value, str):
            raise ValueError(f"{value!r} is not a string")
        return value.encode("ascii")
    if data_type == DataType.OCTET_STRING:
        if not isinstance(value, _BYTES_TYPES):
            raise ValueError(f"{value!r} is not bytes")
        return bytes(value)
    real = _REAL.get(data_type)  # type: ignore[call-overload]
    if real is not None:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"{value!r} is not a finite real")
        try:
            return real.pack(value)
        except OverflowError as exc:
            raise ValueError(f"{value} overflows REAL32") from exc
    bits = TYPE_BITS.get(data_type)
    if bits is None:
        raise ValueError(f"data type {data_type:#x} is not supported")
    number = _check_int(data_type, bits, value)
    return number.to_bytes(bits // 8, "little", signed=data_type in _SIGNED)


def decode_value(data_type: int, data: bytes) -> int | float | bool | str | bytes | DecodeError:
    """A value from its SDO bytes; fixed-size types must come whole. Never raises."""
    raw = _raw(data)
    if isinstance(raw, DecodeError):
        return raw
    if data_type == DataType.VISIBLE_STRING:
        if not raw.isascii():
            return DecodeError(DecodeFault.BAD_VALUE, raw)
        return raw.decode("ascii")
    if data_type == DataType.OCTET_STRING:
        return raw
    bits = TYPE_BITS.get(data_type)
    if bits is None:
        return DecodeError(DecodeFault.BAD_VALUE, raw)
    if len(raw) != bits // 8:
        return DecodeError(DecodeFault.WRONG_LENGTH, raw)
    real = _REAL.get(data_type)  # type: ignore[call-overload]
    if real is not None:
        (number,) = real.unpack(raw)
        return number if math.isfinite(number) else DecodeError(DecodeFault.NON_FINITE, raw)
    value = int.from_bytes(raw, "little", signed=data_type in _SIGNED)
    if data_type == DataType.BOOLEAN:
        return bool(value) if value <= 1 else DecodeError(DecodeFault.BAD_VALUE, raw)
    return value


# --- PDOs ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PdoEntry:
    """One mapped object: index, subindex, its length in the PDO in bits, and its data type."""

    index: int
    subindex: int
    bits: int
    data_type: int

    @property
    def mapping_value(self) -> int:
        """The u32 a mapping object (0x1600+, 0x1A00+) holds for this entry: index, subindex, bits."""
        return self.index << 16 | self.subindex << 8 | self.bits

    @classmethod
    def from_mapping_value(cls, value: int, data_type: int) -> PdoEntry:
        """The entry a mapping object's u32 describes, given the mapped object's type."""
        return cls(value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF, data_type)


# How each mapped field is read back: plain ints are the hot case, so they are tested first.
_UNSIGNED_FIELD, _SIGNED_FIELD, _BOOLEAN_FIELD, _REAL_FIELD = range(4)


class PdoLayout:
    """Packs and unpacks one PDO after its mapping: entries in order from bit 0, little-endian.

    Built once at start-up; `pack` and `unpack` are what runs each tick (a few µs for five entries).
    """

    __slots__ = ("_fields", "bits", "entries", "size")

    def __init__(self, entries: Sequence[PdoEntry]) -> None:
        offset = 0
        # (offset, mask, kind, lowest, highest, sign bit, data type) per entry
        fields: list[tuple[int, int, int, int, int, int, int]] = []
        for entry in entries:
            natural = TYPE_BITS.get(entry.data_type)
            if natural is None:
                raise ValueError(f"{entry}: type {entry.data_type:#x} cannot be mapped")
            bits = entry.bits
            if not 1 <= bits <= natural or (entry.data_type in _REAL and bits != natural):
                raise ValueError(f"{entry}: {bits} bits do not fit its type")
            if entry.data_type == DataType.BOOLEAN:
                kind, low, high = _BOOLEAN_FIELD, 0, 1
            elif entry.data_type in _REAL:
                kind, low, high = _REAL_FIELD, 0, 0
            else:
                kind = _SIGNED_FIELD if entry.data_type in _SIGNED else _UNSIGNED_FIELD
                low, high = _int_range(entry.data_type, bits)
            fields.append((offset, (1 << bits) - 1, kind, low, high, 1 << (bits - 1), entry.data_type))
            offset += bits
        if offset > MAX_PDO_BITS:
            raise ValueError(f"mapping needs {offset} bits, a PDO carries {MAX_PDO_BITS}")
        self.entries: tuple[PdoEntry, ...] = tuple(entries)
        self.bits = offset
        self.size = (offset + 7) // 8
        self._fields = tuple(fields)

    def pack(self, values: Sequence[int | float | bool]) -> bytes:
        """The PDO's payload for one value per entry; raises ValueError on a value that does not fit."""
        if len(values) != len(self._fields):
            raise ValueError(f"{len(values)} values for {len(self._fields)} mapped entries")
        word = 0
        for (offset, mask, kind, low, high, _, data_type), value in zip(self._fields, values, strict=True):
            if kind == _REAL_FIELD:
                word |= int.from_bytes(encode_value(data_type, value), "little") << offset
            elif isinstance(value, int) and low <= value <= high:
                word |= (value & mask) << offset
            else:
                raise ValueError(
                    f"{value!r} does not fit {DataType(data_type).name} in {mask.bit_length()} bits"
                )
        return word.to_bytes(self.size, "little")

    def unpack(self, data: bytes) -> tuple[int | float | bool, ...] | DecodeError:
        """One value per entry from a payload of exactly `size` bytes; never raises."""
        if not isinstance(data, _BYTES_TYPES):
            return DecodeError(DecodeFault.BAD_VALUE, b"")
        if len(data) != self.size:
            return DecodeError(DecodeFault.WRONG_LENGTH, bytes(data))
        word = int.from_bytes(data, "little")
        values: list[int | float | bool] = []
        for offset, mask, kind, _, _, sign, data_type in self._fields:
            number = word >> offset & mask
            if kind == _UNSIGNED_FIELD:
                values.append(number)
            elif kind == _SIGNED_FIELD:
                values.append(number - (sign << 1) if number & sign else number)
            elif kind == _BOOLEAN_FIELD:
                if number > 1:
                    return DecodeError(DecodeFault.BAD_VALUE, bytes(data))
                values.append(number == 1)
            else:
                real_struct = _REAL[data_type]  # type: ignore[index]
                (real,) = real_struct.unpack(number.to_bytes(real_struct.size, "little"))
                if not math.isfinite(real):
                    return DecodeError(DecodeFault.NON_FINITE, bytes(data))
                values.append(real)
        return tuple(values)


# --- counting --------------------------------------------------------------------------------------------


class FrameCounters(kernel.FrameCounters):
    """CANopen frames decoded and dropped, by DecodeFault."""

    __slots__ = ()
    FAULTS = DecodeFault
