"""Real-time finger runs while another job keeps a CPU busy, with and without `[process]` CPU pinning:
how many latch SAFE, and the wake lateness and misses of each, next to a bare loop on the same clock in
the same run (so a stall of the machine shows). The other job is `python -c 'while True: pass'`,
unpinned, as an ordinary job a lab might run beside the rig. Pinned: the loop on the last CPU this
process may use, the emulator on the others (`cpu_affinity`, `emulator_cpu_affinity`).
    .venv/bin/python -m bench.affinity_runs [--runs 5] [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from bench.common import FINGER, emit, finger_config, machine
from bench.loop_timing import bare_loop
from spinal.rt import strict_json

ROOT = Path(__file__).resolve().parents[1]


def _toml_table(name: str, table: dict[str, Any]) -> str:
    # JSON's numbers, booleans, strings and lists of ints are TOML's.
    return f"[{name}]\n" + "".join(f"{k} = {strict_json.dumps(v)}\n" for k, v in table.items()) + "\n"


def config(folder: Path, pinned: bool) -> Path:
    """The shipped finger config by include, its [loop] and [process], pinned or not."""
    raw = tomllib.loads(FINGER.read_text())
    process = dict(raw.get("process", {}))
    if pinned:
        cpus = sorted(os.sched_getaffinity(0))
        process["cpu_affinity"] = [cpus[-1]]
        process["emulator_cpu_affinity"] = cpus[:-1]
    path = folder / ("pinned.toml" if pinned else "unpinned.toml")
    path.write_text(
        f'[rigs.finger]\ninclude = "{FINGER}"\n\n'
        + _toml_table("loop", raw["loop"])
        + _toml_table("process", process)
    )
    return path


def one_run(cfg: Path, seconds: float) -> dict[str, Any]:
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "spinal",
                "run",
                str(cfg),
                "--duration",
                str(seconds),
                "--json",
                "--no-control",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=seconds + 120,
        )
    finally:
        busy.kill()
        busy.wait()
    summary = json.loads(out.stdout)
    rig = next(iter(summary["rigs"].values()))
    return {
        "exit": out.returncode,
        "safe": [t["cause"] for t in rig["safety_transitions"] if t["to"] == "SAFE"],
        "missed": summary["missed_deadlines"],
        "lateness_p99_us": summary["lateness_us"]["p99"],
        "lateness_max_us": summary["lateness_us"]["max"],
        "process": summary["process_described"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs per variant (default: 5)")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per run (default: 10.0)")
    args = ap.parse_args()
    bare = bare_loop(finger_config(), min(args.seconds, 5.0))
    figures: dict[str, Any] = {
        "machine": machine(),
        "cpus_allowed": sorted(os.sched_getaffinity(0)),
        "bare_loop_lateness_us": {k: bare["lateness_us"][k] for k in ("p99", "max")},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for pinned in (False, True):
            cfg = config(Path(tmp), pinned)
            runs = [one_run(cfg, args.seconds) for _ in range(args.runs)]
            figures["pinned" if pinned else "unpinned"] = {
                "runs": len(runs),
                "latched_safe": sum(bool(r["safe"]) for r in runs),
                "causes": sorted({c for r in runs for c in r["safe"]}),
                "missed": [r["missed"] for r in runs],
                "lateness_p99_us": [r["lateness_p99_us"] for r in runs],
                "lateness_max_us": [r["lateness_max_us"] for r in runs],
                "process": runs[-1]["process"],
            }
    emit("affinity_runs", figures)


if __name__ == "__main__":
    main()
