"""The test harness itself: `LiveDaemon.ensure_running` re-arms a daemon with that daemon's own token
(with the default test token it failed whenever a loaded machine sent a daemon with another token SAFE,
as in test_policy_signing)."""

from __future__ import annotations

from pathlib import Path

from conftest import TOKEN, live_config, start_live


def test_ensure_running_rearms_with_the_daemons_own_token(tmp_path: Path) -> None:
    live = start_live(live_config(tmp_path, "own-token", unix_socket=None, token="not-the-default"), tmp_path)
    try:
        assert live.token == "not-the-default" != TOKEN
        with live.client("not-the-default") as c:
            c.call("estop", cause="test: re-arm from ESTOP")
        live.ensure_running(what="RUNNING again after an e-stop")
        assert live.states() == ["RUNNING"]
    finally:
        live.stop()
