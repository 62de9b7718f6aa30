"""The fourth rig from its own distribution: spinal finds it by its entry point, loads its config, runs it
in lockstep bit for bit the same twice, keeps a policy's torque under the cap on the wire (read back from
the CAN log), latches SAFE outside its angle window and on a stale encoder, and runs in real time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest
from spinal_pendulum.tools import steps_policy

from spinal.device_sim.lockstep import Lockstep, fresh_channels
from spinal.firmware_host import rigs
from spinal.firmware_host.config import load_config
from spinal.firmware_host.daemon import RunOptions
from spinal.firmware_host.protocols import cansimple as cs

HERE = Path(__file__).resolve().parents[1]
ROOT = HERE.parents[1]
CONFIG = HERE / "pendulum.toml"
SOURCES = {".py", ".toml", ".dbc", ".eds", ".xml", ".md"}
SPINAL_FOLDERS = ("spinal", "rt", "policies", "firmware_host", "device_sim", "tools", "configs")


def spinal(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "spinal", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def config_with(tmp_path: Path, policy: bytes | None = None, **safety: float) -> Path:
    """The shipped config in tmp_path, with its own bus, a policy file and changed [safety] keys."""
    text = CONFIG.read_text().replace("inproc:pendulum0", f"inproc:pendulum-{tmp_path.name}")
    for key, value in safety.items():
        start = text.index(f"\n{key} = ") + 1
        end = text.index("\n", start)
        text = text[:start] + f"{key} = {value}" + text[end:]
    (tmp_path / "pendulum_steps.spol").write_bytes(policy or (HERE / "pendulum_steps.spol").read_bytes())
    path = tmp_path / "pendulum.toml"
    path.write_text(text)
    return path


def torques_on_the_wire(log: Path, node: int = 1) -> list[tuple[float, float]]:
    """(time, Nm) of every Set_Input_Torque the daemon sent to the joint's node, from the CAN log."""
    torque_id = cs.arbitration_id(node, cs.Cmd.SET_INPUT_TORQUE)
    out = []
    for msg in can.LogReader(str(log)):
        if msg.arbitration_id == torque_id and not msg.is_remote_frame:
            decoded = cs.decode(msg.arbitration_id, bytes(msg.data))
            assert isinstance(decoded, cs.Decoded), decoded
            out.append((msg.timestamp, decoded.msg.input_torque))  # type: ignore[union-attr]
    return out


def test_found_by_its_entry_point_from_its_own_distribution() -> None:
    p = rigs.plugin("pendulum")
    assert rigs.distribution("pendulum") == "spinal-pendulum"
    assert p.emulator is not None and p.doctor is not None and p.status_panel is not None
    assert "pendulum-steps" in p.default_policies
    check = spinal("config", "check", str(CONFIG))
    assert check.returncode == 0 and "rig pendulum (pendulum, 100 Hz) on can0" in check.stdout, check.stderr


def test_no_file_of_spinal_names_it() -> None:
    named = []
    for folder in SPINAL_FOLDERS:
        for path in (ROOT / folder).rglob("*"):
            text = path.read_text(errors="replace") if path.suffix in SOURCES and path.is_file() else ""
            if "pendulum" in text.lower():
                named.append(str(path.relative_to(ROOT)))
    assert named == []


def test_lockstep_telemetry_is_the_same_twice_and_moves_with_the_seed(tmp_path: Path) -> None:
    runs = [
        spinal("run", str(CONFIG), "--lockstep", "--duration", "2", "--json", *seed)
        for seed in ([], [], ["--seed", "7"])
    ]
    summaries = [json.loads(r.stdout)["rigs"]["pendulum"] for r in runs]
    assert all(r.returncode == 0 for r in runs), [r.stderr for r in runs]
    shas = [s["telemetry_sha256"] for s in summaries]
    assert shas[0] == shas[1] != shas[2]
    assert summaries[0]["task"]["peak_swing_deg"] > 20.0, "the torque steps swing the pendulum"


def test_a_policy_past_the_torque_cap_never_reaches_the_wire_beyond_it(tmp_path: Path) -> None:
    path = config_with(tmp_path, steps_policy(torque_nm=5.0), torque_cap_nm=0.2, slew_nm_per_tick=0.5)
    log = tmp_path / "wire.log"
    out = spinal("run", str(path), "--lockstep", "--duration", "3", "--can-log", str(log), "--json")
    assert out.returncode == 0, out.stderr
    torques = [t for _, t in torques_on_the_wire(log)]
    assert len(torques) > 250
    assert max(torques) == pytest.approx(0.2, abs=1e-6) and min(torques) == pytest.approx(-0.2, abs=1e-6)
    assert max(abs(t) for t in torques) <= 0.2 + 1e-6, "float32 on the wire: the cap, never above it"


def test_leaving_the_angle_window_latches_safe_and_zero_torque(tmp_path: Path) -> None:
    path = config_with(tmp_path, angle_max_rad=0.3)
    log = tmp_path / "wire.log"
    out = spinal("run", str(path), "--lockstep", "--duration", "2", "--can-log", str(log), "--json")
    assert out.returncode == 3, out.stderr  # a rig latched SAFE
    summary = json.loads(out.stdout)["rigs"]["pendulum"]
    (safe,) = [t for t in summary["safety_transitions"] if t["to"] == "SAFE"]
    assert "joint angle" in safe["cause"] and "outside [-1.5, 0.3] rad" in safe["cause"]
    wire = torques_on_the_wire(log)  # lockstep: stamped in simulated seconds, as the transitions are
    assert any(nm != 0.0 for t, nm in wire if t < safe["t_s"]), "it was pushing before"
    assert [nm for t, nm in wire if t > safe["t_s"]] == [0.0] * sum(t > safe["t_s"] for t, _ in wire)


def test_a_stale_encoder_latches_safe(tmp_path: Path) -> None:
    config = fresh_channels(load_config(config_with(tmp_path)), "pendulum-stale")
    harness = Lockstep(config, RunOptions(duration_s=2.0, lockstep=True))
    bench = harness.emulators["pendulum"]

    def drop_encoder(t_ns: int) -> None:
        if t_ns >= 1_000_000_000 and not bench.board.faults.drop_tx:  # type: ignore[attr-defined]
            bench.fault({"board": "joint", "fault": "drop", "cmd": "encoder"})

    harness.clock.add_listener(drop_encoder)
    summary = harness.run()["rigs"]["pendulum"]
    (safe,) = [t for t in summary["safety_transitions"] if t["to"] == "SAFE"]
    assert safe["cause"] == "joint encoder stale: 30.0 ms old > 25.0 ms"
    assert 1.0 < safe["t_s"] < 1.1


def test_runs_in_real_time_against_its_emulator_process(tmp_path: Path) -> None:
    """Only what load cannot break: it arms, both directions carry frames, no torque above the cap. A
    stalled machine may keep it from arming in time (exit 4) or latch SAFE (3): tried up to three times."""
    path = config_with(tmp_path)
    for attempt in range(3):
        log = tmp_path / f"rt{attempt}.log"
        out = spinal("run", str(path), "--duration", "1.5", "--can-log", str(log), "--json")
        assert out.returncode in (0, 3, 4), out.stderr
        summary = json.loads(out.stdout)
        rig = summary["rigs"]["pendulum"]
        if any(t["to"] == "RUNNING" for t in rig["safety_transitions"]):
            break
    else:
        pytest.fail(f"never armed in three real-time runs: {rig['safety_transitions']}")
    port = summary["frames"]["ports"]["can0"]
    assert port["rx_frames"] > 20 and port["tx_frames"] > 20 and not port.get("lost")
    assert summary["emulator"]["died"] is None
    assert max(abs(nm) for _, nm in torques_on_the_wire(log)) <= 0.5 + 1e-6
