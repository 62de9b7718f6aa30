"""The Foxglove live view (docs/live-view.md): `spinal view` in its own process against a real-time daemon
with two rigs (the finger at 200 Hz, the FES elbow at 25 Hz), and `spinal run --view`; a real WebSocket
client on loopback checks the advertised channels and schemas, and that the messages carry the values,
ticks and log times the daemon's own telemetry rows hold, and its safety transitions as events."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import COME_UP_S, ROOT, TOKEN, LiveDaemon, live_config, start_live, wait_until
from foxglove_ws import FoxgloveClient, Received

from spinal.tools.cli import main

CONFIG = ROOT / "configs" / "finger_fes.toml"
URL = re.compile(r"ws://[^\s;,()]+")
SIGNAL_TOPICS = [
    f"/{rig}/{g}" for rig in ("finger", "fes") for g in ("observed", "requested", "command", "loop")
]


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveDaemon]:
    tmp = tmp_path_factory.mktemp("liveview")
    live = start_live(live_config(tmp, "live-view", config_path=CONFIG), tmp)
    yield live
    live.stop()


class Child:
    """A spinal command in its own process, its output read on threads so it never blocks."""

    def __init__(self, *argv: str) -> None:
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            [sys.executable, "-m", "spinal", *argv],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=ROOT,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line)

    def url(self) -> str:
        def found() -> bool:
            assert self.process.poll() is None, "".join(self.lines)
            return any(URL.search(line) for line in self.lines)

        wait_until(found, "the live view's address")
        return next(m.group(0) for line in self.lines if (m := URL.search(line)))

    def stop(self) -> str:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        self.process.wait(timeout=COME_UP_S)
        self._reader.join(timeout=COME_UP_S)
        return "".join(self.lines)


@pytest.fixture
def view(both: LiveDaemon) -> Iterator[Child]:
    child = Child("view", both.address, "--config", str(CONFIG), "--listen", "127.0.0.1:0")
    yield child
    child.stop()


def ring_row(live: LiveDaemon, rig: str, tick: int) -> np.void | None:
    """The daemon's own telemetry row of a rig tick, while its ring still holds it (the last 8192 rows:
    41 s of the finger's)."""
    ring = next(r for r in live.daemon.rigs if r.name == rig).ring
    hit = np.flatnonzero(ring.buf["tick"][: min(ring.rows_committed, ring.capacity)] == tick)
    assert len(hit) <= 1
    return ring.buf[hit[0]] if len(hit) else None


def counts(messages: list[Received]) -> dict[str, int]:
    out: dict[str, int] = {}
    for m in messages:
        out[m.topic] = out.get(m.topic, 0) + 1
    return out


def test_channels_schemas_and_values(both: LiveDaemon, view: Child) -> None:
    with FoxgloveClient(view.url()) as client:
        messages = client.collect(lambda ms: all(counts(ms).get(t, 0) >= 5 for t in SIGNAL_TOPICS), COME_UP_S)
        channels = client.by_topic()
    expected = {
        f"/finger/{g}" for g in ("observed", "requested", "command", "loop", "safety", "task", "events")
    }
    expected |= {f"/fes/{g}" for g in ("observed", "requested", "command", "supervised", "loop", "safety")}
    expected |= {"/fes/task", "/fes/events"}
    assert set(channels) == expected
    observed = channels["/finger/observed"]
    assert (observed["encoding"], observed["schemaEncoding"], observed["schemaName"]) == (
        "json",
        "jsonschema",
        "spinal.finger.observed",
    )
    schema = json.loads(observed["schema"])
    assert set(schema["properties"]) == {"tick", "FDP", "FDS", "EI", "RI", "PI", "LUM"}
    assert schema["properties"]["FDP"]["properties"]["length_m"]["description"] == "FDP.length_m [m]"
    assert channels["/fes/events"]["schemaName"] == "foxglove.Log"
    assert json.loads(channels["/fes/supervised"]["schema"])["properties"]["elbow"]["properties"] == {
        "brake": {"type": ["number", "null"], "description": "elbow.brake [bool]"}
    }

    signals = {spec.name: spec.signals().as_meta() for spec in both.daemon.config.rigs}
    checked = 0
    for m in messages:
        rig, group = m.topic.strip("/").split("/")
        if group == "events":
            continue
        row = ring_row(both, rig, m.message["tick"])
        if row is None:
            continue  # overwritten on a slow machine: the messages since are checked
        assert m.log_time == int(row["t_ns"]), "log time is the tick's t_ns"
        if group in ("observed", "requested", "command", "supervised"):
            table = signals[rig][
                "observed" if group == "observed" else "supervised" if group == "supervised" else "actuated"
            ]
            for j, (name, _unit) in enumerate(table):
                value: Any = m.message
                for part in name.split("."):
                    value = value[part]
                expected_value = float(row[group][j])
                assert value == expected_value or (value is None and not np.isfinite(expected_value))
            checked += 1
        elif group == "loop":
            assert (m.message["lateness_ns"], m.message["exec_ns"]) == (
                int(row["lateness_ns"]),
                int(row["exec_ns"]),
            )
        elif group == "safety":
            assert m.message["state"] == int(row["state"]) and m.message["policy_seq"] == int(
                row["policy_seq"]
            )
    assert checked >= 30


def test_a_transition_during_the_view_is_an_event(both: LiveDaemon, view: Child) -> None:
    """Disarm and re-arm the FES rig while the client watches: both transitions arrive on /fes/events,
    stamped with the t_ns of their ticks, and /fes/safety shows the rig IDLE in between."""
    with FoxgloveClient(view.url()) as client:
        client.collect(lambda ms: counts(ms).get("/fes/observed", 0) >= 2, COME_UP_S)
        with both.client(token=TOKEN) as c:
            c.call("disarm", rig="fes")
        messages = client.collect(
            lambda ms: (
                any("disarmed by the control channel" in m.message.get("message", "") for m in ms)
                and any(m.topic == "/fes/safety" and m.message["state_name"] == "IDLE" for m in ms)
            ),
            COME_UP_S,
        )
    both.ensure_running()
    event = next(m for m in messages if "disarmed by the control channel" in m.message.get("message", ""))
    assert event.topic == "/fes/events" and event.message["name"] == "fes" and event.message["level"] == 2
    assert event.message["message"].endswith("→ IDLE: disarmed by the control channel")
    transition = next(
        t
        for t in next(r for r in both.daemon.rigs if r.name == "fes").supervisor.transitions
        if t.cause == "disarmed by the control channel"
    )
    row = ring_row(both, "fes", transition.tick)
    assert row is not None and event.log_time == int(row["t_ns"])
    stamp = event.message["timestamp"]
    assert stamp["sec"] * 10**9 + stamp["nsec"] == event.log_time


def test_without_a_config_signals_are_named_by_index(both: LiveDaemon) -> None:
    child = Child("view", both.address, "--listen", "127.0.0.1:0")
    try:
        with FoxgloveClient(child.url()) as client:
            messages = client.collect(lambda ms: counts(ms).get("/finger/command", 0) >= 3, COME_UP_S)
    finally:
        out = child.stop()
    assert "give --config CONFIG to name the signals" in out
    for m in messages:
        if m.topic == "/finger/command":
            row = ring_row(both, "finger", m.message["tick"])
            assert row is not None and [m.message[str(j)] for j in range(6)] == [
                float(v) for v in row["command"]
            ]
    assert "spinal view: served finger" in out


def test_run_with_view(tmp_path: Path) -> None:
    """`spinal run --view`: the view is its own process, serving while the daemon runs."""
    config = tmp_path / "one.toml"
    config.write_text(  # the finger's config, with a control channel on a free port
        f'[loop]\nbase_hz = 200.0\n[rigs.finger]\ninclude = "{ROOT / "configs" / "finger.toml"}"\n'
        f'[control]\nlisten = "127.0.0.1:0"\ntoken_file = "{tmp_path / "token"}"\n'
        f'[store]\ndir = "{tmp_path / "store"}"\n'
    )
    run = Child("run", str(config), "--duration", "0", "--view", "127.0.0.1:0", "--json")
    try:
        url = run.url()
        with FoxgloveClient(url) as client:
            client.collect(lambda ms: counts(ms).get("/finger/observed", 0) >= 3, COME_UP_S)
    finally:
        out = run.stop()
    summary = json.loads(next(line for line in out.splitlines() if line.startswith("{")))
    assert summary["view"] == url
    host, port = url.removeprefix("ws://").rsplit(":", 1)
    with pytest.raises(ConnectionRefusedError):  # the view's process ended with its run
        socket.create_connection((host, int(port)), timeout=5).close()


def test_refusals(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", "127.0.0.1:1", "--listen", "0.0.0.0:8765"]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err.startswith("spinal view: view address '0.0.0.0:8765' is not a loopback address")
        and "\n" not in err
    )
    assert main(["view", "--interval", "0.001"]) == 2
    assert "must be 0.01..10 s" in capsys.readouterr().err


def test_a_port_in_use_is_refused_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        assert main(["view", "127.0.0.1:1", "--listen", f"127.0.0.1:{port}", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"spinal view: cannot serve the live view on 127.0.0.1:{port}: the port is in use "
        "(another live view, or another program, listens there); give another HOST:PORT"
    )


def test_no_daemon_yet_is_waited_for(capsys: pytest.CaptureFixture[str]) -> None:
    """A view started before its daemon waits for it (here, for a second) instead of failing."""
    assert main(["view", "127.0.0.1:1", "--listen", "127.0.0.1:0", "--duration", "1"]) == 0
    assert "served no rig (no daemon answered)" in capsys.readouterr().out
