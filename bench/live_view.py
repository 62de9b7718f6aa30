"""What the Foxglove live view costs the loop (issue 17): in one run, a bare loop doing nothing, then one
real-time finger daemon at 200 Hz (emulator in its own process behind an SLCAN pty, control channel in
its own) for a quiet stretch with no view, then a streaming stretch with `spinal view` (its own niced
process, as `spinal run --view` starts it) subscribed and a Foxglove WebSocket client (another process)
receiving every channel. The loop's figures come from the run's own telemetry, per stretch.

Printed per stretch: wake lateness p50/p99/max and misses (> 1 ms), tick cost p50/p99, SAFE causes, the
CPU each process used; for streaming, the daemon process's extra CPU per tick, the view process's CPU
per row it served, and bytes and messages per second on the WebSocket.

    .venv/bin/python -m bench.live_view [--seconds 60] [--interval 0.05]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import FINGER, ROOT, emit, finger_config, machine
from bench.loop_timing import bare_loop
from spinal.rt import strict_json

TOKEN = "bench-token"


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def window(rows: np.ndarray, first: int, last: int) -> dict[str, Any]:
    sel = rows[(rows["tick"] >= first) & (rows["tick"] <= last)]
    lat = sel["lateness_ns"] / 1000.0
    cost = sel["exec_ns"] / 1000.0
    return {
        "ticks": len(sel),
        "misses": int(sel["missed"].sum()),
        "lateness_p50_us": round(float(np.percentile(lat, 50)), 1),
        "lateness_p99_us": round(float(np.percentile(lat, 99)), 1),
        "lateness_max_us": round(float(lat.max()), 1),
        "tick_cost_p50_us": round(float(np.percentile(cost, 50)), 1),
        "tick_cost_p99_us": round(float(np.percentile(cost, 99)), 1),
    }


# -- the Foxglove client (its own process, as the Foxglove app is) -----------------------------------


def client_main(url: str, seconds: float) -> None:
    """Subscribe to every channel; say when messages flow, then count bytes and messages for `seconds`."""
    sys.path.insert(0, str(ROOT / "tests"))
    from foxglove_ws import FoxgloveClient

    with FoxgloveClient(url) as client:
        client.collect(lambda ms: len(ms) >= 10, 120.0)
        print(strict_json.dumps({"flowing": True}), flush=True)
        start_bytes, started = client.bytes_received, time.monotonic()
        got = client.collect(lambda ms: time.monotonic() - started >= seconds, seconds + 60.0)
        elapsed = time.monotonic() - started
        received = client.bytes_received - start_bytes
    per_topic: dict[str, int] = {}
    for m in got:
        per_topic[m.topic] = per_topic.get(m.topic, 0) + 1
    print(
        strict_json.dumps(
            {
                "seconds": round(elapsed, 2),
                "bytes_per_s": round(received / elapsed),
                "messages_per_s": round(len(got) / elapsed, 1),
                "channels": len(per_topic),
                "rows": per_topic.get("/finger/loop", 0),
            }
        ),
        flush=True,
    )


# -- the daemon's side (this process) -----------------------------------------------------------------


def run(seconds: float, interval_s: float, tmp: Path) -> dict[str, Any]:
    from spinal.device_sim.process import EmulatorProcess
    from spinal.firmware_host.config import ControlConfig
    from spinal.firmware_host.control.process import ControlProcess
    from spinal.firmware_host.daemon import Daemon, RunOptions
    from spinal.firmware_host.policy_store import PolicyStore
    from spinal.rt.telemetry import read_telemetry
    from spinal.tools.live_view import ViewProcess

    bare = bare_loop(finger_config(), seconds)
    with EmulatorProcess(FINGER) as emulator:
        base = finger_config(emulator.addresses["can0"])
        cfg = replace(base, store_dir=tmp / "store", control=ControlConfig(listen="127.0.0.1:0", token=TOKEN))
        control = ControlProcess.start(cfg)
        options = RunOptions(duration_s=0, telemetry_path=tmp / "run.tlm")
        daemon = Daemon(cfg, options, store=PolicyStore(tmp / "store"))
        control.attach(daemon)
        rig = daemon.rigs[0]
        thread = threading.Thread(target=daemon.run, name="daemon", daemon=True)
        thread.start()
        view = client = None
        try:
            _wait_running(rig, control.address)
            time.sleep(1.0)  # start-up settles
            _wait_running(rig, control.address)
            q0, cpu_q0, ctl_q0 = rig.rig_tick, time.process_time(), _cpu_s(control.pid)
            time.sleep(seconds)
            q1, cpu_q1, ctl_q1 = rig.rig_tick, time.process_time(), _cpu_s(control.pid)

            # As `spinal run --view` starts it: its own niced process, on the control process's CPUs.
            view = ViewProcess.start(
                control.address, FINGER, "127.0.0.1:0", cfg.process.control_cpu_affinity, interval_s
            )
            client = subprocess.Popen(
                [sys.executable, "-m", "bench.live_view", "--client", view.url, "--seconds", str(seconds)],
                cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            assert client.stdout is not None
            json.loads(client.stdout.readline())  # messages flow: the streaming stretch starts
            _wait_running(rig, control.address)
            s0, cpu_s0, ctl_s0, view_s0 = (
                rig.rig_tick,
                time.process_time(),
                _cpu_s(control.pid),
                _cpu_s(view.pid),
            )
            ws = json.loads(client.stdout.readline())
            s1, cpu_s1, ctl_s1, view_s1 = (
                rig.rig_tick,
                time.process_time(),
                _cpu_s(control.pid),
                _cpu_s(view.pid),
            )
            client.wait(timeout=60)
        finally:
            if client is not None and client.poll() is None:
                client.terminate()
                client.wait(timeout=30)
            if view is not None:
                view.stop()
            daemon.request_stop()
            thread.join(timeout=30)
            control.stop()
    _, rows = read_telemetry(tmp / "run.tlm")
    transitions = rig.supervisor.summary(daemon.started_ns)

    def safe(a: int, b: int) -> list[str]:
        return [t["cause"] for t in transitions if t["to"] == "SAFE" and a <= t["tick"] <= b]

    quiet, streaming = window(rows, q0, q1), window(rows, s0, s1)
    extra_cpu = (cpu_s1 - cpu_s0) / max(1, s1 - s0) - (cpu_q1 - cpu_q0) / max(1, q1 - q0)
    return {
        "seconds": seconds,
        "interval_s": interval_s,
        "bare": {k: bare["lateness_us"][k] for k in ("p50", "p99", "max")}
        | {"misses": bare["missed_deadlines"]},
        "quiet": {
            **quiet,
            "safe": safe(q0, q1),
            "daemon_cpu_s": round(cpu_q1 - cpu_q0, 2),
            "control_cpu_s": round(ctl_q1 - ctl_q0, 2),
        },
        "streaming": {
            **streaming,
            "safe": safe(s0, s1),
            "daemon_cpu_s": round(cpu_s1 - cpu_s0, 2),
            "control_cpu_s": round(ctl_s1 - ctl_s0, 2),
            "view_cpu_s": round(view_s1 - view_s0, 2),
        },
        "daemon_extra_cpu_per_tick_us": round(1e6 * extra_cpu, 1),
        "view_cpu_per_row_us": round(1e6 * (view_s1 - view_s0) / max(1, ws["rows"]), 1),
        "websocket": ws,
        "machine": machine(),
    }


def _wait_running(rig: Any, address: str) -> None:
    """Re-arm after a SAFE (a stall of a shared machine now and then); every SAFE is still reported."""
    from spinal.firmware_host.control.protocol import ControlClient

    end = time.monotonic() + 30.0
    while rig.supervisor.state.name != "RUNNING" and time.monotonic() < end:
        if rig.supervisor.state.name in ("SAFE", "IDLE"):
            with ControlClient(address, token=TOKEN, timeout=30.0) as c:
                c.call("arm")
        time.sleep(0.2)


def report(f: dict[str, Any]) -> str:
    lines = [
        f"live view cost, {f['seconds']:g} s a stretch, rows every {f['interval_s']:g} s ({f['machine']})"
    ]
    lines.append("stretch     lateness p50 / p99 / max µs   misses   tick cost p50 / p99 µs   SAFE")
    b = f["bare"]
    lines.append(f"bare        {b['p50']:>8} / {b['p99']:>6} / {b['max']:>8}   {b['misses']:>6}")
    for name in ("quiet", "streaming"):
        s = f[name]
        lines.append(
            f"{name:<11} {s['lateness_p50_us']:>8} / {s['lateness_p99_us']:>6} / {s['lateness_max_us']:>8}   "
            f"{s['misses']:>6}   {s['tick_cost_p50_us']:>8} / {s['tick_cost_p99_us']:>8}       "
            f"{'; '.join(s['safe']) or 'none'}"
        )
    ws = f["websocket"]
    lines.append(
        f"streaming: daemon process +{f['daemon_extra_cpu_per_tick_us']} µs CPU a tick; view process "
        f"{f['streaming']['view_cpu_s']} s CPU ({f['view_cpu_per_row_us']} µs a row); WebSocket "
        f"{ws['bytes_per_s']} B/s, {ws['messages_per_s']} messages/s on {ws['channels']} channels"
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--seconds", type=float, default=60.0, help="seconds per stretch (bare, quiet, streaming)"
    )
    ap.add_argument("--interval", type=float, default=0.05, help="the view's seconds between rows")
    ap.add_argument("--client", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        client_main(args.client, args.seconds)
        return
    with tempfile.TemporaryDirectory() as tmp:
        figures = run(args.seconds, args.interval, Path(tmp))
    print(report(figures), file=sys.stderr)
    emit("live_view", figures)


if __name__ == "__main__":
    main()
