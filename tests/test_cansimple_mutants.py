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
    assert cs.pack_input_torque(1.5) == ONE_AND_A_HALF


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
        cs.pack_input_torque(bad)
    with pytest.raises(ValueError, match="not finite"):
        cs.encode_input_torque(3, bad)


def test_torque_packers_refuse_float32_overflow() -> None:
    big = 3.5e38  # finite as a double, past float32's 3.4028e38
    with pytest.raises(ValueError, match="overflows float32"):
        cs.TorqueBatch(2).pack([0.0, big])
    with pytest.raises(ValueError, match="overflows float32"):
        cs.pack_input_torque(-big)
    with pytest.raises(ValueError, match="overflows float32"):
        cs.encode_input_torque(3, big)
