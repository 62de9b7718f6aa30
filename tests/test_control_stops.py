"""A stop is never refused, against a real-time daemon with the shipped server limits: 64 hostile
connections of every kind, token holders in every slot, a stream socket that turns stops away, a dead
control process, and a signal; each stop checked where it matters, on the bus (a passive node on the
daemon's in-process CAN bus sees the ODrive Estop frames), not only in the reply."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
from conftest import COME_UP_S, FINGER_CONFIG, ROOT, TOKEN, LiveDaemon, live_config, start_live, wait_until
from control_hostile import hostile_process

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.control.protocol import (
    Address,
    ControlClient,
    ProtocolError,
    RequestFailed,
    ServerRefused,
    send_stop_datagram,
)
from spinal.firmware_host.control.server import ServerLimits
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.transports.can_transport import open_bus

NODES = {1, 2, 3, 4, 5, 6}
FLOOR_MA = 250.0
KT = 0.0276
PERIOD_S = 0.005


def frame(message: dict[str, Any]) -> bytes:
    body = msgpack.packb(message, use_bin_type=True)
    return struct.pack(">I", len(body)) + body


class Wire:
    """A passive node on the daemon's bus: every frame, with the time it arrived (its own thread)."""

    def __init__(self, config: DaemonConfig) -> None:
        self.bus = open_bus(config.bus("can0").address)
        self.frames: list[tuple[float, Any]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wire", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.frames.append((time.monotonic(), msg))

    def of(self, cmd: int, since: float) -> list[tuple[float, int, Any]]:
        out = []
        for t, m in list(self.frames):
            if t >= since and not m.is_extended_id:
                node, c = cs.split_id(m.arbitration_id)
                if c == cmd:
                    out.append((t, node, m))
        return out

    def wait_for_estop(self, since: float, what: str) -> None:
        """Every axis sent an Estop after `since` (the stop reached the wire, not just the reply)."""
        wait_until(
            lambda: {n for _, n, _ in self.of(cs.Cmd.ESTOP, since)} == NODES, f"{what}: Estop on the wire"
        )

    def torques_ma(self, since: float) -> dict[int, list[float]]:
        out: dict[int, list[float]] = {}
        for _, node, m in self.of(cs.Cmd.SET_INPUT_TORQUE, since):
            result = cs.decode(m.arbitration_id, m.data)
            assert isinstance(result, cs.Decoded)
            out.setdefault(node, []).append(result.msg.input_torque / KT * 1000.0)
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=COME_UP_S)
        self.bus.shutdown()


@contextlib.contextmanager
def wire_of(live: LiveDaemon) -> Iterator[Wire]:
    w = Wire(live.daemon.config)
    try:
        yield w
    finally:
        w.close()


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveDaemon]:
    """A real-time finger daemon whose control process runs the shipped server limits."""
    tmp = tmp_path_factory.mktemp("guarded")
    live = start_live(live_config(tmp, "stops-guarded"), tmp, limits=ServerLimits())
    yield live
    live.stop()


def running(live: LiveDaemon) -> None:
    """RUNNING again after a stop, through the daemon's own handle (the channel is under attack), arming
    as often as a loaded machine needs (an arming that times out ends in SAFE)."""

    def armed() -> bool:
        state = live.state()
        if state == "ESTOP":
            live.daemon.disarm()
        elif state in ("SAFE", "IDLE"):
            live.daemon.arm()
        return live.state() == "RUNNING"

    wait_until(armed, "RUNNING again")


def stop_by(live: LiveDaemon, how: str, capsys: pytest.CaptureFixture[str]) -> str:
    """An e-stop sent as a client would: a stream connection over TCP or the Unix socket, the command
    line, or a datagram; the state the daemon answers."""
    if how in ("tcp", "unix"):
        address = live.address if how == "tcp" else f"unix:{live.unix}"
        with ControlClient(address, timeout=COME_UP_S) as c:
            return str(c.call("estop", cause=f"hostile test over {how}")["state"])
    if how == "cli":
        from spinal.tools.cli import main

        capsys.readouterr()
        assert main(["control", "estop", "hostile test from the command line", "--to", live.address]) == 0
        return str(json.loads(capsys.readouterr().out)["state"])
    reply = send_stop_datagram(Address.parse(live.address), {"op": "estop", "id": 1, "cause": "datagram"})
    assert reply["ok"], reply
    return str(reply["state"])


@pytest.mark.parametrize(
    "kinds",
    [
        {"subscriber": 16, "token_idle": 16, "half_frame": 8, "slow_reader": 8, "connect_hold": 16},
        {"subscriber": 64},
        {"token_idle": 32, "connect_hold": 32},
    ],
    ids=["every-kind", "64-subscribers", "32-token-holders-32-silent"],
)
def test_64_hostile_connections_never_keep_an_estop_off_the_wire(
    guarded: LiveDaemon, kinds: dict[str, int], capsys: pytest.CaptureFixture[str]
) -> None:
    running(guarded)
    with hostile_process(guarded.address, TOKEN, **kinds) as attack, wire_of(guarded) as wire:
        assert attack["held"] > 32, "the attack holds more connections than there are slots"
        for how in ("tcp", "unix", "cli", "datagram"):
            running(guarded)
            sent = time.monotonic()
            assert stop_by(guarded, how, capsys) == "ESTOP", how
            wire.wait_for_estop(sent, how)
        with ControlClient(f"unix:{guarded.unix}", timeout=COME_UP_S) as c:
            assert c.call("disarm")["state"] == "IDLE", "a disarm is a stop too"
    running(guarded)


def test_the_command_line_sends_a_stop_as_a_datagram_when_the_stream_turns_it_away(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from spinal.tools.cli import main

    limits = ServerLimits(max_connections=2, max_open_connections=2, stop_reserve=0)
    live = start_live(live_config(tmp_path, "stops-no-reserve"), tmp_path, limits=limits)
    try:
        with hostile_process(live.address, TOKEN, token_idle=2), wire_of(live) as wire:
            with ControlClient(live.address, timeout=COME_UP_S) as c, pytest.raises(ServerRefused):
                c.call("status")  # the stream does turn newcomers away: the case under test
            for to in (live.address, f"unix:{live.unix}"):
                running(live)
                sent = time.monotonic()
                capsys.readouterr()
                assert main(["control", "estop", "no slot left", "--to", to]) == 0
                out, err = capsys.readouterr()
                assert json.loads(out) == {"state": "ESTOP", "via": "datagram"}
                # why, as the client saw it: the refusal, or (a loaded machine) the hang-up before it
                assert "did not take the estop (" in err and "): sent it as a datagram to " in err
                wire.wait_for_estop(sent, f"datagram to {to}")
    finally:
        live.stop()


def test_wrong_tokens_are_answered_at_most_at_the_guess_rate(guarded: LiveDaemon) -> None:
    """Ten clients guessing as fast as they can get at most burst + rate × time answers; a stop is
    answered all along, and the right token still gets through."""
    limits = ServerLimits()
    started = time.monotonic()
    with hostile_process(guarded.address, TOKEN, guesser=10) as attack:
        time.sleep(2.0)
        with ControlClient(guarded.address, timeout=COME_UP_S) as c:
            assert c.call("disarm")["state"] == "IDLE", "a stop never waits for the guesses"
        time.sleep(1.0)
    elapsed = time.monotonic() - started
    counts = attack["result"]["counts"]
    bound = limits.token_check_burst + limits.token_checks_per_s * elapsed + 1
    assert "guess_accepted" not in counts
    assert 1 <= counts.get("guess_answered", 0) <= bound, f"{counts} in {elapsed:.1f} s"
    with ControlClient(guarded.address, token=TOKEN, timeout=COME_UP_S) as c:
        assert c.call("arm")["state"] in ("ARMING", "RUNNING"), "the right token, after the guesses"
    running(guarded)


def kill_the_control_process(tmp_path: Path) -> dict[str, Any]:
    """A live daemon RUNNING, its control process killed with SIGKILL; what the daemon did then."""
    live = start_live(live_config(tmp_path, f"stops-kill-{tmp_path.name}"), tmp_path)
    heard: list[tuple[float, int]] = []
    control_lost = live.daemon.control_lost

    def noted(cause: str) -> None:  # when the daemon heard of it, and at which tick
        heard.append((time.monotonic(), live.daemon._tick))
        control_lost(cause)

    live.daemon.control_lost = noted  # type: ignore[method-assign]
    try:
        with wire_of(live) as wire:
            live.ensure_running(
                lambda: any(max(v) > FLOOR_MA + 50 for v in wire.torques_ma(0.0).values()), "pulling"
            )
            pid = live.control.pid
            killed = time.monotonic()
            os.kill(pid, signal.SIGKILL)
            wait_until(lambda: bool(live.daemon.control_faults), "the daemon heard of it")
            wait_until(lambda: live.states() == ["SAFE"], "SAFE after the control process died")
            time.sleep(0.2)
            state_later = live.states()
            after = wire.torques_ma(heard[0][0])
            transitions = live.rig.supervisor.summary()
    finally:
        summary = live.stop()
    return {
        "pid": pid, "killed": killed, "heard": heard[0], "after": after,
        "state_later": state_later, "transitions": transitions, "summary": summary,
        "fault": live.daemon.control_faults[0],
    }  # fmt: skip


def test_killing_the_control_process_latches_safe_within_two_periods(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """kill -9 of the real control process: a fault applied at most two ticks after the daemon's link
    closed, every rig SAFE and staying so, only the torque floor on the wire from then on, a log line,
    and the run's summary says so. (A loaded machine can trip an emulated board's watchdog first; that
    SAFE latches as well, and the kill is tried again on a fresh daemon, up to three times, to see the
    transition carry this cause.)"""
    for attempt in range(3):
        with caplog.at_level(logging.ERROR):
            got = kill_the_control_process(tmp_path / f"attempt-{attempt}")
        cause = f"control process lost (pid {got['pid']}): no control channel"
        heard_at, heard_tick = got["heard"]
        assert got["fault"]["tick"] - heard_tick <= 2, (
            "applied within two periods of the daemon hearing of it"
        )
        assert got["state_later"] == ["SAFE"], "latched: nothing re-arms it"
        for node, currents in got["after"].items():
            first_floor = next(i for i, v in enumerate(currents) if abs(v - FLOOR_MA) < 1e-3)
            assert first_floor <= 2, (
                f"node {node}: {first_floor} frames above the floor after the link closed"
            )
            assert all(abs(v - FLOOR_MA) < 1e-3 for v in currents[first_floor:]), f"node {node}"
        assert any(
            r.levelno == logging.ERROR
            and f"control process (pid {got['pid']}) is gone (killed by signal 9)" in r.message
            for r in caplog.records
        )
        assert [f["cause"] for f in got["summary"]["control_lost"]] == [cause]
        assert [t["to"] for t in got["summary"]["rigs"]["finger"]["safety_transitions"]][-1] == "IDLE"
        last_safe = [t for t in got["transitions"] if t["to"] == "SAFE"][-1]
        print(f"kill -9 → the daemon heard of it {1e3 * (heard_at - got['killed']):.1f} ms later")
        if last_safe["cause"] == cause:
            assert last_safe["tick"] - heard_tick <= 2
            return
    # Three times a loaded machine tripped a board's watchdog first: SAFE was latched already, and the
    # control process's death was still a fault applied within two ticks (checked above each time).


def test_sigusr1_to_spinal_run_is_an_estop(tmp_path: Path) -> None:
    """The stop that needs no connection and no control process: a signal to the daemon's pid. The
    CAN log of the run shows every axis's Estop after it."""
    text = FINGER_CONFIG.read_text()
    text = text[: text.index("[store]")].replace("policies/", f"{ROOT / 'configs' / 'policies'}/")
    text += f'[store]\ndir = "store"\n[control]\nlisten = ""\nunix_socket = "s.sock"\ntoken = "{TOKEN}"\n'
    config = tmp_path / "finger.toml"
    config.write_text(text)
    log = tmp_path / "can.log"
    run = subprocess.Popen(
        [sys.executable, "-m", "spinal.tools.cli", "run", str(config), "--duration", "0",
         "--emulator", "thread", "--can-log", str(log), "--json"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:

        def state() -> str:
            try:
                with ControlClient(f"unix:{tmp_path / 's.sock'}", timeout=5.0) as c:
                    return str(c.call("status")["state"])
            except (OSError, ProtocolError, RequestFailed):
                return "unreachable"

        # Any state will do (an e-stop latches from each); a loaded machine may not let it arm.
        wait_until(lambda: state() in ("IDLE", "ARMING", "RUNNING", "SAFE"), "spinal run serving")
        run.send_signal(signal.SIGUSR1)
        wait_until(lambda: state() == "ESTOP", "ESTOP after SIGUSR1")
        run.send_signal(signal.SIGTERM)
        out, err = run.communicate(timeout=COME_UP_S)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    summary = json.loads(out.strip().splitlines()[-1])
    causes = [(t["to"], t["cause"]) for t in summary["rigs"]["finger"]["safety_transitions"]]
    assert ("ESTOP", "e-stop by signal SIGUSR1") in causes, err
    import can

    estops = {
        cs.split_id(m.arbitration_id)[0]
        for m in can.LogReader(str(log))
        if not m.is_rx and not m.is_extended_id and cs.split_id(m.arbitration_id)[1] == cs.Cmd.ESTOP
    }
    assert estops == NODES
