"""Upload → verify → store → activate of a 1 MB policy over loopback, timed end to end by a client in
its own process, while the daemon drives the emulated finger at 200 Hz in real time; and the loop's
wake lateness during the uploads against an equally long stretch without them, in one run.

Target (issue 3): under 1 s per upload, and no deadline missed because of it.
    .venv/bin/python -m bench.upload [--uploads 5] [--size 1000000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.common import ROOT, emit, finger_config, machine
from spinal.device_sim.inprocess import EmulatorThread
from spinal.firmware_host.config import ControlConfig
from spinal.firmware_host.control.process import ControlProcess
from spinal.firmware_host.daemon import Daemon, RunOptions
from spinal.firmware_host.policy_store import PolicyStore

TOKEN = "bench-token"
CLIENT = """
import json, sys, time
sys.path.insert(0, "tests")
from bundles import padded
from spinal.firmware_host.control.protocol import ControlClient
from spinal.tools.upload import upload_file
from pathlib import Path
address, n, size, tmp = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
files = []
for i in range(n):
    f = tmp / f"p{i}.spol"
    f.write_bytes(padded(size + 96 * i))
    files.append(f)
print(strict_json.dumps({"ready": True}), flush=True)
sys.stdin.readline()
for f in files:
    start = time.perf_counter()
    reply = upload_file(f, lambda: ControlClient(address, token=sys.argv[5]), activate=True)
    wall = time.perf_counter() - start
    print(strict_json.dumps({"wall_s": wall, "tick": reply["tick"], "bytes": f.stat().st_size}), flush=True)
    time.sleep(0.5)
"""


def window(rows: np.ndarray, first: int, last: int) -> dict:
    sel = rows[(rows["tick"] >= first) & (rows["tick"] <= last)]
    lat = sel["lateness_ns"] / 1000.0
    return {
        "ticks": len(sel),
        "lateness_p50_us": round(float(np.percentile(lat, 50)), 1),
        "lateness_p99_us": round(float(np.percentile(lat, 99)), 1),
        "lateness_max_us": round(float(lat.max()), 1),
        "misses": int(sel["missed"].sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uploads", type=int, default=5)
    ap.add_argument("--size", type=int, default=1_000_000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        ctl = ControlConfig(listen="127.0.0.1:0", token=TOKEN)
        cfg = replace(finger_config(), store_dir=tmp / "store", control=ctl)
        quiet_s = args.uploads * 0.5  # as long as the upload stretch (one upload every 0.5 s)
        control = ControlProcess.start(cfg)
        options = RunOptions(duration_s=0, telemetry_path=tmp / "t.tlm")
        daemon = Daemon(cfg, options, store=PolicyStore(tmp / "store"))
        control.attach(daemon)
        rig = daemon.rigs[0]
        emulator = EmulatorThread(cfg)
        thread = threading.Thread(target=daemon.run, daemon=True)
        thread.start()
        emulator.start()
        while rig.supervisor.state.name != "RUNNING":
            time.sleep(0.01)
        host, port = control.tcp_address  # type: ignore[misc]
        client = subprocess.Popen(
            [
                sys.executable,
                "-c",
                CLIENT,
                f"{host}:{port}",
                str(args.uploads),
                str(args.size),
                tmp_name,
                TOKEN,
            ],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert client.stdin is not None and client.stdout is not None
        json.loads(client.stdout.readline())
        quiet_first = rig.rig_tick
        time.sleep(quiet_s)
        quiet_last = rig.rig_tick
        client.stdin.write("go\n")
        client.stdin.flush()
        results = [json.loads(client.stdout.readline()) for _ in range(args.uploads)]
        busy_last = rig.rig_tick
        client.wait(timeout=30)
        daemon.request_stop()
        thread.join(timeout=10)
        control.stop()
        emulator.close()
        from spinal.rt.telemetry import read_telemetry

        _, rows = read_telemetry(tmp / "t.tlm")
    walls = [r["wall_s"] for r in results]
    quiet = window(rows, quiet_first, quiet_last)
    busy = window(rows, quiet_last + 1, busy_last)
    at_swap = rows[
        np.isin(rows["tick"], [t for r in results for t in (r["tick"] - 1, r["tick"], r["tick"] + 1)])
    ]
    emit(
        "upload",
        {
            "machine": machine(),
            "uploads": args.uploads,
            "bytes": results[0]["bytes"],
            "wall_s_median": round(float(np.median(walls)), 3),
            "wall_s_max": round(max(walls), 3),
            "target_wall_s": 1.0,
            "quiet": quiet,
            "during_uploads": busy,
            "p99_ratio_busy_over_quiet": round(busy["lateness_p99_us"] / quiet["lateness_p99_us"], 2)
            if quiet["lateness_p99_us"]
            else None,
            "misses_at_swap_ticks": int(at_swap["missed"].sum()),
            "swap_tick_exec_us_max": round(float(at_swap["exec_ns"].max()) / 1000.0, 1),
        },
    )


if __name__ == "__main__":
    main()
