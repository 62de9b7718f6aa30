"""Which stages of the FES pipeline are bit-reproducible, on this machine and on another CPU.

One subject's slice of the pipeline (its acquisition, rate steps, surrogates, step probe, one task's PID
and PPO policy and that task's RL repetitions through the daemon) from one seed, four times, each in its
own process: twice as it is; once with numpy's, torch's, MKL's and OpenBLAS's kernels held to what an
AVX2 (x86-64-v3) machine runs, which is what moving the run to an older CPU does to the numerics; and
once on MKL's most conservative code path (`MKL_CBWR=COMPATIBLE`), standing for a CPU on which MKL picks
another path than here. Each stage's outputs are hashed and compared with the first run's.

    python -m bench.fes_reproducibility --out /tmp/fes-repro                # S2, s2-high, papers' budget
    python -m bench.fes_reproducibility --out /tmp/fes-repro --quick        # 500 samples, 3 iterations
    python -m bench.fes_reproducibility --out /tmp/fes-repro --json docs/data/fes/reproducibility.json

The JSON is what `docs/results-fes.md` quotes (`spinal evaluate fes --from` reads it beside the runs).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import emit, machine
from spinal.rt import strict_json

# What an AVX2 machine's libraries would pick: numpy's dispatch below X86_V4 (AVX-512), torch's ATen
# kernels at AVX2, MKL (torch's BLAS) and OpenBLAS (numpy's) at their AVX2 code paths.
PINS = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "OPENBLAS_CORETYPE": "Haswell",
}
VARIANTS = {
    "again": ("run again", {}),
    "avx2": ("AVX2 kernels", PINS),
    "mkl_compatible": ("MKL's compatible path", {"MKL_CBWR": "COMPATIBLE"}),
}
STAGES = {
    "acquisition (lockstep: MuJoCo, daemon, emulator)": ("s{n}/acquisition.npz", "s{n}/rate_step_{ch}.npz"),
    "step probe and its IV model": ("s{n}/step_{ch}.npz", "s{n}/step_{ch}.json"),
    "surrogate fit (torch)": ("s{n}/surrogate.msgpack",),
    "PID tuning (numpy, scipy)": ("policies/fes_pid_{task}.spol",),
    "PPO policy (torch, numpy)": ("policies/fes_ppo_{task}.spol",),
    "RL repetitions on the rig": ("evaluation/trials.json",),
}


def digest(path: Path) -> str:
    """SHA-256 of a file's content; of the arrays only for .npz (zip headers carry timestamps)."""
    h = hashlib.sha256()
    if path.suffix == ".npz":
        with np.load(path) as data:
            for k in sorted(data.files):
                h.update(k.encode())
                h.update(np.ascontiguousarray(data[k]).tobytes())
    elif path.name == "trials.json":
        trials = json.loads(path.read_text())
        h.update(strict_json.dumps([[t["phi"], t["codes"]] for t in trials]).encode())
    else:
        h.update(path.read_bytes())
    return h.hexdigest()


def one_run(
    out: Path, env: dict[str, str], subject: int, task: str, channel: str, quick: bool
) -> dict[str, Any]:
    config = str(Path(__file__).resolve().parents[1] / "configs" / "fes.toml")
    common = ["--seed", "0", "--config", config]
    budget = {
        "sysid": ["--samples", "500", "--epochs", "5", "--step-repetitions", "3"],
        "ppo": ["--iterations", "3"],
    }
    q = budget if quick else {"sysid": [], "ppo": []}
    commands = [
        ["sysid", "fes", *common, "--subject", str(subject), "--out", str(out), *q["sysid"]],
        ["train", "ppo", *common, "--task", task, "--backend", "local", "--surrogates", str(out),
         "--out", str(out / "policies"), *q["ppo"]],
        ["tune", "pid", *common, "--task", task, "--steps", str(out), "--out", str(out / "policies")],
        ["evaluate", "fes", *common, "--task", task, "--controller", "RL",
         "--policies", str(out / "policies"), "--surrogates", str(out), "--out", str(out / "evaluation")],
    ]  # fmt: skip
    for cmd in commands:
        done = subprocess.run(
            [sys.executable, "-m", "spinal", *cmd], capture_output=True, text=True, env={**os.environ, **env}
        )
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd[:2])} failed: {done.stderr.strip().splitlines()[-1:]}")
    hashes = {}
    for stage, patterns in STAGES.items():
        h = hashlib.sha256()
        for pattern in patterns:
            h.update(digest(out / pattern.format(n=subject, ch=channel, task=task)).encode())
        hashes[stage] = h.hexdigest()
    trials = json.loads((out / "evaluation" / "trials.json").read_text())
    e_abs = float(np.mean([t["e_abs_deg"] for t in trials]))
    return {"hashes": hashes, "e_abs_deg": e_abs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="working directory, three runs beneath it (default: temporary)")
    ap.add_argument("--quick", action="store_true", help="reduced budget: a check that it runs")
    ap.add_argument("--json", type=Path, help="also write the comparison here")
    args = ap.parse_args(argv)
    subject, task, channel = 2, "s2-high", "triceps"
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        runs = {"first": one_run(out / "first", {}, subject, task, channel, args.quick)}
        for name, (_, env) in VARIANTS.items():
            runs[name] = one_run(out / name, env, subject, task, channel, args.quick)
    identical = {
        stage: {k: runs[k]["hashes"][stage] == runs["first"]["hashes"][stage] for k in VARIANTS}
        for stage in STAGES
    }
    budget = "500 samples, 3 PPO iterations" if args.quick else "the papers' budget"
    doc = {
        "description": f"S{subject}'s slice of the pipeline ({task}, seed 0, {budget})",
        "task": task,
        "variants": {k: {"label": label, "env": env} for k, (label, env) in VARIANTS.items()},
        "identical": identical,
        "e_abs_deg": {k: round(v["e_abs_deg"], 4) for k, v in runs.items()},
    }
    for stage, v in identical.items():
        print(f"{stage:52s} " + "  ".join(f"{k} {'same' if v[k] else 'DIFFERENT'}" for k in VARIANTS))
    print("e_abs:", doc["e_abs_deg"])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        strict_json.write(args.json, doc, indent=2, sort_keys=True)
    emit("fes_reproducibility", {"machine": machine(), **doc})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
