"""The FES pipeline of seeds 003 and 004 for one seed, as `docs/results-fes.md` lists it, timed per stage:
`spinal sysid fes`, `spinal train ppo`, `spinal tune pid`, `spinal evaluate fes`, each its own process
(CPU time from the children's rusage), and the run's record with the costs in it.

    python -m bench.fes_pipeline --seed 0 --out out/fes-0 --record docs/data/fes/seed0.json
    python -m bench.fes_pipeline --seed 0 --out /tmp/fes-q --quick        # S6 only, tiny budgets

The full form is the papers' budget for all seven subjects (about 10 minutes of CPU); the machine may be
shared, so the wall times printed are pessimistic and the CPU times the figure to compare.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from spinal.tools.fes import record as fes_record

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "fes.toml")
QUICK = {
    "sysid": ["--subject", "6", "--samples", "200", "--epochs", "2", "--step-repetitions", "2"],
    "ppo": ["--subject", "6", "--iterations", "2"],
    "pid": ["--subject", "6"],
    "evaluate": ["--subject", "6", "--repetitions", "2"],
}


def stage(name: str, args: list[str]) -> dict[str, float]:
    """One `spinal` command in its own process; its wall and CPU seconds."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "spinal", *args], capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{name} failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1)}


def run(seed: int, out: Path, record: Path | None, quick: bool, config: str) -> dict[str, dict[str, float]]:
    q = QUICK if quick else {k: [] for k in QUICK}
    common = ["--seed", str(seed), "--config", config]
    policies, evaluation = out / "policies", out / "evaluation"
    commands = {
        "sysid": ["sysid", "fes", *common, "--out", str(out), *q["sysid"]],
        "ppo": ["train", "ppo", *common, "--backend", "local", "--surrogates", str(out),
                "--out", str(policies), *q["ppo"]],
        "pid": ["tune", "pid", *common, "--steps", str(out), "--out", str(policies), *q["pid"]],
        "evaluate": ["evaluate", "fes", *common, "--policies", str(policies), "--surrogates", str(out),
                     "--out", str(evaluation), *q["evaluate"]],
    }  # fmt: skip
    costs = {}
    for name, args in commands.items():
        costs[name] = stage(name, args)
        print(f"{name:9s} {costs[name]['cpu_s']:7.1f} s CPU  {costs[name]['wall_s']:7.1f} s wall", flush=True)
    doc = json.loads((evaluation / "run.json").read_text())
    doc["costs"] = costs
    print(f"record: {fes_record.write(record or evaluation / 'run.json', doc)}")
    return costs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="the run's working directory (default: a temporary one)")
    ap.add_argument("--record", type=Path, help="where the record goes (default OUT/evaluation/run.json)")
    ap.add_argument("--quick", action="store_true", help="S6 only, tiny budgets (a check that it runs)")
    ap.add_argument("--config", default=CONFIG)
    args = ap.parse_args(argv)
    from bench.common import emit, machine  # the CLI's; run() stands alone (the tests load this file)

    with tempfile.TemporaryDirectory() as tmp:
        costs = run(args.seed, args.out or Path(tmp), args.record, args.quick, args.config)
    emit("fes_pipeline", {"machine": machine(), "seed": args.seed, "quick": args.quick, "stages": costs})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
