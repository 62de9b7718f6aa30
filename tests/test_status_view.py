"""`spinal status`: the renderer on full, sparse and malformed replies, and the CLI against the real
daemon (a real-time FingerDaemon and its control process), through a restart."""

from __future__ import annotations

import argparse
import copy
import io
import json
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from conftest import LiveDaemon, live_config, start_live
from rich.console import Console, RenderableType
from rich.live import Live

from spinal.tools import status_view
from spinal.tools.status_view import add_status_parser, render

FULL_STATUS: dict[str, Any] = {
    "state": "RUNNING",
    "mode": "realtime",
    "tick": 123_456,
    "uptime_s": 3725.4,
    "loop": {
        "ticks": 123_456,
        "missed_deadlines": 2,
        "lateness_us": {"p50": 12.1, "p99": 40.2, "p999": 80.0, "max": 150.3},
        "exec_us": {"p50": 90.0, "p99": 120.0, "p999": 200.0, "max": 310.0},
    },
    "active": {
        "name": "playback-demo",
        "version": "1.0.0",
        "kind": "playback",
        "sha256": "ab" * 32,
        "since_tick": 100,
    },
    "shadow": {
        "name": "impedance-v2",
        "version": "2.1.0",
        "sha256": "cd" * 32,
        "ticks_compared": 5000,
        "mean_abs_diff": 3.25,
        "max_abs_diff": 41.5,
        "per_action_max_abs_diff": {"FDP": 41.5, "FDS": 12.5, "EI": 3.0},
    },
    "previous": "ef" * 32,
    "transitions": [
        {"t_s": float(i), "from": "RUNNING", "to": "RUNNING", "cause": f"cause {i}"} for i in range(6)
    ]
    + [{"t_s": 9.5, "from": "RUNNING", "to": "SAFE", "cause": "FDP encoder stale for 12 ms"}],
    "task": {"switch_travel_cm": 1.234},
    "rigs": {"finger": {"kind": "finger"}},  # the finger's plug-in draws its task line
}


def text_of(renderable: RenderableType) -> str:
    """Plain text as a 120-column terminal would show it, without touching the captured stdout."""
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(renderable)
    return console.export_text()


def _run_cli(*argv: str) -> int:
    """Parse as `spinal status ...` would and run it, so the parser is under test too."""
    parser = argparse.ArgumentParser(prog="spinal")
    add_status_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["status", *argv])
    return int(args.func(args))


def test_full_status_shows_every_section() -> None:
    text = text_of(render(FULL_STATUS))
    for expected in (
        "RUNNING",
        "realtime",
        "1:02:05",
        "2 missed deadlines",
        "150.3",
        "playback-demo",
        "abababababab",
        "since tick 100",
        "impedance-v2",
        "5000 ticks compared",
        "mean 3.2, max 41.5",
        "max |Δ|",
        "12.5",
        "efefefefefef",
        "FDP encoder stale for 12 ms",
        "1.23 cm",
    ):
        assert expected in text, expected


def test_per_action_columns_drop_the_shared_signal_name() -> None:
    status = copy.deepcopy(FULL_STATUS)
    status["shadow"]["per_action_max_abs_diff"] = {"FDP.current_mA": 101.2, "FDS.current_mA": 170.2}
    text = text_of(render(status))
    assert "max |Δ| current_mA" in text and "FDS" in text and "FDS.current_mA" not in text
    assert "mean 3.2 mA, max 41.5 mA" in text, "the unit the action names share"


def test_only_the_last_transitions_are_shown() -> None:
    text = text_of(render(FULL_STATUS))
    assert "cause 1" not in text and "cause 2" in text and "cause 5" in text


@pytest.mark.parametrize(
    "status",
    [
        {},
        {"state": "SAFE", "active": {"name": "playback-demo"}},
        {
            "state": "SAFE",
            "active": {"name": "playback-demo"},
            "shadow": None,
            "previous": None,
            "loop": None,
        },
        {
            "state": "SAFE",
            "active": {"name": "playback-demo", "sha256": None, "since_tick": "soon"},
            "loop": {"ticks": 5, "lateness_us": {"p50": None}, "exec_us": 3},
            "shadow": {"per_action_max_abs_diff": {"FDP": None, "FDS": "?"}},
            "transitions": [None, "garbage", {"to": 7}],
            "task": None,
        },
    ],
    ids=["empty", "minimal", "nulls", "wrong-types"],
)
def test_sparse_or_malformed_status_still_renders(status: dict[str, Any]) -> None:
    text = text_of(render(status))
    assert "task —" in text, "no rig kind named: the task fields as they come, no rig's panel"
    if status:
        assert "SAFE" in text and "playback-demo" in text


def test_once_json_prints_the_daemons_status(live: LiveDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run_cli("--to", live.address, "--once", "--json") == 0
    status = json.loads(capsys.readouterr().out)
    assert status["active"]["sha256"] == live.rig.active.loaded.sha256
    assert status["mode"] == "realtime" and status["state"] in status_view.STATE_COLOURS
    assert status["loop"]["ticks"] > 0 and "p99" in status["loop"]["lateness_us"]
    assert {"shadow", "previous", "transitions", "task", "uptime_s", "tick"} <= set(status)


def test_once_renders_the_daemons_status(live: LiveDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run_cli("--to", f"unix:{live.unix}", "--once") == 0
    out = capsys.readouterr().out
    name = live.rig.active.loaded.bundle.manifest.name
    assert name in out and live.rig.active.loaded.sha256[:12] in out and "missed deadlines" in out


def test_the_config_says_where_the_daemon_is(
    live: LiveDaemon, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from test_control_channel import client_config

    config = client_config(tmp_path, live)
    monkeypatch.chdir(tmp_path)
    assert _run_cli("--config", str(config), "--once", "--json") == 0
    assert json.loads(capsys.readouterr().out)["active"]["sha256"] == live.rig.active.loaded.sha256


def test_once_unreachable_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    address = f"unix:{tmp_path / 'nobody.sock'}"
    assert _run_cli("--to", address, "--once") == 2
    assert f"spinal status: cannot reach {address}: " in capsys.readouterr().err


def test_json_without_once_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run_cli("--json") == 2
    assert "--json needs --once" in capsys.readouterr().err


def test_live_view_survives_a_daemon_restart(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Up, down, up again on the same socket, then Ctrl-C: every view is drawn and the exit is 0."""
    cfg = live_config(tmp_path, "status-restart")
    daemons = [start_live(cfg, tmp_path)]
    views: list[str] = []
    original_update = Live.update

    def spy(self: Live, renderable: RenderableType, *, refresh: bool = False) -> None:
        views.append(text_of(renderable))
        original_update(self, renderable, refresh=refresh)

    def fake_sleep(_seconds: float) -> None:
        if len(views) == 1:
            daemons[0].stop()
        elif len(views) == 2:
            daemons.append(start_live(cfg, tmp_path))
            with daemons[-1].client() as c:
                c.call("estop", cause="operator")
        else:
            raise KeyboardInterrupt

    monkeypatch.setattr(Live, "update", spy)
    # Only the view's clock: the daemons' threads keep the real time.sleep.
    monkeypatch.setattr(status_view, "time", SimpleNamespace(sleep=fake_sleep, monotonic=time.monotonic))
    try:
        assert _run_cli("--to", f"unix:{cfg.control.unix_socket}", "--interval", "0.1") == 0
    finally:
        daemons[-1].stop()
    name = daemons[0].rig.active.loaded.bundle.manifest.name
    assert len(views) == 3
    assert name in views[0] and "not reachable" not in views[0]
    assert "not reachable" in views[1] and "last status" in views[1] and name in views[1]
    assert "ESTOP" in views[2] and "operator" in views[2] and "not reachable" not in views[2]
