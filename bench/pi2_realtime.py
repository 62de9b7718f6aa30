"""Every learned PI² policy file run in real time by `spinal run` against the emulator (its own process
behind SLCAN ptys, as a bench): whether the supervisor stayed out of SAFE, and if it did not, why.

Target (issue 15): no learned policy trips SAFE in a real-time replay. A SAFE the machine causes (a run of
deadline misses or a stale encoder on a loaded machine) says nothing about the policy, so such a run is
repeated, up to `--attempts` times; a SAFE for the policy's own reason (an excursion outside the window)
is the policy's and counts at once. Each replay also reports the largest tendon excursion while running
(over the whole run, the hold included, and over the policy's own 2 s) next to the same policy's largest in
its lockstep evaluations (2 s), and the switch travel or knob rotation.

    .venv/bin/python -m bench.pi2_realtime RUN_DIR [RUN_DIR ...] [--out FILE.json] [--attempts 4]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import emit, machine
from spinal.firmware_host.supervisor import RUNNING
from spinal.policies.bundle import unpack_bundle
from spinal.rt import strict_json
from spinal.rt.telemetry import read_telemetry

ROOT = Path(__file__).resolve().parents[1]
SPINAL = [sys.executable, "-m", "spinal"]
# What a loaded machine does to a real-time run, not the policy (the loop late, the emulator's process
# late with its frames, a board's watchdog expiring because the commands came late): SAFE for these
# causes is retried. An excursion, a bad output or any other axis error is the policy's.
MACHINE_CAUSES = (
    "consecutive deadline misses",
    "stale",
    "heartbeat lost",
    "never received",
    "encoder frozen",
    "WATCHDOG_TIMER_EXPIRED",
)
REPLAY_SEED = 7
HOLD_S = 0.8  # after the policy's 2 s: the schedule holds its last row, a DMP its goal


def machine_caused(safe: list[dict[str, Any]]) -> bool:
    """Whether a run's SAFE transitions all came from the machine's load, none from the policy."""
    return bool(safe) and all(any(c in t["cause"] for c in MACHINE_CAUSES) for t in safe)


def replay_config(policy: Path, task: dict[str, Any], folder: Path) -> Path:
    """The rig's daemon config with the policy file (and the task's emulator overrides) in place."""
    emulator = dict(task["emulator"])
    lines, section = [], ""
    for line in Path(task["config"]).read_text().splitlines():
        header = re.match(r"\s*\[([^\]]+)\]", line)
        if header:
            section = header.group(1)
            lines.append(line)
            if section == "emulator":
                lines += [f"{k} = {v}" for k, v in emulator.items()]
            continue
        key = line.split("=", 1)[0].strip()
        if section == "policy" and key == "file":
            line = f'file = "{policy.resolve()}"'
        elif section == "emulator" and key in emulator:
            continue
        lines.append(line)
    path = folder / "replay.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_once(policy: Path, task: dict[str, Any], ticks: int, folder: Path) -> dict[str, Any]:
    """One `spinal run` of the policy file: SAFE transitions, largest excursion, task headline."""
    config = replay_config(policy, task, folder)
    telemetry = folder / "replay.tlm"
    duration = 0.2 + 0.06 + ticks / 200.0 + HOLD_S
    out = subprocess.run(
        [
            *SPINAL,
            *("run", str(config), "--duration", f"{duration:.2f}", "--json", "--no-control"),
            *("--store", str(folder / "store"), "--telemetry", str(telemetry), "--seed", str(REPLAY_SEED)),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    if out.returncode not in (0, 3):
        return {"exit": out.returncode, "error": out.stderr.strip().splitlines()[-1:]}
    summary = json.loads(out.stdout)
    rig = next(iter(summary["rigs"].values()))
    safe = [t for t in rig["safety_transitions"] if t["to"] == "SAFE"]
    header, rows = read_telemetry(telemetry)
    names = [n for n, _ in header["meta"]["signals"]["observed"]]
    n = len([x for x in names if x.endswith(".length_m")])
    running = rows[rows["state"] == RUNNING]
    lengths = np.abs(running["observed"][:, :n])
    episode = lengths[:ticks]  # the policy's own 2 s, what its lockstep evaluations measure (not the hold)
    doc: dict[str, Any] = {
        "exit": out.returncode,
        "safe": [{"tick": t["tick"], "cause": t["cause"]} for t in safe],
        "machine_safe": machine_caused(safe),
        "running_ticks": len(running),
        "max_excursion_mm": round(1000.0 * float(lengths.max()), 2) if len(lengths) else None,
        "episode_max_excursion_mm": round(1000.0 * float(episode.max()), 2) if len(episode) else None,
        "lateness_p99_us": summary["lateness_us"].get("p99"),
        "missed_deadlines": summary["missed_deadlines"],
    }
    if "switch_m" in rows.dtype.names and task["task"] == "switch":
        x = running["switch_m"][:ticks]
        doc["travel_cm"] = round(100.0 * float(x[0] - x.min()), 3)
    elif "knob_rad" in rows.dtype.names:
        a = running["knob_rad"][:ticks]
        doc["rotation_deg"] = round(float(np.degrees(a.max() - a[0])), 3)
    return doc


def replay(policy: Path, attempts: int) -> dict[str, Any]:
    """A policy file's real-time runs until one is free of a machine-caused SAFE (or `attempts` ran)."""
    bundle = unpack_bundle(policy.read_bytes())
    provenance = bundle.manifest.provenance
    task = provenance["task"]
    tries = []
    with tempfile.TemporaryDirectory(prefix="pi2rt-") as tmp:
        for i in range(attempts):
            folder = Path(tmp) / str(i)
            folder.mkdir()
            tries.append(run_once(policy, task, int(task["ticks"]), folder))
            if not tries[-1].get("machine_safe"):
                break
    last = tries[-1]
    return {
        "file": policy.name,
        "policy": provenance.get("policy", ""),
        "attempts": len(tries),
        "machine_safe_attempts": sum(bool(t.get("machine_safe")) for t in tries),
        "safe": bool(last.get("safe")),
        "policy_safe": bool(last.get("safe")) and not last.get("machine_safe"),
        "last": last,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path, help="folders written by `spinal train`")
    ap.add_argument("--attempts", type=int, default=4, help="real-time runs per policy at most (default 4)")
    ap.add_argument("--out", type=Path, help="also write the figures to this JSON file")
    args = ap.parse_args()
    figures: dict[str, Any] = {"machine": machine(), "replay_seed": REPLAY_SEED, "runs": {}}
    for run_dir in args.runs:
        summary = json.loads((run_dir / "summary.json").read_text())
        best = next(c for c in summary["curve"] if c["trial"] == summary["best_trial"])
        row: dict[str, Any] = {
            "setup": summary["setup"],
            "seed": summary["seed"],
            "lockstep_max_excursion_mm": {
                "best": max(best["max_excursion_mm"]),
                "final": max(summary["curve"][-1]["max_excursion_mm"]),
            },
        }
        for which in ("policy", "final_policy"):
            row[which] = replay(run_dir / summary["files"][which], args.attempts)
        figures["runs"][run_dir.name] = row
    emit("pi2_realtime", figures)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        strict_json.write(args.out, figures)


if __name__ == "__main__":
    main()
