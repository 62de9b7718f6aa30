"""The emulated FES bench on its own and as its own process: pulses reach the configured muscle, the
board's brakes lock the elbow, the subject comes from the emulator's files, faults, reset; `spinal sim
serve` presents the stimulator's serial port and the exoskeleton's SLCAN adapter as ptys; and
`spinal run configs/fes.toml` in real time against it."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from typing import Any

import can
import pytest
import serial
from fes_lockstep_util import FES_CONFIG, ROOT, fes_config, with_section

from spinal.device_sim.faults import FaultError
from spinal.device_sim.lockstep import in_process_endpoints
from spinal.device_sim.rigs import bench_config, build_emulator
from spinal.device_sim.rigs.fes_elbow.plant import FesArmPlant
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex
from spinal.firmware_host.transports import protocol_inproc
from spinal.firmware_host.transports.can_transport import open_bus

MS = 1_000_000
NODE = ex.DEFAULT_NODE_ID


class Host:
    """The daemon's ends of an emulated bench's buses, driven by hand."""

    def __init__(self, config: Any) -> None:
        protocol_inproc.register()
        spec = config.rig()
        self.serial = serial.serial_for_url(config.bus(spec.stimulator["bus"]).address, timeout=0)
        self.can = open_bus(config.bus(spec.exoskeleton["bus"]).address)
        self.emu = build_emulator(spec, in_process_endpoints(config))
        self.framer = sm.Framer()
        self.t = 0
        self.number = 0

    def send(self, msg: sm.Message) -> None:
        self.serial.write(sm.encode(msg, self.number))
        self.number = (self.number + 1) % 64

    def frame(self, arb_id: int, data: bytes) -> None:
        self.can.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))

    def run_ms(self, ms: int, step_ms: int = 5) -> None:
        for _ in range(0, ms, step_ms):
            self.t += step_ms * MS
            self.emu.advance_to(self.t)

    def replies(self) -> list[sm.Message | sm.DecodeError]:
        return [sm.decode(p) for p in self.framer.feed(self.serial.read(self.serial.in_waiting))]

    def frames(self) -> list[Any]:
        out = []
        while (msg := self.can.recv(0)) is not None:
            out.append(msg)
        return out

    def start_board(self) -> None:
        self.run_ms(40)
        self.frame(*co.encode_nmt(co.NmtCommand.START, NODE))
        self.frame(*co.encode_heartbeat(ex.HOST_NODE_ID, co.NmtState.OPERATIONAL))
        self.run_ms(5)
        self.frame(co.cob_id(co.Function.RPDO1, NODE), ex.RPDO1.pack([False, True, True]))  # elbow free
        self.run_ms(5)

    def close(self) -> None:
        self.emu.close()
        self.serial.close()
        self.can.shutdown()


@pytest.fixture
def host() -> Any:
    h = Host(fes_config())
    yield h
    h.close()


def test_bench_config_builds_the_default_bench() -> None:
    cfg = bench_config("fes_elbow")
    spec = cfg.rig()
    assert spec.kind == "fes_elbow" and {b.kind for b in cfg.buses} == {"serial", "can"}
    h = Host(cfg)
    h.run_ms(100)
    kinds = {m.arbitration_id for m in h.frames()}
    assert co.Function.HEARTBEAT | NODE in kinds, "the board boots and beats on its own"
    h.close()


def test_a_pulse_reaches_the_muscle_of_its_channel_and_moves_the_arm(host: Host) -> None:
    host.start_board()
    rest = host.emu.plant.angle_deg()
    host.send(sm.LlInit())
    host.run_ms(5)
    for _ in range(12):  # 0.5 s of triceps pulses at the subject's current
        host.serial.write(sm.encode_biphasic_config(host.number, 1, 9.0, 400))
        host.frame(*co.encode_heartbeat(ex.HOST_NODE_ID, co.NmtState.OPERATIONAL))
        host.run_ms(40)
    assert host.emu.pulses == {"biceps": 0, "triceps": 12}
    assert host.emu.stimulator.counters.pulses == 12
    assert host.emu.plant.angle_deg() > rest + 5.0, "the triceps extends the elbow"
    acks = [r for r in host.replies() if isinstance(r, sm.LlChannelConfigAck)]
    assert len(acks) == 12 and all(a.result == sm.Result.SUCCESSFUL and a.channel == 1 for a in acks)
    host.serial.write(sm.encode_biphasic_config(host.number, 2, 9.0, 400))  # no electrodes on channel 2
    host.run_ms(40)
    assert host.emu.unwired_pulses == 1 and host.emu.pulses["triceps"] == 12


def test_an_engaged_brake_locks_the_elbow(host: Host) -> None:
    host.start_board()
    host.frame(co.cob_id(co.Function.RPDO1, NODE), ex.RPDO1.pack([True, True, True]))
    host.send(sm.LlInit())
    host.run_ms(10)
    locked = host.emu.plant.angle_deg()
    for _ in range(12):
        host.serial.write(sm.encode_biphasic_config(host.number, 1, 9.0, 400))
        host.frame(*co.encode_heartbeat(ex.HOST_NODE_ID, co.NmtState.OPERATIONAL))
        host.run_ms(40)
    assert host.emu.plant.brakes().elbow
    assert abs(host.emu.plant.angle_deg() - locked) < 0.5


def test_the_emulated_subject_comes_from_the_config_and_its_physics_from_the_plant_files() -> None:
    cfg = fes_config()
    for number in (1, 4):
        chosen = with_section(cfg, "emulator", subject=number)
        # Whatever the daemon's config says the subject tolerates, the arm is the plant's own subject.
        chosen = with_section(chosen, "subject", biceps_current_max_ma=1.0)
        h = Host(chosen)
        expected = FesArmPlant(number, seed=1)
        assert h.emu.plant.subject == expected.subject
        assert h.emu.plant.angle_deg() == expected.angle_deg()
        h.close()


def test_reset_puts_the_bench_back_bit_for_bit(host: Host) -> None:
    def trajectory() -> list[tuple[float, float]]:
        host.start_board()
        host.send(sm.LlInit())
        out = []
        for _ in range(10):
            host.serial.write(sm.encode_biphasic_config(host.number, 1, 9.0, 300))
            host.run_ms(40)
            out.append((host.emu.plant.angle_deg(), host.emu.plant.goniometer_deg()))
        return out

    first = trajectory()
    host.emu.reset()
    host.t = 0
    host.frames()
    host.replies()
    assert trajectory() == first


@pytest.mark.parametrize(
    ("request_", "message"),
    [
        ({"board": "arm", "fault": "silent"}, "unknown board"),
        ({"board": "stimulator", "fault": "melt"}, "unknown stimulator fault"),
        ({"board": "stimulator", "fault": "drop", "n": 0}, "n = 0"),
        ({"board": "exoskeleton", "fault": "melt"}, "unknown exoskeleton fault"),
        ({"board": "exoskeleton", "fault": "melt", "after_armed_s": 1.0}, "unknown exoskeleton fault"),
        ({"board": "stimulator", "fault": "no_ack", "after_armed_s": -1}, "after_armed_s"),
        ({"board": "stimulator", "fault": "refuse", "result": "successful"}, "other than success"),
        (
            {"board": "stimulator", "fault": "refuse", "result": 99, "after_armed_s": 1.0},
            "refuse result = 99",
        ),
        ({"board": "stimulator", "fault": "duplicate", "n": True}, "n = True"),
    ],
)
def test_bad_fault_requests_are_refused(host: Host, request_: dict[str, Any], message: str) -> None:
    with pytest.raises(FaultError, match=message):
        host.emu.fault(request_)


def test_stimulator_faults_by_request(host: Host) -> None:
    host.send(sm.GetDeviceId())
    host.run_ms(5)
    assert host.emu.fault({"board": "stimulator", "fault": "no_ack"}) == "stimulator"
    host.send(sm.GetDeviceId())
    host.run_ms(5)
    replies = host.replies()
    assert [type(r) for r in replies] == [sm.GetDeviceIdAck]
    host.emu.fault({"board": "stimulator", "fault": "clear"})
    host.emu.fault({"board": "stimulator", "fault": "garble", "n": 1})
    host.send(sm.GetDeviceId())
    host.run_ms(5)
    assert host.replies() == [] and host.framer.counters.bad_crc == 1
    host.emu.fault({"board": "stimulator", "fault": "duplicate", "n": 1})
    host.send(sm.GetDeviceId())
    host.send(sm.GetDeviceId())
    host.run_ms(5)
    assert [type(r) for r in host.replies()] == [sm.GetDeviceIdAck] * 3, "the first one twice"


def test_a_refused_pulse_reaches_no_muscle_and_a_reboot_leaves_the_low_level(host: Host) -> None:
    host.send(sm.LlInit())
    host.run_ms(5)
    host.replies()
    assert host.emu.fault(
        {"board": "stimulator", "fault": "refuse", "n": 2, "result": "pulse_low_current_error"}
    )
    for _ in range(3):
        host.send(sm.LlChannelConfig(0, 0, True, sm.biphasic_points(8.0, 300)))
    host.run_ms(5)
    results = [r.result for r in host.replies() if isinstance(r, sm.LlChannelConfigAck)]
    assert results == [sm.Result.PULSE_LOW_CURRENT_ERROR] * 2 + [sm.Result.SUCCESSFUL]
    assert host.emu.pulses["biceps"] == 1
    host.emu.fault({"board": "stimulator", "fault": "reboot"})
    host.send(sm.GetStimStatus())
    host.send(sm.LlChannelConfig(0, 0, True, sm.biphasic_points(8.0, 300)))
    host.run_ms(5)
    status, config = host.replies()
    assert isinstance(status, sm.GetStimStatusAck) and status.stim_status == sm.StimStatus.UNINITIALIZED
    assert isinstance(config, sm.LlChannelConfigAck) and config.result == sm.Result.NOT_INITIALIZED_ERROR
    assert host.emu.pulses["biceps"] == 1


def _serve(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "spinal", "sim", "serve", *args, "--pty", "--duration", "60"],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_sim_serve_presents_the_stimulator_and_the_adapter_as_ptys() -> None:
    proc = _serve("fes_elbow")
    try:
        assert proc.stdout is not None and proc.stdin is not None
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else ""
        info = json.loads(line)
        assert info["kinds"] == {"fes": "fes_elbow"}
        stim, exo = info["buses"]["stimulator"], info["buses"]["exoskeleton"]
        assert stim["kind"] == "serial" and stim["pty"].startswith("/dev/pts/")
        assert exo["kind"] == "can" and exo["address"] == f"slcan:{exo['pty']}"
        port = serial.Serial(stim["pty"], baudrate=sm.DEFAULT_BAUD, timeout=0.2)
        port.write(sm.encode(sm.GetDeviceId(), 5))
        framer = sm.Framer()
        packets: list[sm.Packet] = []
        deadline = time.monotonic() + 10
        while not packets and time.monotonic() < deadline:
            packets = framer.feed(port.read(64))
        assert [sm.decode(p) for p in packets] == [sm.GetDeviceIdAck(0, "EMUP240001")]
        assert packets[0].number == 5
        port.close()
        bus = open_bus(exo["address"])
        emcy: list[co.Emcy | co.DecodeError] = []
        beats = 0
        deadline = time.monotonic() + 10
        while not emcy and time.monotonic() < deadline:
            msg = bus.recv(0.2)
            if msg is None:
                continue
            if msg.arbitration_id == co.Function.HEARTBEAT | NODE:
                beats += 1
                if beats == 1:  # the adapter is open and forwarding: now ask the board for an EMCY
                    proc.stdin.write(
                        json.dumps({"board": "exoskeleton", "fault": "emcy", "code": 0x5000}) + "\n"
                    )
                    proc.stdin.flush()
            elif msg.arbitration_id == co.cob_id(co.Function.SYNC_EMCY, NODE):
                emcy.append(co.decode_emcy(bytes(msg.data)))
        bus.shutdown()
        assert beats >= 1, "the board's heartbeat reaches the host through the adapter"
        assert emcy and isinstance(emcy[0], co.Emcy) and emcy[0].code == 0x5000
    finally:
        proc.terminate()
        proc.wait(timeout=10)


TIMING_FAULTS = ("goniometer stale", "no acknowledgement", "consecutive deadline misses", "heartbeat lost")


def _run_real_time(tmp_path) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "spinal",
            "run",
            str(FES_CONFIG),
            "--duration",
            "2.5",
            "--json",
            "--no-control",
            "--store",
            str(tmp_path / "store"),
            "--telemetry",
            str(tmp_path / "rt.tlm"),
            "--plot",
            str(tmp_path / "rt.png"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode in (0, 3), out.stderr  # 3: a rig went SAFE (judged by the caller)
    return dict(json.loads(out.stdout))


def test_spinal_run_in_real_time_against_the_emulator_process(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The default: `spinal sim serve --config CONFIG --pty` in its own process, the daemon on its ptys.
    This shared machine stalls now and then, which the limiter rightly answers with SAFE (a stale
    angle, a late acknowledgement); such a run is retried, any other fault fails at once."""
    for _ in range(3):
        summary = _run_real_time(tmp_path)
        r = summary["rigs"]["fes"]
        causes = [t["cause"] for t in r["safety_transitions"] if t["to"] == "SAFE"]
        if not any(f in c for c in causes for f in TIMING_FAULTS):
            break
    else:
        raise AssertionError(f"three runs in a row hit a timing fault: {causes}")
    assert all("repetition timeout" in c for c in causes), causes  # not settling is no failure here
    assert summary["mode"] == "realtime"
    assert [t["to"] for t in r["safety_transitions"]][:2] == ["ARMING", "RUNNING"]
    assert summary["frames"]["ports"]["stimulator"]["tx_bytes"] > 500
    assert r["frames"]["stimulator"]["pulses"]["triceps"] > 10 and r["frames"]["exoskeleton"]["tpdos"] > 40
    assert r["task"]["repetitions"] == 1 and r["task"]["final_error_deg"] is not None
    assert (tmp_path / "rt.png").stat().st_size > 10_000
