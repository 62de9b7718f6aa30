"""ScienceMode 4's hot path against the third-party `science_mode_4` host (mutants of sciencemode4.py the
rest of the suite let through): a pulse whose words hold an 81 is escaped (a random test hit it about
3 % of the time), and no code past ±150 mA reaches the wire."""

from __future__ import annotations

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
