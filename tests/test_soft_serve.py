"""The emulated soft arm bench in real time, as its own process: `spinal sim serve soft --pty` names its
pty in one JSON line, ROBOTIS' SDK pings the devices on it, and fault requests on stdin act on the bus.
`spinal run configs/soft.toml` in real time drives it end to end (slow)."""

from __future__ import annotations

import itertools
import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import dynamixel_sdk as sdk
import pytest
from soft_lockstep_util import ROOT, SOFT_CONFIG

PH = sdk.PacketHandler(2.0)


@pytest.fixture
def served() -> Iterator[tuple[subprocess.Popen[str], dict]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "spinal", "sim", "serve", "soft", "--pty"],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 120)
        assert ready, "no announcement within 120 s"
        yield proc, json.loads(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for f in (proc.stdin, proc.stdout, proc.stderr):
            f.close()


def ping(port: sdk.PortHandler, dxl_id: int, tries: int = 8, within_s: float = 10.0) -> tuple[int, int, int]:
    """(model number, result, error byte) of a Ping, tried at least `tries` times and for up to
    `within_s` as a host would on a loaded machine (the SDK waits about 16 ms for a reply; a busy
    machine can keep the emulator from answering for longer than eight of those)."""
    end = time.monotonic() + within_s
    for attempt in itertools.count(1):
        model, result, error = PH.ping(port, dxl_id)
        if result == sdk.COMM_SUCCESS or (attempt >= tries and time.monotonic() > end):
            break
    return model, result, error


def request(proc: subprocess.Popen[str], req: dict) -> None:
    proc.stdin.write(json.dumps(req) + "\n")
    proc.stdin.flush()
    time.sleep(0.3)  # the bench applies requests on its next tick


def test_serve_soft_names_its_pty_and_takes_faults(served: tuple[subprocess.Popen[str], dict]) -> None:
    proc, where = served
    assert where["kinds"] == {"soft_arm": "soft_arm"}
    bus = where["buses"]["rs485"]
    assert bus["kind"] == "serial" and bus["pty"] == where["pty"] and Path(bus["pty"]).exists()
    port = sdk.PortHandler(bus["pty"])
    assert port.openPort() and port.setBaudRate(1_000_000)
    try:
        assert ping(port, 20) == (0xF102, sdk.COMM_SUCCESS, 0)
        assert ping(port, 1) == (1020, sdk.COMM_SUCCESS, 0)
        request(proc, {"device": "tracker", "fault": "silent"})
        assert ping(port, 20, tries=3, within_s=0)[1] == sdk.COMM_RX_TIMEOUT
        assert ping(port, 11) == (0xF101, sdk.COMM_SUCCESS, 0)
        request(proc, {"device": "P1", "fault": "hardware_error", "bits": 0x40})
        assert ping(port, 11) == (0xF101, sdk.COMM_SUCCESS, 0x80), "the alert bit is set"
        request(proc, {"request": "reset"})
        assert ping(port, 20) == (0xF102, sdk.COMM_SUCCESS, 0)
    finally:
        port.closePort()
    assert proc.poll() is None, "the bench serves until killed"


@pytest.mark.slow
def test_spinal_run_soft_in_real_time(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "spinal", "run", str(SOFT_CONFIG), "--duration", "4", "--json", "--no-control",
         "--store", str(tmp_path / "store"), "--telemetry", str(tmp_path / "t.tlm"),
         "--plot", str(tmp_path / "t.png")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode in (0, 3), out.stderr
    summary = json.loads(out.stdout)
    r = summary["rigs"]["soft_arm"]
    assert [t["to"] for t in r["safety_transitions"]][:2] == ["ARMING", "RUNNING"]
    assert summary["mode"] == "realtime" and r["frames"]["decoded"] > 1000
    assert (tmp_path / "t.png").exists()
