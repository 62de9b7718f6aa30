"""The loop's own CANSimple packers against ODrive's documented layout (mutants of cansimple.py the rest
of the suite let through): the torque batch the finger's driver sends every tick refuses NaN, infinity
and float32 overflow, in any slot, and packs what the vectors say."""

from __future__ import annotations

import math

import pytest

from spinal.firmware_host.protocols import cansimple as cs

# Set_Input_Torque payloads from ODrive 0.6's layout (float32 LE, padded to DLC 8), as in the vectors.
ONE_AND_A_HALF = bytes.fromhex("00 00 c0 3f 00 00 00 00")
MINUS_QUARTER = bytes.fromhex("00 00 80 be 00 00 00 00")
NON_FINITE = [math.nan, -math.nan, math.inf, -math.inf]


def test_torque_batch_packs_back_to_back_payloads() -> None:
    assert cs.TorqueBatch(2).pack([1.5, -0.25]) == ONE_AND_A_HALF + MINUS_QUARTER
    assert cs.TorqueBatch(1).pack([-0.25]) == MINUS_QUARTER
    assert cs.encode_input_torque(3, 1.5) == (0x00E | 3 << 5, ONE_AND_A_HALF)


@pytest.mark.parametrize("bad", NON_FINITE)
@pytest.mark.parametrize("slot", [0, 2, 5])
def test_torque_batch_refuses_a_non_finite_torque_in_any_slot(bad: float, slot: int) -> None:
    torques = [0.01] * 6
    torques[slot] = bad
    with pytest.raises(ValueError, match="not finite"):
        cs.TorqueBatch(6).pack(torques)


@pytest.mark.parametrize("bad", NON_FINITE)
def test_single_torque_packers_refuse_non_finite(bad: float) -> None:
    with pytest.raises(ValueError, match="not finite"):
        cs.encode_input_torque(3, bad)


def test_torque_packers_refuse_float32_overflow() -> None:
    big = 3.5e38  # finite as a double, past float32's 3.4028e38
    with pytest.raises(ValueError, match="overflows float32"):
        cs.TorqueBatch(2).pack([0.0, big])
    with pytest.raises(ValueError, match="overflows float32"):
        cs.encode_input_torque(3, -big)
    with pytest.raises(ValueError, match="overflows float32"):
        cs.encode_input_torque(3, big)


# --- Get_Version, the encoder batch and the refusals' words ----------------------------------------

# Get_Version of firmware 0.6.4 on hardware 3.6: eight u8s in the DBC's order, on node 3's cmd 0.
VERSION = cs.Version(2, 3, 6, 56, 0, 6, 4, 0)
VERSION_FRAME = (0x060, bytes.fromhex("02 03 06 38 00 06 04 00"))


def test_get_version_known_answer_both_ways() -> None:
    assert cs.encode_version(3, VERSION) == VERSION_FRAME
    assert cs.decode_version(*VERSION_FRAME) == cs.Decoded(3, VERSION)
    assert cs.version_request_id(3) == 0x060
    assert cs.decode_version(0x000, VERSION_FRAME[1]) == cs.Decoded(0, VERSION), "node 0 has a version too"
    with pytest.raises(
        ValueError, match=r"^node 63 cmd 0 is the task board's frame on a spinal bus, not a version request$"
    ):
        cs.version_request_id(63)


@pytest.mark.parametrize(
    ("arb_id", "data", "fault", "raw"),
    [
        (0x060, bytes(7), cs.DecodeFault.WRONG_LENGTH, bytes(7)),
        (0x060, bytes(9), cs.DecodeFault.WRONG_LENGTH, bytes(9)),
        (0x060, "eight u8", cs.DecodeFault.WRONG_LENGTH, b""),
        (0x069, bytes(8), cs.DecodeFault.BAD_VALUE, b""),  # not cmd 0
        (0x800, bytes(8), cs.DecodeFault.BAD_VALUE, b""),
        (-1, bytes(8), cs.DecodeFault.BAD_VALUE, b""),
    ],
)
def test_get_version_refusals(arb_id: int, data: bytes, fault: cs.DecodeFault, raw: bytes) -> None:
    assert cs.decode_version(arb_id, data) == cs.DecodeError(fault, arb_id, raw)


def test_get_version_refuses_a_non_integer_id() -> None:
    assert cs.decode_version("0x60", bytes(8)) == cs.DecodeError(cs.DecodeFault.BAD_VALUE, -1, b"")  # type: ignore[arg-type]


def test_encoder_batch_known_answer_and_refusals() -> None:
    batch = cs.EncoderBatch(2)
    payload = bytes.fromhex("00 00 80 3f 00 00 20 c0 00 00 00 3f 00 00 00 00")
    assert batch.size == 16
    assert batch.pack([1.0, -2.5, 0.5, 0.0]) == payload
    assert batch.unpack(payload) == (1.0, -2.5, 0.5, 0.0)
    assert batch.unpack(payload[:-1]) is None
    assert batch.unpack(payload + b"\x00") is None
    for bad in ("00 00 c0 7f", "00 00 80 7f", "00 00 80 ff"):  # NaN, +inf, -inf in the last slot
        assert batch.unpack(payload[:12] + bytes.fromhex(bad)) is None


def test_enum_names_never_raise() -> None:
    assert cs.enum_name(cs.AxisState, 8) == "CLOSED_LOOP_CONTROL"
    assert cs.enum_name(cs.AxisState, 99) == "AxisState(99)"


def test_refusals_say_what_and_which_value() -> None:
    with pytest.raises(ValueError, match=r"^arbitration id 0x800 is not an 11-bit id$"):
        cs.split_id(0x800)
    with pytest.raises(ValueError, match=r"^cmd 0xe is not a Get_\* message ODrive answers$"):
        cs.encode_request(3, cs.Cmd.SET_INPUT_TORQUE)
    with pytest.raises(ValueError, match=r"^node_id 64 outside 0\.\.63$"):
        cs.encode_input_torque(64, 1.0)
    with pytest.raises(ValueError, match=r"^\(inf, 0\.0\) is not finite$"):
        cs.encode_encoder_estimates(1, math.inf, 0.0)
    with pytest.raises(ValueError, match=r"is not finite$"):
        cs.encode_encoder_estimates(1, 1e308, 1e308)  # finite values whose sum is not
    with pytest.raises(ValueError, match=r"^\(3\.5e\+38, 0\.0\) overflow float32$"):
        cs.encode_encoder_estimates(1, 3.5e38, 0.0)


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda: cs.encode(1, cs.Heartbeat(2**32, 0, 0, 0)), r"^4294967296 does not fit a u32$"),
        (lambda: cs.encode(1, cs.Reboot(256)), r"^256 outside 0\.\.255$"),
        (lambda: cs.encode(1, cs.SetLimits(math.nan, 1.0)), r"^nan is not finite$"),
        (lambda: cs.encode(1, cs.SetLimits(3.5e38, 1.0)), r"^\(3\.5e\+38, 1\.0\) overflow float32$"),
        (lambda: cs.arbitration_id(0, 32), r"^cmd 32 outside 0\.\.31$"),
        (lambda: cs.arbitration_id(64, 0), r"^node_id 64 outside 0\.\.63$"),
    ],
)
def test_encoder_refusals_say_what_and_which_value(call, words: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=words):
        call()


def test_a_non_message_is_a_type_error_naming_it() -> None:
    with pytest.raises(TypeError, match=r"^not a CANSimple message: 'x'$"):
        cs.encode(1, "x")  # type: ignore[arg-type]


def test_a_non_integer_id_is_reported_as_minus_one() -> None:
    assert cs.decode("0x21", bytes(8)) == cs.DecodeError(cs.DecodeFault.BAD_VALUE, -1, bytes(8))  # type: ignore[arg-type]


def test_the_fast_decoder_keeps_only_the_trajectory_bit_and_11_bit_ids() -> None:
    assert cs.decode_fast(0x021, bytes.fromhex("00 00 00 00 01 00 00 00")) == (1, 0x01, (0, 1, 0, 0))
    assert cs.decode_fast(0x021, bytes.fromhex("00 00 00 00 01 00 fe 00")) == (1, 0x01, (0, 1, 0, 0))
    # 0x80E would be node 64's Set_Input_Torque: no such node on a standard id.
    assert cs.decode_fast(0x80E, bytes(8)) is None
    assert cs.decode_fast(0xFEE, bytes(8)) is None


def test_decode_errors_carry_the_id_and_payload_they_refused() -> None:
    assert cs.decode(0x021, "not bytes") == cs.DecodeError(cs.DecodeFault.BAD_VALUE, 0x021, b"")  # type: ignore[arg-type]
    # The top standard id is standard: node 63's cmd 31, an unknown command, not a bad id.
    assert cs.decode(0x7FF, b"\x01") == cs.DecodeError(cs.DecodeFault.UNKNOWN_COMMAND, 0x7FF, b"\x01")
    assert cs.decode(0x800, b"\x01") == cs.DecodeError(cs.DecodeFault.BAD_VALUE, 0x800, b"\x01")
    # An RTR frame for a Set_* message asks for nothing ODrive answers.
    assert cs.decode(0x06E, b"", is_remote=True) == cs.DecodeError(cs.DecodeFault.BAD_VALUE, 0x06E, b"")
