"""`make mutation`: mutmut 3 over the safety modules of bench/mutation/modules.toml, one module at a time.

mutmut copies the sources into mutants/ and names each mutant by its file's path, which must then be
the module's import name; this repository maps its layer folders onto `spinal.*` (setup.py's
package_dir), so each module runs in a staging tree laid out as the installed package
(build/mutation/<module>/spinal/<layer>/...), with the tests and configs beside it. Each mutant runs
only the tests (of the module's files) that call the function it changed, with Hypothesis on the
derandomized "ci" profile. Prints the score, every survivor's diff, and the time each module took.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONFIG = Path(__file__).with_name("modules.toml")
STAGE = ROOT / "build" / "mutation"
LAYERS = ("rt", "firmware_host", "policies", "device_sim", "tools")
COPIED = ("tests", "configs", "docs", "README.md", "LICENSE")
KILLED = {1, 3, 36, -24, 24, 152, 255, -9, -11, 37}  # a failing test, a timeout, a crash
SURVIVED = {0: "survived", 33: "no test reaches it", 5: "no test reaches it", None: "not run (budget)"}


@dataclass
class Module:
    name: str
    paths: list[str]
    tests: list[str]
    budget_s: float
    later: bool


def modules() -> dict[str, Module]:
    table = tomllib.loads(CONFIG.read_text())
    return {
        name: Module(name, v["paths"], v["tests"], float(v.get("budget_s", 1800)), bool(v.get("later")))
        for name, v in table.items()
    }


def package_path(path: str) -> str:
    """A repository path as it lies in the package: firmware_host/x.py -> spinal/firmware_host/x.py."""
    return path if path.startswith("spinal/") else f"spinal/{path}"


def stage(module: Module) -> Path:
    """A fresh tree in which `spinal` is a plain package, with mutmut's config for this module."""
    where = STAGE / module.name
    shutil.rmtree(where, ignore_errors=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    # spinal/ links each layer folder (spinal/rt -> ../rt): the layers are copied as folders below.
    top = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", *LAYERS)
    shutil.copytree(ROOT / "spinal", where / "spinal", ignore=top)
    for layer in LAYERS:
        shutil.copytree(ROOT / layer, where / "spinal" / layer, ignore=ignore)
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, where / name, ignore=ignore)
        elif src.exists():
            shutil.copy2(src, where / name)
    only_paths = [package_path(p) for p in module.paths]
    also = ["spinal", "mutation_fastest_first.py", *(n for n in COPIED if (ROOT / n).exists())]
    tests = [t for t in module.tests if (ROOT / t.split("::")[0]).exists()]
    pyproject = (ROOT / "pyproject.toml").read_text()
    pyproject += "\n[tool.mutmut]\n" + "\n".join(
        [
            # Only the mutated files are mutmut's sources; the rest of the package is copied beside them.
            f"source_paths = {json.dumps(only_paths)}",
            f"also_copy = {json.dumps(also)}",
            f"pytest_add_cli_args_test_selection = {json.dumps(tests)}",
            'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-p", "mutation_fastest_first"]',
            "use_git_change_detection = false",
            "timeout_multiplier = 3.0",  # CPU seconds: (tests + 1 s) × 3 × 2 (mutmut doubles it)
        ]
    )
    (where / "pyproject.toml").write_text(pyproject + "\n")
    shutil.copy2(Path(__file__).with_name("fastest_first.py"), where / "mutation_fastest_first.py")
    return where


def results(where: Path) -> dict[str, int | None]:
    """mutant name -> mutmut's exit code for it, from the meta files mutmut leaves in mutants/."""
    out: dict[str, int | None] = {}
    for meta in sorted((where / "mutants").rglob("*.meta")):
        out.update(json.loads(meta.read_text())["exit_code_by_key"])
    return out


# One process for every survivor's diff (`mutmut show` would start one each).
_DIFFS = """
import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
print(json.dumps({name: get_diff_for_mutant(name) for name in json.load(sys.stdin)}))
"""


def diffs(where: Path, names: list[str], env: dict[str, str]) -> dict[str, str]:
    if not names:
        return {}
    done = subprocess.run(
        [sys.executable, "-c", _DIFFS],
        cwd=where,
        env=env,
        input=json.dumps(names),
        capture_output=True,
        text=True,
        timeout=600,
    )
    return json.loads(done.stdout) if done.returncode == 0 else dict.fromkeys(names, done.stderr[-500:])


def restage_tests(module: Module) -> Path | None:
    """The last run's tree with today's tests, if its test files are still the module's (else None:
    mutmut would start over anyway). New tests in those files get mutmut's stats incrementally."""
    where = STAGE / module.name
    pyproject = where / "pyproject.toml"
    tests = [t for t in module.tests if (ROOT / t.split("::")[0]).exists()]
    written = pyproject.read_text() if pyproject.exists() else ""
    if not (where / "mutants").is_dir() or f"_test_selection = {json.dumps(tests)}" not in written:
        return None
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    for name in ("tests", "configs"):
        shutil.copytree(ROOT / name, where / name, ignore=ignore, dirs_exist_ok=True)
    return where


def run(
    module: Module, max_children: int, survivors_only: bool = False, checked_only: bool = False
) -> dict[str, object]:
    again = restage_tests(module) if survivors_only else None
    where = again or stage(module)
    env = {
        **os.environ,
        "HYPOTHESIS_PROFILE": "ci",
        # Subprocesses the tests start (the control process, the CLI) import the mutants too.
        "PYTHONPATH": str(where / "mutants"),
    }
    # It must exist before Python starts: a missing folder on the path is cached as having nothing.
    (where / "mutants").mkdir(exist_ok=again is not None)
    skip = KILLED | ({None} if checked_only else set())  # None: a mutant the last run did not reach
    names = sorted(k for k, c in results(where).items() if c not in skip) if again else []
    mutmut = str(Path(sys.executable).with_name("mutmut"))
    started = time.monotonic()
    log = where / "mutmut.log"
    with log.open("w") as out:
        try:
            rc = subprocess.run(
                [mutmut, "run", "--max-children", str(max_children), *names],
                cwd=where,
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                timeout=module.budget_s,
            ).returncode
        except subprocess.TimeoutExpired:
            rc = None
    wall_s = time.monotonic() - started
    codes = results(where)
    killed = sorted(k for k, c in codes.items() if c in KILLED)
    survivors = {k: SURVIVED.get(c, f"exit {c}") for k, c in codes.items() if c not in KILLED}
    diff = diffs(where, sorted(survivors), env)
    return {
        "module": module.name,
        "rerun_of": len(names),  # 0: a whole run; otherwise how many survivors were run again
        "rc": rc,
        "wall_s": round(wall_s, 1),
        "total": len(codes),
        "killed": len(killed),
        "survivors": {k: {"why": why, "diff": diff.get(k, "")} for k, why in sorted(survivors.items())},
        "log": str(log),
    }


def report(result: dict[str, object]) -> None:
    total, killed = int(result["total"]), int(result["killed"])  # type: ignore[arg-type]
    score = 100.0 * killed / total if total else 0.0
    rc = result["rc"]
    ended = "budget spent" if rc is None else f"mutmut rc {rc}"
    if result["rerun_of"]:
        ended += f"; a rerun of the last run's {result['rerun_of']} survivors"
    print(f"{result['module']}: {killed}/{total} killed ({score:.1f} %) in {result['wall_s']} s ({ended})")
    for name, s in result["survivors"].items():  # type: ignore[union-attr]
        print(f"  {s['why']}: {name}")
        for line in s["diff"].splitlines():
            if line.startswith(("+", "-")) and not line.startswith(("+++", "---")):
                print(f"      {line}")


def main(argv: list[str] | None = None) -> int:
    known = modules()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"default: all not marked later: {' '.join(known)}")
    parser.add_argument("--max-children", type=int, default=1, help="mutants run at once (default 1)")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--budget-s", type=float, help="bound each module's run (default: its budget_s)")
    parser.add_argument(
        "--survivors",
        action="store_true",
        help="rerun only the last run's survivors against today's tests (same test files)",
    )
    parser.add_argument(
        "--checked-only",
        action="store_true",
        help="with --survivors: only the mutants the last run checked (not those its budget left unrun)",
    )
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in known]
    if unknown:
        parser.error(f"unknown module {unknown[0]!r}; known: {', '.join(known)}")
    chosen = [known[n] for n in args.names] or [m for m in known.values() if not m.later]
    out = []
    for module in chosen:
        if args.budget_s:
            module.budget_s = args.budget_s
        result = run(module, args.max_children, args.survivors, args.checked_only)
        report(result)
        out.append(result)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    total = sum(int(r["total"]) for r in out)  # type: ignore[arg-type]
    killed = sum(int(r["killed"]) for r in out)  # type: ignore[arg-type]
    if total:
        print(f"all: {killed}/{total} killed ({100.0 * killed / total:.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
