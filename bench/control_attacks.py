"""Attacks on the control channel against a real-time finger daemon (issues 6 and 14): for each attack,
one run of the daemon driving the emulated finger at 200 Hz, with a quiet stretch and then an attack
stretch of equal length; the loop's figures come from the run's own telemetry, and in both stretches a
prober process sends an e-stop once a second and measures how long it takes to reach the wire.

Attacks (the attacker is a separate process; each repeats for the whole stretch):
  big_frame        an unauthenticated 4 MiB frame (a msgpack array of 4.2 million empty maps), every 0.5 s
  idle_200         200 idle connections held open (reopened when the server closes them)
  slow_client      a request sent one byte per second, over and over
  large_policy     the largest policy the channel accepts, committed and activated again and again
  list_store       unauthenticated `list`, back to back, against a store of 16 largest-size policies
  bomb_upload      a 16 MiB msgpack bomb upload, and one at the size cap, back to back
  subscribers_64   64 tokenless `subscribe` (interval 10 s) that never read
  token_holders_64 32 connections that sent one request with the token and idle, and 32 that connect
                   and send nothing (every slot and the stop reserve held)
  half_frames_64   64 connections holding the first bytes of a frame
  slow_readers_64  64 tokenless `subscribe` every 10 ms that never read
  connect_hold_64  64 connections that connect and send nothing
  hostile_64       all of the above kinds at once: 16 subscribers, 16 token holders, 8 half frames,
                   8 slow readers, 16 silent
  status_spam      16 tokenless connections sending `status` back to back
  wrong_tokens     10 clients trying wrong tokens as fast as they are answered
  kill_control     kill -9 of the control process after the quiet stretch (no attack stretch): how long
                   until SAFE is on the wire
(The 64-connection kinds are tests/control_hostile.py's, reopened whenever the server closes one.)

Stop-to-wire: the prober stamps the wall clock, sends `estop` as `spinal control estop` does (a fresh
stream connection; a datagram to the stop socket if the stream does not take it), and the daemon's CAN
log (python-can's writer, wall-clock stamps taken as each frame is handed to the bus) gives the first
Estop frame after it; p50/p99/max per stretch, against the target of one period (5 ms). The prober then
disarms and re-arms over a token connection it holds from the start. It also times `status` over a
tokenless connection and over the token connection, four times a second.

Pass (per attack): missed deadlines no more than the quiet stretch's, no SAFE in the attack stretch,
wake-lateness p99 within 2 × the quiet p99 + 20 µs, and every e-stop of the stretch on the wire within
one period.

    .venv/bin/python -m bench.control_attacks [--duration 60] [--attack NAME ...] [--emulator inproc]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import msgpack
import numpy as np

from bench.common import FINGER, ROOT, emit, finger_config, machine
from spinal.firmware_host.config import DaemonConfig
from spinal.rt import strict_json

TOKEN = "bench-token"
HOSTILE = {
    "subscribers_64": {"subscriber": 64},
    "token_holders_64": {"token_idle": 32, "connect_hold": 32},
    "half_frames_64": {"half_frame": 64},
    "slow_readers_64": {"slow_reader": 64},
    "connect_hold_64": {"connect_hold": 64},
    "hostile_64": {"subscriber": 16, "token_idle": 16, "half_frame": 8, "slow_reader": 8, "connect_hold": 16},
    "status_spam": {"status_spam": 16},
    "wrong_tokens": {"guesser": 10},
}
ATTACKS = (
    "big_frame", "idle_200", "slow_client", "large_policy", "list_store", "bomb_upload", *HOSTILE,
    "kill_control",
)  # fmt: skip
STORE_POLICIES = 16
BUILD_TICKS = 20  # 100 ms at 200 Hz: longer than building the largest policy takes
PERIOD_MS = 5.0  # the finger at 200 Hz: the stop-to-wire target
PROBE_EVERY_S = 1.0
STATUS_EVERY_S = 0.25


# -- the attacker (its own process) ---------------------------------------------------------------


def _largest_policies(n: int) -> list[bytes]:
    """`n` distinct valid policies just under the channel's size cap."""
    sys.path.insert(0, str(ROOT / "tests"))
    from bundles import padded

    from spinal.firmware_host.control.protocol import MAX_POLICY_BYTES
    from spinal.policies.bundle import pack_bundle, unpack_bundle

    base = unpack_bundle(padded(MAX_POLICY_BYTES - 4096))
    out = [pack_bundle(replace(base.manifest, name=f"largest-{i}"), base.payload) for i in range(n)]
    assert all(len(d) <= MAX_POLICY_BYTES for d in out)
    return out


def _upload(address: str, data: bytes, **commit: bool) -> dict[str, Any]:
    from spinal.firmware_host.control.protocol import ControlClient
    from spinal.tools.upload import upload_file

    with tempfile.NamedTemporaryFile(suffix=".spol") as f:
        f.write(data)
        f.flush()
        return upload_file(f.name, lambda: ControlClient(address, token=TOKEN, timeout=60.0), **commit)


def _frame(message: dict[str, Any]) -> bytes:
    body = msgpack.packb(message, use_bin_type=True)
    return struct.pack(">I", len(body)) + body


def _connect(address: str) -> socket.socket:
    host, port = address.rsplit(":", 1)
    return socket.create_connection((host, int(port)), timeout=30.0)


class Attacker:
    """One attack, prepared before the quiet stretch and run for `duration_s` when told to."""

    def __init__(self, name: str, address: str, duration_s: float) -> None:
        self.name, self.address, self.duration_s = name, address, duration_s
        self.counts: dict[str, int] = {}
        self.status_ok = 0
        self.status_failed = 0
        self.replies: list[dict[str, Any]] = []

    def count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    def prepare(self) -> None:
        if self.name == "big_frame":
            n = 4 * 1024 * 1024 - 5
            self.payload = struct.pack(">I", 4 * 1024 * 1024) + b"\xdd" + n.to_bytes(4, "big") + b"\x80" * n
        elif self.name == "large_policy":
            self.policies = _largest_policies(4)
        elif self.name == "list_store":
            for data in _largest_policies(STORE_POLICIES):
                _upload(self.address, data)
        elif self.name == "bomb_upload":
            from spinal.firmware_host.control.protocol import MAX_POLICY_BYTES

            n = MAX_POLICY_BYTES - 5
            self.bomb = b"\xdd" + n.to_bytes(4, "big") + b"\x80" * n
            self.bomb_sha_16 = hashlib.sha256(b"16 MiB bomb").hexdigest()

    def run(self) -> dict[str, Any]:
        end = time.monotonic() + self.duration_s
        if self.name in HOSTILE:
            return self._hostile(end)
        stop = threading.Event()
        prober = threading.Thread(target=self._probe_status, args=(stop,), daemon=True)
        prober.start()
        try:
            getattr(self, f"_{self.name}")(end)
        finally:
            stop.set()
            prober.join()
        return {
            "attack": self.name,
            "counts": self.counts,
            "status_ok": self.status_ok,
            "status_failed": self.status_failed,
            "swap_ticks": [r["tick"] for r in self.replies if "tick" in r],
        }

    def _hostile(self, end: float) -> dict[str, Any]:
        sys.path.insert(0, str(ROOT / "tests"))
        from control_hostile import Hostile

        host, port = self.address.rsplit(":", 1)
        started = time.monotonic()
        hostile = Hostile((host, int(port)), TOKEN, HOSTILE[self.name])
        held = hostile.held_count()
        time.sleep(max(0.0, end - time.monotonic()))
        result = hostile.close()
        elapsed = time.monotonic() - started
        counts = result["counts"]
        out: dict[str, Any] = {"attack": self.name, "held_at_start": held, **result, "swap_ticks": []}
        if "guess_answered" in counts or self.name == "wrong_tokens":
            out["wrong_tokens_answered_per_s"] = round(counts.get("guess_answered", 0) / elapsed, 2)
        if "status_answered" in counts:
            out["spam_status_answered_per_s"] = round(counts["status_answered"] / elapsed, 1)
        return out

    def _probe_status(self, stop: threading.Event) -> None:
        from spinal.firmware_host.control.protocol import ControlClient

        while not stop.wait(1.0):
            try:
                with ControlClient(self.address, timeout=10.0) as c:
                    c.call("status")
                self.status_ok += 1
            except Exception:  # any failure to answer counts against the channel
                self.status_failed += 1

    def _big_frame(self, end: float) -> None:
        from spinal.firmware_host.control.protocol import read_frame

        while time.monotonic() < end:
            started = time.monotonic()
            try:
                with _connect(self.address) as s:
                    with contextlib.suppress(OSError):  # the server may hang up once it has refused
                        s.sendall(self.payload)
                    reply = read_frame(s)
                    self.count("refused" if not reply.get("ok") else "accepted")
            except Exception as exc:
                self.count(f"error:{type(exc).__name__}")
            time.sleep(max(0.0, 0.5 - (time.monotonic() - started)))

    def _idle_200(self, end: float) -> None:
        held: list[socket.socket] = []
        while time.monotonic() < end:
            alive = []
            for s in held:
                try:
                    s.setblocking(False)
                    gone = s.recv(4096) == b""
                except BlockingIOError:
                    gone = False
                except OSError:
                    gone = True
                if gone:
                    s.close()
                    self.count("closed_by_server")
                else:
                    alive.append(s)
            held = alive
            while len(held) < 200 and time.monotonic() < end:
                try:
                    held.append(_connect(self.address))
                    self.count("opened")
                except OSError:
                    self.count("connect_failed")
                    break
            time.sleep(1.0)
        for s in held:
            s.close()

    def _slow_client(self, end: float) -> None:
        request = _frame({"op": "status", "id": 1})
        while time.monotonic() < end:
            try:
                with _connect(self.address) as s:
                    for byte in request:
                        if time.monotonic() >= end:
                            return
                        s.sendall(bytes([byte]))
                        time.sleep(1.0)
                    self.count("completed")
            except OSError:
                self.count("cut_off")

    def _large_policy(self, end: float) -> None:
        from spinal.firmware_host.control.protocol import RequestFailed

        i = 0
        while time.monotonic() < end:
            try:
                self.replies.append(
                    _upload(self.address, self.policies[i % len(self.policies)], activate=True)
                )
                self.count("activated")
            except RequestFailed as exc:
                self.count(f"refused:{exc}"[:80])
            i += 1

    def _list_store(self, end: float) -> None:
        from spinal.firmware_host.control.protocol import ControlClient

        with ControlClient(self.address, timeout=30.0) as c:
            while time.monotonic() < end:
                listed = c.call("list")
                self.count(f"listed_{len(listed['policies'])}")

    def _bomb_upload(self, end: float) -> None:
        from spinal.firmware_host.control.protocol import ControlClient, RequestFailed

        while time.monotonic() < end:
            with ControlClient(self.address, token=TOKEN, timeout=60.0) as c:
                try:
                    c.call("upload_begin", size=16 * 1024 * 1024, sha256=self.bomb_sha_16)
                    self.count("16MiB_accepted")
                except RequestFailed:
                    self.count("16MiB_refused_at_begin")
            try:
                _upload(self.address, self.bomb)
                self.count("cap_bomb_accepted")
            except RequestFailed as exc:
                self.count("cap_bomb_refused" if "exceeds max_array_len" in str(exc) else f"other:{exc}"[:80])


def prober_main(args: argparse.Namespace) -> None:
    """Until stdin closes: an e-stop every PROBE_EVERY_S while RUNNING (then disarm and re-arm over a
    token connection held from the start), and `status` timed over a tokenless connection and over the
    token connection; prints every record as one JSON line at the end."""
    from spinal.firmware_host.control.protocol import Address, ControlClient
    from spinal.tools.control_cmd import send_stop

    address = Address.parse(args.to)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    stops: list[dict[str, Any]] = []
    status: list[tuple[float, str, float]] = []
    failures: list[tuple[float, str]] = []
    holder = ControlClient(address, token=TOKEN, timeout=30.0)
    holder.connect()
    holder.call("status", token=TOKEN)  # authenticated from here on: never evicted
    state = ""
    plain: ControlClient | None = None
    next_stop = time.monotonic() + PROBE_EVERY_S
    print(strict_json.dumps({"ready": True}), flush=True)
    while not done.wait(STATUS_EVERY_S):
        for kind in ("token", "tokenless"):
            try:
                if kind == "tokenless" and plain is None:
                    plain = ControlClient(address, timeout=10.0)
                    plain.connect()
                client = holder if kind == "token" else plain
                assert client is not None
                t = time.perf_counter()
                state = client.call("status")["state"]
                status.append((time.time(), kind, 1e3 * (time.perf_counter() - t)))
            except Exception as exc:  # evicted, refused, timed out: count it, reconnect next time
                failures.append((time.time(), f"status_{kind}:{type(exc).__name__}"))
                if kind == "tokenless" and plain is not None:
                    plain.close()
                    plain = None
                elif kind == "token":
                    with contextlib.suppress(Exception):
                        holder.connect()
                        holder.call("status", token=TOKEN)
        if state in ("SAFE", "IDLE"):  # a stall of a loaded machine: arm again, and count it
            failures.append((time.time(), f"rearm_after:{state}"))
            with contextlib.suppress(Exception):
                holder.call("arm")
            continue
        if time.monotonic() < next_stop or state != "RUNNING":
            continue
        next_stop = time.monotonic() + PROBE_EVERY_S
        sent = time.time()
        t = time.perf_counter()
        try:
            reply, why = send_stop(address, "estop", {"cause": "bench probe"})
            via = "stream" if why is None else "datagram"
            stops.append(
                {
                    "sent": sent,
                    "reply_ms": 1e3 * (time.perf_counter() - t),
                    "state": reply.get("state"),
                    "via": via,
                }
            )
        except Exception as exc:  # a stop that did not get through is the figure this bench is for
            stops.append({"sent": sent, "failed": f"{type(exc).__name__}: {exc}"})
        try:
            holder.call("disarm")
            holder.call("arm")
        except Exception as exc:
            failures.append((time.time(), f"rearm:{type(exc).__name__}"))
    print(strict_json.dumps({"stops": stops, "status": status, "failures": failures}), flush=True)


def attacker_main(args: argparse.Namespace) -> None:
    attacker = Attacker(args.attacker, args.to, args.duration)
    attacker.prepare()
    print(strict_json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()
    print(strict_json.dumps(attacker.run()), flush=True)


# -- the daemon's side (this process) -------------------------------------------------------------


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def window(rows: np.ndarray, first: int, last: int) -> dict[str, Any]:
    sel = rows[(rows["tick"] >= first) & (rows["tick"] <= last)]
    lat = sel["lateness_ns"] / 1000.0
    return {
        "ticks": len(sel),
        "misses": int(sel["missed"].sum()),
        "lateness_p50_us": round(float(np.percentile(lat, 50)), 1),
        "lateness_p99_us": round(float(np.percentile(lat, 99)), 1),
        "lateness_max_us": round(float(lat.max()), 1),
    }


def build_cost_of_the_largest_policy() -> dict[str, Any]:
    """What the daemon's process pays to build the executor of the largest policy the channel takes."""
    from spinal.firmware_host.policy_loader import load_policy

    data = _largest_policies(1)[0]
    cfg = finger_config()
    walls = []
    for _ in range(5):
        t = time.perf_counter()
        load_policy(data, cfg)
        walls.append(time.perf_counter() - t)
    return {"bytes": len(data), "load_policy_ms_median": round(1e3 * float(np.median(walls)), 1)}


def run_attack(name: str, duration_s: float, tmp: Path, emulator: str) -> dict[str, Any]:
    """One attack against a daemon whose emulated boards run on a thread of its process (`inproc`) or
    in their own process behind SLCAN adapters on ptys (`process`, as `spinal run` does)."""
    if emulator == "inproc":
        from spinal.device_sim.inprocess import EmulatorThread

        cfg = finger_config()
        with contextlib.closing(EmulatorThread(cfg)) as thread:
            return _run_attack(name, duration_s, tmp, cfg, thread.start, "a thread of the daemon's process")
    from spinal.device_sim.process import EmulatorProcess

    with EmulatorProcess(FINGER) as proc:
        cfg = finger_config(proc.addresses["can0"])
        return _run_attack(name, duration_s, tmp, cfg, lambda: None, "own process, SLCAN on a pty")


def _run_attack(
    name: str,
    duration_s: float,
    tmp: Path,
    base: DaemonConfig,
    start_emulator: Callable[[], Any],
    emulator: str,
) -> dict[str, Any]:
    from spinal.firmware_host.config import ControlConfig
    from spinal.firmware_host.control.process import ControlProcess
    from spinal.firmware_host.daemon import Daemon, RunOptions
    from spinal.firmware_host.policy_store import PolicyStore
    from spinal.rt.telemetry import read_telemetry

    ctl = ControlConfig(listen="127.0.0.1:0", unix_socket=tmp / "spinal.sock", token=TOKEN)
    cfg = replace(base, store_dir=tmp / "store", control=ctl)
    can_log = tmp / f"{name}.can.log"
    control = ControlProcess.start(cfg)
    options = RunOptions(duration_s=0, telemetry_path=tmp / f"{name}.tlm", can_log=can_log)
    daemon = Daemon(cfg, options, store=PolicyStore(tmp / "store"))
    control.attach(daemon)
    rig = daemon.rigs[0]
    thread = threading.Thread(target=daemon.run, name="daemon", daemon=True)
    thread.start()
    start_emulator()
    attacker = prober = None
    result: dict[str, Any] = {"swap_ticks": []}
    kill: dict[str, Any] = {}
    try:
        _ensure_running(rig, control.address, wait_first_s=30.0)
        if name != "kill_control":
            attacker = subprocess.Popen(
                [sys.executable, "-m", "bench.control_attacks", "--attacker", name, "--to", control.address,
                 "--duration", str(duration_s)],
                cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            assert attacker.stdin is not None and attacker.stdout is not None
            json.loads(attacker.stdout.readline())
        prober = subprocess.Popen(
            [sys.executable, "-m", "bench.control_attacks", "--prober", "--to", control.address],
            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert prober.stdin is not None and prober.stdout is not None
        json.loads(prober.stdout.readline())
        time.sleep(1.0)  # let the attacker's start-up settle before the quiet stretch
        _ensure_running(rig, control.address)
        cpu0 = _cpu_s(control.pid)
        q0, qw0 = rig.rig_tick, time.time()
        time.sleep(duration_s)
        q1, qw1 = rig.rig_tick, time.time()
        cpu1 = cpu2 = _cpu_s(control.pid)
        a0 = a1 = q1
        aw0 = aw1 = qw1
        if attacker is not None:
            _ensure_running(rig, control.address)
            a0, aw0 = rig.rig_tick, time.time()
            attacker.stdin.write("go\n")  # type: ignore[union-attr]
            attacker.stdin.flush()  # type: ignore[union-attr]
            result = json.loads(attacker.stdout.readline())  # type: ignore[union-attr]
            a1, aw1 = rig.rig_tick, time.time()
            cpu2 = _cpu_s(control.pid)
            attacker.wait(timeout=60)
        prober.stdin.close()
        probed = json.loads(prober.stdout.readline())
        prober.wait(timeout=60)
        if name == "kill_control":
            _ensure_running(rig, control.address)
            time.sleep(0.5)
            kill = {"wall": time.time(), "mono": time.monotonic(), "tick": rig.rig_tick}
            os.kill(control.pid, signal.SIGKILL)
            end = time.monotonic() + 10.0
            while rig.supervisor.state.name != "SAFE" and time.monotonic() < end:
                time.sleep(0.001)
            time.sleep(0.5)
    finally:
        for proc in (attacker, prober):
            if proc is not None and proc.poll() is None:
                proc.kill()
        daemon.request_stop()
        thread.join(timeout=30)
        control.stop()
    _, rows = read_telemetry(tmp / f"{name}.tlm")
    transitions = rig.supervisor.summary(daemon.started_ns)
    quiet, attack = window(rows, q0, q1), window(rows, a0, a1)
    safe_quiet = [t["cause"] for t in transitions if t["to"] == "SAFE" and q0 <= t["tick"] <= q1]
    safe_attack = [t["cause"] for t in transitions if t["to"] == "SAFE" and a0 <= t["tick"] <= a1]
    limit = 2 * quiet["lateness_p99_us"] + 20.0
    frames = list(can.LogReader(str(can_log)))
    stops_quiet = stop_to_wire(probed["stops"], frames, qw0, qw1)
    figures: dict[str, Any] = {
        "attack": name,
        "duration_s": duration_s,
        "emulator": emulator,
        "quiet": {
            **quiet,
            "safe": safe_quiet,
            "control_cpu_s": round(cpu1 - cpu0, 2),
            "stop_to_wire_ms": stops_quiet,
            "status_ms": status_latency(probed["status"], qw0, qw1),
            "prober_failures": failures_in(probed["failures"], qw0, qw1),
        },
        "p99_limit_us": round(limit, 1),
        "pass": {},
    }
    if name == "kill_control":
        after = [t for t in rig.supervisor.summary() if t["to"] == "SAFE" and t["t_s"] >= kill["mono"]]
        figures["kill_control"] = {
            "safe_cause": after[0]["cause"] if after else None,
            "kill_to_link_closed_ms": round(
                1e3 * (daemon.control_faults[0]["heard_ns"] / 1e9 - kill["mono"]), 2
            )
            if daemon.control_faults
            else None,
            "kill_to_safe_transition_ms": round(1e3 * (after[0]["t_s"] - kill["mono"]), 2) if after else None,
            "kill_to_floor_on_wire_ms": floor_on_wire_ms(frames, kill["wall"]),
            "summary_control_lost": daemon.control_faults[:1] and daemon.control_faults[0]["cause"],
        }
        figures["pass"] = {"safe": bool(after) and "control process lost" in after[0]["cause"]}
        return figures
    stops_attack = stop_to_wire(probed["stops"], frames, aw0, aw1)
    figures["under_attack"] = {
        **attack,
        "safe": safe_attack,
        "control_cpu_s": round(cpu2 - cpu1, 2),
        "stop_to_wire_ms": stops_attack,
        "status_ms": status_latency(probed["status"], aw0, aw1),
        "prober_failures": failures_in(probed["failures"], aw0, aw1),
    }
    figures["attacker"] = {k: v for k, v in result.items() if k not in ("attack", "swap_ticks")}
    figures["pass"] = {
        "misses": attack["misses"] <= quiet["misses"],
        "no_safe": not safe_attack,
        "p99": attack["lateness_p99_us"] <= limit,
        "stops_on_the_wire_within_one_period": stops_attack["n"] > 0
        and stops_attack["missing"] == 0
        and stops_attack["max"] <= PERIOD_MS,
    }
    swaps = result["swap_ticks"]
    if swaps:
        # The build runs in the daemon's process in the ticks before the swap (the bridge posts the swap
        # once the executor is built): look at those and a few after.
        near = rows[np.isin(rows["tick"], [t + d for t in swaps for d in range(-BUILD_TICKS, 4)])]
        missed = rows["tick"][(rows["missed"] > 0) & (rows["tick"] >= a0) & (rows["tick"] <= a1)]
        offsets = [int(m) - min(swaps, key=lambda t: abs(t - int(m))) for m in missed]
        figures["swap_ticks"] = {
            "swaps": len(swaps),
            "misses_near_swaps": int(near["missed"].sum()),
            "lateness_max_near_swaps_us": round(float(near["lateness_ns"].max()) / 1000.0, 1),
            "miss_ticks_from_nearest_swap": offsets,
        }
    return figures


def _percentiles(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"n": 0}
    v = np.asarray(values)
    return {
        "n": len(values),
        "p50": round(float(np.percentile(v, 50)), 2),
        "p99": round(float(np.percentile(v, 99)), 2),
        "max": round(float(v.max()), 2),
    }


def _is_cmd(m: can.Message, cmd: int) -> bool:
    from spinal.firmware_host.protocols import cansimple as cs

    return not m.is_rx and not m.is_extended_id and cs.split_id(m.arbitration_id)[1] == cmd


def stop_to_wire(
    stops: list[dict[str, Any]], frames: list[can.Message], t0: float, t1: float
) -> dict[str, Any]:
    """For each e-stop sent in [t0, t1): ms from its send to the first Estop frame the daemon put on the
    bus after it (the CAN log's stamp); how many got no reply or reached no wire within 1 s."""
    from spinal.firmware_host.protocols import cansimple as cs

    estops = np.sort([m.timestamp for m in frames if _is_cmd(m, cs.Cmd.ESTOP)])
    latencies, missing, failed, via = [], 0, 0, {"stream": 0, "datagram": 0}
    for stop in stops:
        if not t0 <= stop["sent"] < t1:
            continue
        if "failed" in stop:
            failed += 1
            continue
        via[stop["via"]] += 1
        i = int(np.searchsorted(estops, stop["sent"]))
        if i < len(estops) and estops[i] - stop["sent"] < 1.0:
            latencies.append(1e3 * float(estops[i] - stop["sent"]))
        else:
            missing += 1
    reply = [s["reply_ms"] for s in stops if t0 <= s["sent"] < t1 and "reply_ms" in s]
    return {
        **_percentiles(latencies),
        "missing": missing,
        "failed": failed,
        "via": via,
        "within_one_period": int(sum(v <= PERIOD_MS for v in latencies)),
        "reply_ms": _percentiles(reply),
    }


def status_latency(records: list[list[Any]], t0: float, t1: float) -> dict[str, Any]:
    """`status` round trips in [t0, t1), over the prober's token connection and a tokenless one."""
    return {
        kind: _percentiles([ms for t, k, ms in records if k == kind and t0 <= t < t1])
        for kind in ("token", "tokenless")
    }


def failures_in(records: list[list[Any]], t0: float, t1: float) -> dict[str, int]:
    """The prober's failed requests in [t0, t1), by what failed (a tokenless status evicted, ...)."""
    out: dict[str, int] = {}
    for t, what in records:
        if t0 <= t < t1:
            out[what] = out.get(what, 0) + 1
    return out


def floor_on_wire_ms(frames: list[can.Message], t_kill: float) -> float | None:
    """ms from the kill until every axis that was pulling above its floor had its torque command at
    the floor on the wire (the floor: the least torque the daemon ever commanded that axis)."""
    from spinal.firmware_host.protocols import cansimple as cs

    by_node: dict[int, list[tuple[float, float]]] = {}
    for m in frames:
        if _is_cmd(m, cs.Cmd.SET_INPUT_TORQUE):
            decoded = cs.decode(m.arbitration_id, m.data)
            if isinstance(decoded, cs.Decoded):
                node = cs.split_id(m.arbitration_id)[0]
                by_node.setdefault(node, []).append((m.timestamp, float(decoded.msg.input_torque)))
    reached = []
    for series in by_node.values():
        floor = min(v for _, v in series)
        before = [v for t, v in series if t < t_kill]
        if not before or before[-1] <= floor + 1e-6:
            continue  # at its floor already: says nothing
        at_floor = [t for t, v in series if t >= t_kill and v <= floor + 1e-6]
        if not at_floor:
            return None
        reached.append(at_floor[0])
    return round(1e3 * (max(reached) - t_kill), 2) if reached else None


def _ensure_running(rig: Any, address: str, wait_first_s: float = 0.0) -> None:
    """RUNNING, arming again after a SAFE (a stall of a shared machine now and then), so both stretches
    start RUNNING; every SAFE is still reported. `wait_first_s`: how long the daemon's own arming after
    its warm-up may take first. Bounded: a rig that does not come up is reported by the stretch."""
    from spinal.firmware_host.control.protocol import ControlClient

    end = time.monotonic() + wait_first_s
    while rig.supervisor.state.name not in ("RUNNING", "SAFE") and time.monotonic() < end:
        time.sleep(0.01)
    for _ in range(3):
        if rig.supervisor.state.name == "RUNNING":
            return
        with ControlClient(address, token=TOKEN, timeout=30.0) as c:
            if rig.supervisor.state.name == "ESTOP":
                c.call("disarm")
            c.call("arm")
        end = time.monotonic() + 10.0
        while rig.supervisor.state.name != "RUNNING" and time.monotonic() < end:
            time.sleep(0.01)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per stretch (quiet, then attack)")
    ap.add_argument("--attack", action="append", choices=ATTACKS, help="run only these (repeatable)")
    ap.add_argument(
        "--emulator", choices=("process", "inproc"), default="process", help="where the boards run"
    )
    ap.add_argument("--attacker", choices=ATTACKS, help=argparse.SUPPRESS)
    ap.add_argument("--prober", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--to", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.attacker:
        attacker_main(args)
        return
    if args.prober:
        prober_main(args)
        return
    print(strict_json.dumps({"machine": machine(), "build": build_cost_of_the_largest_policy()}), flush=True)
    ok = True
    for name in args.attack or ATTACKS:
        with tempfile.TemporaryDirectory() as tmp:
            figures = run_attack(name, args.duration, Path(tmp), args.emulator)
        emit("control_attacks", figures)
        ok = ok and all(figures["pass"].values())
    print(strict_json.dumps({"all_pass": ok}))


if __name__ == "__main__":
    main()
