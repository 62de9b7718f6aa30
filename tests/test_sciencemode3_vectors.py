"""What docs/fes-stimulator.md says about the RehaMove3 (ScienceMode 3), pinned to Hasomed's own bytes.

`tests/vectors/sciencemode3/captured.txt` holds bytes captured once from programs linked against
Hasomed's ScienceMode 3 library (smpt_rm3 V3.2.4, the RehaMove3's, from
github.com/ScienceMode/ScienceMode3) and the ScienceMode 4 library's sources: each request written to a
pty by the libraries' `smpt_send_*` calls, each acknowledgement built by their `smpt_build_*` calls as
the device side does (the programs link Hasomed's code, so they are not kept here). Every request spinal
sends is byte for byte the ScienceMode 3 library's; the RehaMove3's Ll_Channel_Config_Ack is a byte
shorter than the P24's, and ScienceMode 3 has no Get_Extended_Version: so spinal does not drive a
RehaMove3 today.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from spinal.firmware_host.config import load_config
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rigs.fes_elbow.state import ElbowState
from spinal.firmware_host.rigs.fes_elbow.stim_driver import StimulatorDriver

ROOT = Path(__file__).resolve().parents[1]
CAPTURED = ROOT / "tests" / "vectors" / "sciencemode3" / "captured.txt"
PULSE = (sm.Point(200, 20.5), sm.Point(100, 0.0), sm.Point(200, -20.5))


def captured() -> dict[str, dict[str, bytes]]:
    """section heading -> label -> bytes, from captured.txt."""
    out: dict[str, dict[str, bytes]] = {}
    section: dict[str, bytes] = {}
    for line in CAPTURED.read_text().splitlines():
        if line.startswith("## "):
            section = out.setdefault(line[3:], {})
            continue
        m = re.fullmatch(r"(.+?): ((?:[0-9A-F]{2} ?)+)", line)
        if m:
            section[m[1]] = bytes.fromhex(m[2])
    return out


VECTORS = captured()
SM3_REQUESTS = VECTORS["ScienceMode 3 library (RehaMove3), requests as written to the port"]
SM3_ACKS = VECTORS[
    "ScienceMode 3 library (RehaMove3), acknowledgements as its device-side builders build them"
]
SM4 = VECTORS["ScienceMode 4 library (P24), the same requests and acknowledgements"]


@pytest.mark.parametrize(
    ("label", "ours"),
    [
        ("Get_Device_Id n0", sm.encode(sm.GetDeviceId(), 0)),
        ("Get_Stim_Status n2", sm.encode(sm.GetStimStatus(), 2)),
        ("Ll_Init hv=default n3", sm.encode(sm.LlInit(), 3)),
        ("Ll_Init hv=150V n4", sm.encode(sm.LlInit(high_voltage=sm.HighVoltage.V150), 4)),
        ("Ll_Channel_Config blue +20.5/100/-20.5 mA 200us n5", sm.encode_biphasic_config(5, 1, 20.5, 200)),
        ("Ll_Channel_Config white n6", sm.encode(sm.LlChannelConfig(3, 0, True, PULSE), 6)),
        ("Ll_Channel_Config white, no execute n7", sm.encode(sm.LlChannelConfig(3, 0, False), 7)),
        ("Ll_Stop n8", sm.encode(sm.LlStop(), 8)),
        ("Reset n9", sm.encode(sm.Reset(), 9)),
    ],
)
def test_every_request_spinal_sends_is_the_rehamove3_librarys(label: str, ours: bytes) -> None:
    assert ours == SM3_REQUESTS[label]


def test_the_p24_library_writes_the_same_requests_and_its_acks_are_ours() -> None:
    for label, theirs in SM4.items():
        common = SM3_REQUESTS.get(label) or SM3_REQUESTS.get(
            label.replace("blue", "blue +20.5/100/-20.5 mA 200us")
        )
        if common is not None:
            assert theirs == common, label
    assert SM4["Get_Extended_Version n1"] == sm.encode(sm.GetExtendedVersion(), 1)
    assert SM4["Ll_Channel_Config_Ack n5 ok"] == sm.encode_channel_config_ack(5, 0, 0)
    assert SM4["Ll_Init_Ack n3 ok"] == sm.encode(sm.LlInitAck(0), 3)


def decoded(wire: bytes) -> sm.Message | sm.DecodeError:
    framer = sm.Framer()
    (packet,) = framer.feed(wire)
    return sm.decode(packet)


def test_the_rehamove3_acks_spinal_reads_alike() -> None:
    assert decoded(SM3_ACKS["Get_Device_Id_Ack n0"]) == sm.GetDeviceIdAck(0, "ABCDEFGHIJ")
    assert decoded(SM3_ACKS["Get_Stim_Status_Ack n2 ll_initialized"]) == sm.GetStimStatusAck(0, 1, 0)
    # ScienceMode 3 appends a 50-byte demux id ("not yet implemented"): the result byte is what counts.
    assert len(SM3_ACKS["Ll_Init_Ack n3 ok"]) == 13 + 50
    assert decoded(SM3_ACKS["Ll_Init_Ack n3 ok"]) == sm.LlInitAck(0)
    assert decoded(SM3_ACKS["Ll_Stop_Ack n8 (generic ack)"]) == sm.LlStopAck(0)
    assert decoded(SM3_ACKS["Unknown_Cmd n1 (generic ack)"]) == sm.UnknownCommand(0)


def test_the_rehamove3_pulse_ack_is_a_byte_short_for_spinal() -> None:
    """ScienceMode 3: result and electrode-error channel; ScienceMode 4 adds connector and measurement."""
    ok = SM3_ACKS["Ll_Channel_Config_Ack n5 ok"]
    assert len(ok) == len(SM4["Ll_Channel_Config_Ack n5 ok"]) - 1
    result = decoded(ok)
    assert isinstance(result, sm.DecodeError) and result.reason == sm.DecodeFault.WRONG_LENGTH
    assert result.data == bytes((0, 0))
    assert decoded(SM3_ACKS["Ll_Channel_Config_Ack n5 electrode error on blue"]).data == bytes((10, 1))  # type: ignore[union-attr]


class Port:
    """The stimulator's serial port, with what the device answers queued by hand."""

    def __init__(self) -> None:
        self.rx = b""
        self.sent: list[bytes] = []

    def write(self, data: bytes) -> bool:
        self.sent.append(bytes(data))
        return True

    def read(self) -> bytes:
        data, self.rx = self.rx, b""
        return data


def driver() -> tuple[StimulatorDriver, ElbowState, Port]:
    spec = load_config(ROOT / "configs" / "fes.toml").rig()
    state = ElbowState(spec.signals())  # type: ignore[attr-defined]
    port = Port()
    return StimulatorDriver(spec, state, port), state, port  # type: ignore[arg-type]


TICK_NS = 40_000_000


def test_spinal_against_a_rehamove3_stops_at_get_extended_version() -> None:
    """The start-up's second request is ScienceMode 4's; a RehaMove3 answers an unknown command with
    Unknown_Cmd (67), which the driver takes for a fault: the rig never arms."""
    drv, state, port = driver()
    drv.start(0)
    assert port.sent[-1] == SM3_REQUESTS["Get_Device_Id n0"]
    port.rx = SM3_ACKS["Get_Device_Id_Ack n0"]
    drv.read(TICK_NS)
    drv.write(np.zeros(4), TICK_NS)
    assert port.sent[-1] == sm.encode(sm.GetExtendedVersion(), 1)  # not a ScienceMode 3 command
    port.rx = SM3_ACKS["Unknown_Cmd n1 (generic ack)"]
    drv.read(2 * TICK_NS)
    assert state.stim_fault == "stimulator answered Get_Extended_Version with Unknown_Command: SUCCESSFUL"
    assert not state.stim_ready


def test_spinal_against_a_rehamove3_takes_every_pulse_for_unacknowledged() -> None:
    """Past the start-up (Get_Extended_Version answered as a P24 would), the first pulse's
    acknowledgement from a RehaMove3 is a decode error, and the pulse goes unacknowledged: SAFE."""
    drv, state, port = driver()
    drv.start(0)
    answers = [
        SM3_ACKS["Get_Device_Id_Ack n0"],
        sm.encode(sm.GetExtendedVersionAck(0, (1, 0, 0), (4, 0, 0)), 1),
        SM3_ACKS["Get_Stim_Status_Ack n2 ll_initialized"],
    ]
    for tick, answer in enumerate(answers, start=1):
        port.rx = answer
        drv.read(tick * TICK_NS)
        drv.write(np.zeros(4), tick * TICK_NS)
    port.rx = SM3_ACKS["Ll_Init_Ack n3 ok"]
    drv.read(4 * TICK_NS)
    assert state.stim_ready and state.stim_fault is None
    drv.write(np.array([20.5, 200.0, 0.0, 0.0]), 4 * TICK_NS)  # the first tick it may pulse
    assert port.sent[-1] == sm.encode_biphasic_config(4, 0, 20.5, 200)  # biceps: channel 0
    port.rx = SM3_ACKS["Ll_Channel_Config_Ack n4 ok"]
    drv.read(5 * TICK_NS)
    assert drv.decoded.errors[sm.DecodeFault.WRONG_LENGTH] == 1
    assert state.ack_late == "no acknowledgement of biceps pulse (packet 4) within 40 ms"
