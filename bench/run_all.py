"""Run every benchmark in bench/, one after the other; each prints one JSON line.

With `--quick` each runs for seconds (a check that every bench works on today's code, its figures
indicative only); without, with its defaults (the figures bench/RESULTS.md quotes; well over an
hour on 2 cores). `pi2_learned` replays a training run's policy: run_all trains a short PI² run into
a temporary folder first, or replays the folders given with `--pi2-run`.
    .venv/bin/python bench/run_all.py [--quick] [--only NAME ...] [--pi2-run DIR ...]
(or: make bench, make bench-quick)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRAINED = "{trained}"  # replaced by the training run folders

# module: (default arguments, quick arguments)
BENCHES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "loop_timing": ((), ("--seconds", "3")),
    "sensor_latency": ((), ("--quick",)),
    "lockstep_speed": ((), ("--quick",)),
    "telemetry_shas": ((), ("--quick",)),
    "tendon_scaling": ((), ("--quick",)),
    "timestep_check": ((), ("--quick",)),
    "upload": ((), ("--uploads", "2", "--size", "100000")),
    "control_attacks": ((), ("--duration", "2", "--attack", "big_frame")),
    "policy_overrun": ((), ("--duration", "1", "--attack", "onnx_one_node")),
    "synergy_step": ((), ("--quick",)),
    "fes_lockstep": ((), ("--seconds", "5", "--episodes", "2", "--repeats", "1")),
    "fes_loop_timing": ((), ("--seconds", "3")),
    "fes_onnx_step": ((), ("--calls", "200", "--batches", "3")),
    "fes_plant_speed": ((), ("--seconds", "3", "--repeats", "1")),
    "fes_serial_budget": ((), ("--seconds", "2")),
    "sciencemode4_codec": ((), ("--calls", "2000", "--batches", "3")),
    "dynamixel_bus_time": ((), ("--ticks", "500", "--repeats", "2")),
    "pi2_backends": ((), ("--trials", "2", "--backends", "local,process")),
    "pi2_learned": ((TRAINED,), (TRAINED,)),
    "pi2_synergy_loop": ((), ("--seconds", "2")),
    "ppo_vs_sb3": ((), ("--iterations", "2")),
    "fes_policies_backends": ((), ("--samples", "200", "--iterations", "2", "--backends", "local,process")),
    "fes_pipeline": ((), ("--quick",)),
    "fes_reproducibility": ((), ("--quick",)),
    "sarsa_lookups": ((), ("--seconds", "0.5")),
    "sarsa_schedule": ((), ("--seeds", "1", "--quick")),
    "soft_bus_time": ((), ("--seconds", "1")),
    "soft_identify": ((), ("--points", "4", "--stretches", "1")),
    "soft_lockstep_speed": ((), ("--seconds", "3", "--repeats", "1")),
    "soft_loop_timing": ((), ("--seconds", "3")),
    "soft_plant_speed": ((), ("--seconds", "2", "--sample", "40")),
    "soft_plant_stiffness": ((), ()),
    "affinity_runs": ((), ("--runs", "1", "--seconds", "2")),
    "live_view": ((), ("--seconds", "3")),
}


def train_pi2(out: Path, quick: bool) -> list[str]:
    """A short PI² run of experiment 2 (the switch) for pi2_learned to replay."""
    trials = "1" if quick else "10"
    subprocess.check_call(
        [
            sys.executable,
            "-m",
            "spinal",
            "train",
            "pi2",
            "--experiment",
            "2",
            "--trials",
            trials,
            "--rollouts",
            "2",
            "--eval-rollouts",
            "1",
            "--backend",
            "local",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
    )
    return [str(out)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="seconds per bench: checks they all run")
    ap.add_argument("--only", action="append", choices=sorted(BENCHES), help="run only these (repeatable)")
    ap.add_argument("--pi2-run", action="append", type=Path, help="training run folder for pi2_learned")
    args = ap.parse_args()
    failed: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, (full, quick) in BENCHES.items():
            if args.only and name not in args.only:
                continue
            argv = list(quick if args.quick else full)
            if TRAINED in argv:
                pi2 = args.pi2_run
                runs = [str(p) for p in pi2] if pi2 else train_pi2(Path(tmp) / "pi2", args.quick)
                i = argv.index(TRAINED)
                argv[i : i + 1] = runs
            print(f"# bench.{name} {' '.join(argv)}", flush=True)
            if subprocess.call([sys.executable, "-m", f"bench.{name}", *argv], cwd=ROOT) != 0:
                failed.append(name)
    if failed:
        print(f"# failed: {', '.join(failed)}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
