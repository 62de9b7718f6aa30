"""The control channel end to end: a real-time daemon driving the emulated finger at 200 Hz, its
control process, and requests over loopback TCP and a Unix socket (raw frames where the wire itself is
under test: tokens, ops, caps).
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from bundles import bad_files, default_bytes, padded, variant
from conftest import FINGER_CONFIG, ROOT, TOKEN, LiveDaemon, live_config, start_live, wait_until

from spinal.firmware_host.config import load_config
from spinal.firmware_host.control.calls import LinkCalls
from spinal.firmware_host.control.link import Link
from spinal.firmware_host.control.process import ControlError, control_token, open_listeners
from spinal.firmware_host.control.protocol import (
    MAX_OPEN_FRAME_BYTES,
    MAX_POLICY_BYTES,
    OPS,
    READ_OPS,
    STOP_OPS,
    TOKEN_OPS,
    ControlClient,
    RequestFailed,
    read_frame,
)
from spinal.firmware_host.control.service import ControlService
from spinal.firmware_host.policy_store import PolicyStore

CLIENT_TIMEOUT_S = 60.0


def upload(client: ControlClient, data: bytes, sha: str | None = None, **commit: object) -> dict:
    """Begin, chunks, commit: the upload protocol as the tool speaks it (`sha` may lie about `data`)."""
    sha = sha or hashlib.sha256(data).hexdigest()
    begin = client.call("upload_begin", size=len(data), sha256=sha)
    offset = begin["offset"]
    while offset < len(data):
        chunk = data[offset : offset + begin["chunk_size"]]
        offset = client.call(
            "upload_chunk", upload_id=sha, offset=offset, data=chunk, crc32=zlib.crc32(chunk)
        )["offset"]
    return client.call("upload_commit", upload_id=sha, **commit)


def status(live: LiveDaemon) -> dict[str, Any]:
    with live.client() as c:
        return c.call("status")


def active_sha(live: LiveDaemon) -> str:
    return str(status(live)["active"]["sha256"])


def store_state(live: LiveDaemon) -> tuple[Any, ...]:
    with live.client() as c:
        listed = c.call("list")
    return listed["active"], listed["previous"], listed["shadow"], [p["sha256"] for p in listed["policies"]]


def raw_call(live: LiveDaemon, message: dict[str, Any]) -> dict[str, Any]:
    """One request as bytes on a fresh socket: nothing of ControlClient (it adds the token itself)."""
    body = msgpack.packb(message, use_bin_type=True)
    with socket.create_connection(live.control.tcp_address, timeout=CLIENT_TIMEOUT_S) as s:
        s.sendall(struct.pack(">I", len(body)) + body)
        return read_frame(s)


def control_causes(live: LiveDaemon) -> list[str]:
    return [t["cause"] for t in live.rig.supervisor.summary()]


# -- the channel lives in its own process ---------------------------------------------------------


def test_listens_on_loopback_only_by_default(live: LiveDaemon) -> None:
    assert load_config(FINGER_CONFIG).control.listen.startswith("127.0.0.1:")
    host, _ = live.control.tcp_address
    assert host == "127.0.0.1", "the bound socket, not just the config, is on loopback"
    with ControlClient(f"unix:{live.unix}") as unix:
        assert unix.call("status")["state"] in ("RUNNING", "ARMING", "SAFE", "IDLE", "ESTOP")


def test_the_server_runs_in_another_process_and_the_daemons_holds_two_small_threads(live: LiveDaemon) -> None:
    assert live.control.pid != os.getpid() and live.control.alive
    ours = sorted(t.name for t in threading.enumerate() if t.name.startswith("control"))
    assert ours == ["control-bridge", "control-build"], "no server, store or per-connection thread here"
    with socket.socket() as probe, pytest.raises(OSError):  # the control process holds the port
        probe.bind(live.control.tcp_address)


def test_the_control_package_never_imports_the_daemon() -> None:
    code = (
        "import sys\n"
        "import spinal.firmware_host.control.process, spinal.firmware_host.control.service\n"
        "import spinal.tools.upload, spinal.tools.status_view, spinal.tools.control_cmd\n"
        "bad = [m for m in sys.modules if m == 'spinal.firmware_host.daemon']\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=CLIENT_TIMEOUT_S)


# -- tokens -------------------------------------------------------------------------------------


def test_the_ops_that_need_the_token_are_pinned() -> None:
    assert {
        "upload_begin",
        "upload_chunk",
        "upload_commit",
        "activate",
        "shadow",
        "rollback",
        "arm",
    } == TOKEN_OPS
    assert {"estop", "disarm"} == STOP_OPS, "a stop is never refused: no token"
    assert {"status", "list", "subscribe"} == READ_OPS
    assert (
        OPS == TOKEN_OPS | STOP_OPS | READ_OPS and not (TOKEN_OPS & STOP_OPS) and not (TOKEN_OPS & READ_OPS)
    )


def token_op_requests(live: LiveDaemon) -> dict[str, dict[str, Any]]:
    """Each token op with arguments it would accept, so a refusal can only be the token's doing."""
    data = variant(111.0, name="token-probe")
    sha = hashlib.sha256(data).hexdigest()
    stored = active_sha(live)
    return {
        "upload_begin": {"size": len(data), "sha256": sha},
        "upload_chunk": {
            "upload_id": sha,
            "offset": 0,
            "data": data[:1000],
            "crc32": zlib.crc32(data[:1000]),
        },
        "upload_commit": {"upload_id": sha, "activate": True},
        "activate": {"sha256": stored},
        "shadow": {"sha256": stored},
        "rollback": {},
        "arm": {},
    }


@pytest.mark.parametrize("token", [None, "wrong", TOKEN + " ", b"test-token-not-secret", 0], ids=repr)
def test_every_token_op_is_refused_without_the_right_token_over_raw_frames(
    live: LiveDaemon, token: Any
) -> None:
    requests = token_op_requests(live)
    assert set(requests) == TOKEN_OPS
    with live.client() as c:
        c.call("disarm")  # IDLE, so a wrongly accepted arm would show
    before_state, before_causes = store_state(live), control_causes(live)
    for op, args in sorted(requests.items()):
        message: dict[str, Any] = {"op": op, "id": 7, **args}
        if token is not None:
            message["token"] = token
        reply = raw_call(live, message)
        assert reply == {"id": 7, "ok": False, "error": f"refused: {op} needs the daemon's control token"}
    assert store_state(live) == before_state
    assert control_causes(live) == before_causes and live.state() == "IDLE"
    assert not list((live.daemon.config.store_dir / "uploads").glob("*.part")), "no upload began"
    live.ensure_running()


def test_no_prefix_of_the_token_authenticates_not_even_the_empty_one(
    live: LiveDaemon, tmp_path: Path
) -> None:
    ours, theirs = socket.socketpair()
    service = ControlService(
        [],
        LinkCalls(Link(ours), lambda m: None, lambda: None),
        PolicyStore(tmp_path / "s"),
        live.daemon.config,
        TOKEN,
    )
    try:
        for n in range(len(TOKEN)):
            assert not service.authenticates({"token": TOKEN[:n]}), f"the first {n} characters"
        assert not service.authenticates({"token": TOKEN + "x"}) and not service.authenticates({})
        assert service.authenticates({"token": TOKEN})
    finally:
        ours.close()
        theirs.close()
    with live.client() as c:
        c.call("disarm")  # IDLE, so a wrongly accepted arm would show
    for prefix in ("", TOKEN[:1], TOKEN[:-1]):
        reply = raw_call(live, {"op": "arm", "id": 3, "token": prefix})
        assert reply == {"id": 3, "ok": False, "error": "refused: arm needs the daemon's control token"}
    assert live.state() == "IDLE"
    live.ensure_running()


def test_stops_need_no_token_and_a_wrong_one_does_not_stop_them(live: LiveDaemon) -> None:
    live.ensure_running()
    for token in (None, "wrong"):
        message: dict[str, Any] = {"op": "estop", "id": 1, "cause": f"stop button {token}"}
        if token is not None:
            message["token"] = token
        assert raw_call(live, message) == {"id": 1, "ok": True, "state": "ESTOP"}
        assert control_causes(live)[-1] == f"stop button {token}"
        assert raw_call(live, {"op": "disarm", "id": 2, "token": token}) == {
            "id": 2,
            "ok": True,
            "state": "IDLE",
        }
        live.ensure_running()


# -- uploads ------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", sorted(bad_files()))
def test_bad_policy_files_are_refused_and_change_nothing(live: LiveDaemon, case: str) -> None:
    data, message = bad_files()[case]
    before = store_state(live)
    with (
        live.client() as c,
        pytest.raises(RequestFailed, match=message.replace("[", r"\[").replace("]", r"\]")),
    ):
        upload(c, data, activate=True)
    assert store_state(live) == before


def test_a_commit_of_another_valid_file_than_announced_is_refused(live: LiveDaemon) -> None:
    announced = variant(145.0, name="file-one")
    sent = variant(146.0, name="file-two")
    assert len(announced) == len(sent) and announced != sent
    before = store_state(live)
    with (
        live.client() as c,
        pytest.raises(RequestFailed, match="upload does not match its announced SHA-256"),
    ):
        upload(c, sent, sha=hashlib.sha256(announced).hexdigest(), activate=True)
    assert store_state(live) == before, "neither file stored nor activated"


def test_a_policy_over_the_size_cap_is_refused_before_any_byte(live: LiveDaemon) -> None:
    with live.client() as c, pytest.raises(RequestFailed, match=rf"over the {MAX_POLICY_BYTES} limit"):
        c.call("upload_begin", size=MAX_POLICY_BYTES + 1, sha256="00" * 32)


def test_a_msgpack_bomb_within_the_cap_is_refused_at_commit(live: LiveDaemon) -> None:
    bomb = b"\xdd" + (MAX_POLICY_BYTES - 5).to_bytes(4, "big") + b"\x80" * (MAX_POLICY_BYTES - 5)
    with live.client() as c, pytest.raises(RequestFailed, match="exceeds max_array_len"):
        upload(c, bomb)
    assert live.control.alive


def test_a_bomb_payload_inside_a_well_formed_bundle_is_refused(live: LiveDaemon) -> None:
    from dataclasses import replace

    from spinal.policies.bundle import pack_bundle, unpack_bundle

    manifest = replace(unpack_bundle(default_bytes()).manifest, name="payload-bomb")
    payload = b"\xdd" + (1 << 19).to_bytes(4, "big") + b"\x80" * (1 << 19)
    with live.client() as c, pytest.raises(RequestFailed, match="schedule payload rejected"):
        upload(c, pack_bundle(manifest, payload))


@pytest.mark.parametrize(
    ("op", "args", "reason"),
    [
        ("upload_begin", {"size": True}, "upload size must be a positive integer, got True"),
        ("upload_begin", {"size": 10, "sha256": "ab" * 32 + "\n"}, "not a SHA-256 hex digest"),
        ("upload_chunk", {"offset": True}, "integer offset"),
        ("upload_chunk", {"offset": 0, "crc32": True}, "chunk CRC mismatch"),
        ("upload_commit", {"activate": "yes"}, "activate must be true or false"),
    ],
    ids=["size-True", "id-newline", "offset-True", "crc-True", "activate-str"],
)
def test_arguments_of_the_wrong_type_are_refused(live: LiveDaemon, op: str, args: dict, reason: str) -> None:
    data = variant(147.0, name="typed")
    sha = hashlib.sha256(data).hexdigest()
    with live.client() as c:
        c.call("upload_begin", size=len(data), sha256=sha)
        full = {"upload_id": sha, "sha256": sha, "size": len(data), "data": data, "crc32": zlib.crc32(data)}
        with pytest.raises(RequestFailed, match=reason):
            c.call(op, **{**full, **args})


def test_partial_uploads_beyond_the_newest_four_are_dropped(live: LiveDaemon) -> None:
    uploads_dir = live.daemon.config.store_dir / "uploads"
    files = [padded(20_000 + 96 * i) for i in range(6)]
    with live.client() as c:
        for data in files:
            sha = hashlib.sha256(data).hexdigest()
            c.call("upload_begin", size=len(data), sha256=sha)
            c.call("upload_chunk", upload_id=sha, offset=0, data=data[:100], crc32=zlib.crc32(data[:100]))
        parts = {p.stem for p in uploads_dir.glob("*.part")}
        assert parts == {hashlib.sha256(d).hexdigest() for d in files[2:]}
        for sha in parts:
            c.call("upload_begin", size=1, sha256=sha)  # smaller than what it holds: discarded
    assert not list(uploads_dir.glob("*.part"))


def test_bad_chunk_crc_is_refused(live: LiveDaemon) -> None:
    data = variant(140.0, name="crc")
    sha = hashlib.sha256(data).hexdigest()
    with live.client() as c:
        c.call("upload_begin", size=len(data), sha256=sha)
        with pytest.raises(RequestFailed, match="chunk CRC mismatch at offset 0"):
            c.call("upload_chunk", upload_id=sha, offset=0, data=data[:100], crc32=1)


def test_resume_after_a_dropped_connection(live: LiveDaemon) -> None:
    data = variant(130.0, name="resumed")
    sha = hashlib.sha256(data).hexdigest()
    half = len(data) // 2
    c = live.client()
    c.connect()
    begin = c.call("upload_begin", size=len(data), sha256=sha)
    c.call("upload_chunk", upload_id=sha, offset=0, data=data[:half], crc32=zlib.crc32(data[:half]))
    c.close()
    with live.client() as c2:
        again = c2.call("upload_begin", size=len(data), sha256=sha)
        assert again["offset"] == half and begin["offset"] == 0
        c2.call("upload_chunk", upload_id=sha, offset=half, data=data[half:], crc32=zlib.crc32(data[half:]))
        reply = c2.call("upload_commit", upload_id=sha)
    assert reply["sha256"] == sha and not reply["activated"]
    with live.client() as c3:
        assert sha in [p["sha256"] for p in c3.call("list")["policies"]]


def test_a_chunk_past_the_announced_size_is_refused_and_nothing_is_appended(live: LiveDaemon) -> None:
    data = variant(123.0, name="past-its-size")
    sha, size = hashlib.sha256(data).hexdigest(), len(data)

    def chunk(c: ControlClient, offset: int, piece: bytes) -> int:
        return int(
            c.call("upload_chunk", upload_id=sha, offset=offset, data=piece, crc32=zlib.crc32(piece))[
                "offset"
            ]
        )

    with live.client() as c:
        assert c.call("upload_begin", size=size, sha256=sha)["offset"] == 0
        with pytest.raises(
            RequestFailed, match=f"chunk at 0..{size + 1} is outside the announced size {size}"
        ):
            chunk(c, 0, data + b"x")
        assert chunk(c, 0, data[:10]) == 10
        with pytest.raises(RequestFailed, match=f"chunk at 10..{size + 1} is outside the announced size"):
            chunk(c, 10, data[10:] + b"x")
        assert c.call("upload_begin", size=size, sha256=sha)["offset"] == 10, "nothing was appended"
        assert chunk(c, 10, data[10:]) == size
        assert c.call("upload_commit", upload_id=sha)["sha256"] == sha


def test_a_frame_larger_than_the_open_cap_is_refused_before_authentication(live: LiveDaemon) -> None:
    with socket.create_connection(live.control.tcp_address, timeout=CLIENT_TIMEOUT_S) as s:
        s.sendall(struct.pack(">I", 4 * 1024 * 1024) + b"\xdd\x00\x40\x00\x00" + b"\x80" * 4096)
        reply = read_frame(s)
    assert reply["error"].endswith(
        f"at most {MAX_OPEN_FRAME_BYTES} bytes before a request with the control token"
    )
    assert status(live)["tick"] > 0


# -- policies -------------------------------------------------------------------------------------


def test_activation_swaps_at_a_tick_boundary(live: LiveDaemon) -> None:
    live.ensure_running()
    with live.client() as c:
        reply = upload(c, variant(150.0, name="gain-150"), activate=True)
    assert reply["activated"] and reply["name"] == "gain-150"
    swap_tick = reply["tick"]
    wait_until(lambda: status(live)["tick"] > swap_tick + 2, "two ticks past the swap")
    assert active_sha(live) == reply["sha256"]
    ring = live.rig.ring
    rows = np.sort(
        ring.buf[np.isin(ring.buf["tick"], [swap_tick - 1, swap_tick, swap_tick + 1])], order="tick"
    )
    assert rows["tick"].tolist() == [swap_tick - 1, swap_tick, swap_tick + 1]
    seq = rows["policy_seq"].tolist()
    assert seq[1] == seq[0] + 1 and seq[2] == seq[1], "the new policy from the tick it was swapped in"


def test_activate_takes_an_unambiguous_prefix(live: LiveDaemon) -> None:
    with live.client() as c:
        stored = upload(c, variant(155.0, name="by-prefix"))["sha256"]
        assert c.call("activate", sha256=stored[:8])["sha256"] == stored
        assert active_sha(live) == stored
        with pytest.raises(RequestFailed, match="too short: give at least 8 hex digits"):
            c.call("activate", sha256=stored[:7])
        with pytest.raises(RequestFailed, match="not a SHA-256 or a prefix of one"):
            c.call("activate", sha256=stored[:8] + "\n")


def test_a_store_file_that_does_not_hash_to_its_name_is_refused_by_the_daemon(live: LiveDaemon) -> None:
    """The daemon's process builds from the store's bytes and checks them against the name it was given."""
    impostor = "ab" * 32
    (live.daemon.config.store_dir / "blobs" / f"{impostor}.spol").write_bytes(variant(157.0, name="impostor"))
    before = active_sha(live)
    with live.client() as c, pytest.raises(RequestFailed, match=r"hashes to .*: the store is damaged"):
        c.call("activate", sha256=impostor)
    assert active_sha(live) == before
    (live.daemon.config.store_dir / "blobs" / f"{impostor}.spol").unlink()


def test_rollback_restores_the_previous_policy(live: LiveDaemon) -> None:
    with live.client() as c:
        first = upload(c, variant(160.0, name="gain-160"), activate=True)
        second = upload(c, variant(170.0, name="gain-170"), activate=True)
        assert c.call("status")["active"]["sha256"] == second["sha256"]
        back = c.call("rollback")
    assert back["sha256"] == first["sha256"]
    assert active_sha(live) == first["sha256"]


def test_shadow_runs_beside_the_active_policy_and_reports_divergence(live: LiveDaemon) -> None:
    live.ensure_running()
    with live.client() as c:
        c.call("activate", sha256=hashlib.sha256(default_bytes()).hexdigest())
        before = c.call("status")["active"]["sha256"]
        reply = upload(c, variant(400.0, name="aggressive"), shadow=True)
        assert reply["shadowed"] and not reply["activated"]
    live.ensure_running(lambda: (status(live)["shadow"] or {}).get("ticks_compared", 0) > 50, "50 compared")
    with live.client() as c:
        seen = c.call("status")
        c.call("shadow", sha256=None)
        after = c.call("status")
    assert seen["active"]["sha256"] == before, "a shadow never actuates"
    shadow = seen["shadow"]
    assert shadow["name"] == "aggressive"
    assert set(shadow["per_action_max_abs_diff"]) == {
        f"{t}.current_mA" for t in live.daemon.config.rig().names
    }
    assert after["shadow"] is None and store_state(live)[2] is None


def test_estop_disarm_arm(live: LiveDaemon) -> None:
    live.ensure_running()
    with live.client() as c:
        assert c.call("estop", cause="test e-stop")["state"] == "ESTOP", "the state the loop reports"
        assert c.call("status")["state"] == "ESTOP"
        with pytest.raises(RequestFailed, match="e-stop is latched"):
            c.call("arm")
        assert c.call("disarm")["state"] == "IDLE"
        assert c.call("arm")["state"] in ("ARMING", "RUNNING")
    live.ensure_running()


# -- telemetry --------------------------------------------------------------------------------------


def test_telemetry_subscription_streams_rows(live: LiveDaemon) -> None:
    with live.client() as c:
        c.send("subscribe", interval_s=0.02)
        assert c.receive()["subscribed"]
        events = [c.receive()]
        for _ in range(1000):  # rows until the loop has moved on (bounded)
            events.append(c.receive())
            if events[-1]["tick"] > events[0]["tick"]:
                break
    ticks = [e["tick"] for e in events]
    assert ticks == sorted(ticks) and ticks[-1] > ticks[0]
    assert {e["event"] for e in events} == {"telemetry"} and len(events[0]["command"]) == 6


@pytest.mark.parametrize("interval", [float("nan"), float("inf"), "fast", True, None])
def test_a_subscription_with_a_bad_interval_is_refused(live: LiveDaemon, interval: Any) -> None:
    with live.client() as c:
        with pytest.raises(RequestFailed, match="subscribe interval_s must be a number of seconds"):
            c.call("subscribe", interval_s=interval)
        assert c.call("status")["tick"] > 0, "the connection, and the server, carry on"


# -- the command line -----------------------------------------------------------------------------


def client_config(tmp: Path, live: LiveDaemon) -> Path:
    """A copy of the shipped config whose [control] points at `live`, with a token file beside it."""
    folder = tmp / "lab" / "configs"
    folder.mkdir(parents=True)
    text = FINGER_CONFIG.read_text()
    text = text[: text.index("[control]")]
    text += f'[control]\nlisten = "{live.address}"\ntoken_file = "../secrets/control.token"\n'
    (folder / "finger.toml").write_text(text)
    (tmp / "lab" / "secrets").mkdir()
    (tmp / "lab" / "secrets" / "control.token").write_text(TOKEN + "\n")
    return folder / "finger.toml"


def spinal(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """`spinal ARGS` in this process (the parser and the command under test, not a copy)."""
    from spinal.tools.cli import main

    capsys.readouterr()
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def test_control_command_line_finds_the_token_from_the_config_anywhere(
    live: LiveDaemon, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    config = str(client_config(tmp_path, live))
    monkeypatch.chdir(tmp_path)  # not the config's folder: the token file is found from the config
    rc, out, err = spinal(capsys, "control", "list", "--config", config)
    assert rc == 0, err
    active = json.loads(out)["active"]
    rc, out, err = spinal(capsys, "control", "activate", active[:8], "--config", config)
    assert rc == 0 and json.loads(out)["sha256"] == active, err
    rc, _, err = spinal(capsys, "control", "activate", "ab" * 32, "--config", config)
    assert rc == 1 and "refused by the daemon: no stored policy abababababab" in err
    rc, _, err = spinal(capsys, "control", "arm", "--to", live.address)
    assert rc == 2 and "give --config CONFIG or --token-file PATH" in err
    (tmp_path / "wrong.token").write_text("wrong\n")
    rc, _, err = spinal(capsys, "control", "arm", "--to", live.address, "--token-file", "wrong.token")
    assert rc == 1 and "needs the daemon's control token" in err


def test_estop_from_the_command_line_needs_no_token(
    live: LiveDaemon, capsys: pytest.CaptureFixture[str]
) -> None:
    live.ensure_running()
    rc, out, err = spinal(capsys, "control", "estop", "operator", "--to", live.address)
    assert rc == 0 and json.loads(out)["state"] == "ESTOP", err
    assert control_causes(live)[-1] == "operator"
    assert spinal(capsys, "control", "disarm", "--to", live.address)[0] == 0
    live.ensure_running()


# -- restarts and start-up refusals ---------------------------------------------------------------


def test_an_activation_and_a_rollback_survive_a_restart_on_the_same_store(tmp_path: Path) -> None:
    store = tmp_path / "store"
    cfg = live_config(tmp_path, "control-restart", store=store, unix_socket=None)
    first = start_live(cfg, tmp_path)
    try:
        with first.client() as c:
            activated = upload(c, variant(180.0, name="gain-180"), activate=True)["sha256"]
    finally:
        first.stop()
    second = start_live(cfg, tmp_path)
    try:
        assert active_sha(second) == activated, "activated over the channel, active after a restart"
        with second.client() as c:
            upload(c, variant(190.0, name="gain-190"), activate=True)
            assert c.call("rollback")["sha256"] == activated
    finally:
        second.stop()
    third = start_live(cfg, tmp_path)
    try:
        assert active_sha(third) == activated, "rolled back over the channel, still after a restart"
        assert store_state(third)[1] == hashlib.sha256(default_bytes()).hexdigest(), "its rollback target too"
    finally:
        third.stop()


def test_a_shadow_survives_a_restart_on_the_same_store(tmp_path: Path) -> None:
    cfg = live_config(tmp_path, "control-shadow-restart", store=tmp_path / "store", unix_socket=None)
    first = start_live(cfg, tmp_path)
    try:
        with first.client() as c:
            shadowed = upload(c, variant(170.0, name="shadow-170"), shadow=True)["sha256"]
    finally:
        first.stop()
    second = start_live(cfg, tmp_path)
    try:
        assert store_state(second)[2] == shadowed, "the store still names it"
        wait_until(
            lambda: (status(second)["shadow"] or {}).get("sha256") == shadowed, "it runs in shadow again"
        )
    finally:
        second.stop()


def test_start_up_problems_get_one_line_each(tmp_path: Path) -> None:
    taken = socket.create_server(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    token_dir = tmp_path / "token-dir"
    token_dir.mkdir()
    not_a_socket = tmp_path / "plain-file"
    not_a_socket.write_text("")
    cases = {
        "in-use": (
            {"listen": f"127.0.0.1:{port}"},
            f"[control] listen = '127.0.0.1:{port}': the port is in use",
        ),
        "not-ours": (
            {"listen": "192.0.2.1:7400"},
            "[control] listen = '192.0.2.1:7400': cannot listen there",
        ),
        "garbled": ({"listen": "127.0.0.1:port"}, "[control] listen = '127.0.0.1:port': control address"),
        "unix-taken": (
            {"unix_socket": not_a_socket},
            f"[control] unix_socket = '{not_a_socket}': exists and is not",
        ),
        "nothing": ({"listen": "", "unix_socket": None}, "[control] has neither listen nor unix_socket"),
        "unix-folder": (
            {"unix_socket": not_a_socket / "run" / "spinal.sock"},
            f"[control] unix_socket = '{not_a_socket / 'run' / 'spinal.sock'}': cannot make its folder or "
            "replace it (",
        ),
    }
    try:
        for name, (control, reason) in cases.items():
            cfg = live_config(tmp_path, f"control-refusal-{name}", **{"unix_socket": None, **control})
            with pytest.raises(ControlError) as info:
                open_listeners(cfg)
            assert str(info.value).startswith(reason), (name, str(info.value))
    finally:
        taken.close()
    cfg = live_config(tmp_path, "control-refusal-token", unix_socket=None, token="", token_file=token_dir)
    with pytest.raises(ControlError) as info:
        control_token(cfg)
    assert str(info.value).startswith(
        f"[control] token_file = '{token_dir}': token file {token_dir} is a directory; it must be a file"
    )


def test_spinal_run_refuses_a_control_port_in_use_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        text = FINGER_CONFIG.read_text()
        text = text[: text.index("[store]")].replace("policies/", f"{ROOT / 'configs' / 'policies'}/")
        text += (
            f'[store]\ndir = "store"\n[control]\nlisten = "127.0.0.1:{port}"\ntoken_file = "control.token"\n'
        )
        config = tmp_path / "finger.toml"
        config.write_text(text)
        rc, _, err = spinal(capsys, "run", str(config), "--duration", "1")
    assert rc == 2
    assert not (tmp_path / "control.token").exists() and not (tmp_path / "store").exists(), "nothing touched"
    assert err.strip().splitlines() == [
        f"spinal run: [control] listen = '127.0.0.1:{port}': the port is in use (another spinal daemon, or "
        "another program, listens there); stop it or give another port"
    ]


def test_the_client_in_docs_control_md_works_as_written(
    live: LiveDaemon, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The page's own Python client, run against this daemon: only its address is changed."""
    import re

    block = re.search(r"```python\n(.*?)```", (ROOT / "docs" / "control.md").read_text(), re.S)
    assert block is not None
    host, port = live.control.tcp_address
    code = block.group(1).replace('("127.0.0.1", 7400)', f'("{host}", {port})')
    data = variant(158.0, name="from-the-docs")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "control.token").write_text(TOKEN + "\n")
    (tmp_path / "my.spol").write_bytes(data)
    monkeypatch.chdir(tmp_path)
    live.ensure_running()
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=CLIENT_TIMEOUT_S
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] in ("RUNNING", "SAFE") and "'activated': True" in lines[1] and "from-the-docs" in lines[1]
    assert active_sha(live) == hashlib.sha256(data).hexdigest() and live.state() == "ESTOP"
    with live.client() as c:
        c.call("disarm")
    live.ensure_running()


def test_the_stop_datagram_in_docs_control_md_works_as_written(live: LiveDaemon) -> None:
    import re

    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "control.md").read_text(), re.S)
    block = next(b for b in blocks if "SOCK_DGRAM" in b)
    host, port = live.control.tcp_address
    live.ensure_running()
    code = block.replace('("127.0.0.1", 7400)', f'("{host}", {port})')
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=CLIENT_TIMEOUT_S
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "{'id': 1, 'ok': True, 'state': 'ESTOP'}" and live.state() == "ESTOP"
    assert control_causes(live)[-1] == "hand in the rig"
    with live.client() as c:
        c.call("disarm")
    live.ensure_running()
