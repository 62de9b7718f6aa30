"""Every command in README.md and docs/*.md, run as a new user would (issue 17), so a documented command
can no longer break unnoticed.

The ```sh / ```bash / ```console blocks are parsed; every `spinal`, `make` and `python -m` line runs
in document order, from a scratch folder (so nothing leans on the repository being the working folder:
the shipped configs are named by absolute path, as a user elsewhere would), with short durations and
tiny training budgets from SUBSTITUTE. A line that cannot run here is in SKIP with its reason; a block
tagged `hardware` or `root` needs the lab's boards or sudo, so its `spinal` lines are only parsed by
the CLI. Every other line of a block must be run or skipped: a new command fails
test_every_documented_command_is_covered until it is one or the other."""

from __future__ import annotations

import json
import os
import re
import shlex
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from spinal.tools import cli

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT / ".venv" / "bin"
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LANGS = ("sh", "bash", "console")
TAG_REASONS = {"hardware": "needs the lab's boards", "root": "changes the machine (sudo)"}
POLICY = ROOT / "configs" / "policies" / "finger_demo_playback.spol"
PTY = "/dev/pts/N"  # the README's placeholder for the pty `sim serve --pty` announces


@dataclass(frozen=True)
class Command:
    doc: str
    line: int
    text: str  # without its comment
    tag: str  # what follows the language on the fence: "", "hardware", "root"

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def documented() -> list[Command]:
    """Every command line of every shell block, continuation lines joined, comments dropped."""
    out = []
    fence = re.compile(r"^( *)```(\w+)([^\n`]*)\n(.*?)^\1```", re.M | re.S)
    for path in DOCS:
        text = path.read_text()
        for m in fence.finditer(text):
            if m.group(2) not in LANGS:
                continue
            first = text.count("\n", 0, m.start(4)) + 1
            pending, start = "", 0
            for k, raw in enumerate(m.group(4).splitlines()):
                line = raw.strip()
                if m.group(2) == "console":
                    if not line.startswith("$ "):
                        continue  # output
                    line = line[2:]
                if not pending:
                    start = first + k
                if line.endswith("\\"):
                    pending += line[:-1] + " "
                    continue
                line = re.sub(r"(^|\s+)#.*$", "", pending + line).strip()
                pending = ""
                if line:
                    out.append(Command(str(path.relative_to(ROOT)), start, line, m.group(3).strip()))
    return out


ALL = documented()

# Lines that cannot run here, by their text, with the reason.
SKIP = {
    "make test": "runs this very suite (make -n test checks the target below)",
    "sudo ip link set can0 type can bitrate 1000000": "needs root and a CAN adapter",
}

# What runs instead of a documented line: shorter, smaller, placeholders filled. `{tmp}` is the scratch
# folder, `{pty}` a fresh `sim serve finger --pty`, `{sha}` the uploaded policy's SHA-256, `{target}`
# a memory entry of `identify soft`. A line may become several commands.
RT = "--no-control --store {tmp}/store"  # real time: no control port to collide with, a store of its own
FES_SMALL = "--subject 1 --samples 200 --epochs 1 --step-repetitions 1"
PI2_SMALL = "--trials 2 --rollouts 2 --eval-rollouts 1 --backend local"
SOFT_EVAL_SMALL = "--targets 1 --repeats 1 --pairs 0 --episodes 30 --no-position-only --quiet"
CONTROL_OPS = ("list", "shadow {sha}", "shadow off", "activate {sha}", "rollback", "disarm", "arm", "estop")


def shorter(line: str, seconds: float, extra: str = "") -> list[str]:
    """The line with `--duration` cut to `seconds` and `extra` options appended."""
    return [f"{re.sub(r'--duration [0-9.]+', f'--duration {seconds:g}', line)} {extra}".strip()]


def plus(line: str, extra: str) -> list[str]:
    return [f"{line} {extra}"]


RUN_10 = "spinal run configs/finger.toml --duration 10"
PTY_RUN = f"spinal run configs/finger.toml --no-emulator --can slcan:{PTY}"
FES_PAGE_PPO = "spinal train ppo --seed S --backend local --surrogates out/fes-S --out out/fes-S/policies"
FES_PAGE_EVAL = (
    "spinal evaluate fes --seed S --policies out/fes-S/policies --surrogates out/fes-S"
    " --out out/fes-S/evaluation --record docs/data/fes/seedS.json"
)
FES_FROM = "spinal evaluate fes --from docs/data/fes --doc docs/results-fes.md --images docs/img"
CONTROL = (
    "spinal control list | arm | disarm | estop | rollback | activate SHA | shadow SHA|off"
    " --config configs/finger.toml"
)
SUBSTITUTE: dict[str, list[str]] = {
    "make run": [
        "make -n -C {root} run",
        "mkdir -p out",
        *shorter(
            f"{RUN_10} --telemetry out/finger.tlm --plot out/finger.png --can-log out/finger.log", 1, RT
        ),
    ],
    "spinal run configs/finger.toml --lockstep --duration 10 --json": shorter(
        "spinal run configs/finger.toml --lockstep --duration 10 --json", 1
    ),
    RUN_10: shorter(RUN_10, 1, RT),
    "spinal sim serve finger --pty": plus("spinal sim serve finger --pty", "--duration 2"),
    PTY_RUN: plus(PTY_RUN.replace(PTY, "{pty}"), f"--duration 1 {RT}"),
    "spinal run configs/fes.toml --lockstep --duration 10": [
        "spinal run configs/fes.toml --lockstep --duration 2"
    ],
    "spinal run configs/finger_fes.toml --duration 10": shorter(
        "spinal run configs/finger_fes.toml --duration 10", 1, RT
    ),
    "spinal run configs/soft.toml --lockstep --duration 10": [
        "spinal run configs/soft.toml --lockstep --duration 2"
    ],
    "spinal run configs/hand.toml --lockstep --duration 4": [
        "spinal run configs/hand.toml --lockstep --duration 1"
    ],
    "spinal sim serve fes --pty": plus("spinal sim serve fes --pty", "--duration 2"),
    "spinal train pi2 --experiment 2 --seed 1": plus("spinal train pi2 --experiment 2 --seed 1", PI2_SMALL),
    "spinal train pi2-dmp --task 2 --space synergy": plus(
        "spinal train pi2-dmp --task 2 --space synergy", PI2_SMALL
    ),
    "spinal sysid fes --subject 1": [f"spinal sysid fes {FES_SMALL}"],
    "spinal train ppo --task s1-high": plus(
        "spinal train ppo --task s1-high", "--iterations 1 --backend local"
    ),
    "spinal evaluate fes": plus("spinal evaluate fes", "--repetitions 2"),
    # MuJoCo alone and a 2^6 grid: the daemon's path is walked by evaluate soft below
    "spinal identify soft": plus("spinal identify soft", "--source plant --levels 2 --quiet"),
    "spinal train sarsa --target X,Y,Z --stiffness S": ["spinal train sarsa {target} --episodes 30 --quiet"],
    "spinal evaluate soft": plus("spinal evaluate soft", SOFT_EVAL_SMALL),
    # vcan0 needs root (the README says how): the same replay onto python-can's virtual bus
    "python -m can.player -i socketcan -c vcan0 out/finger.log": [
        "python -m can.player -i virtual -c vcan0 out/finger.log"
    ],
    "spinal policy inspect FILE": ["cp {policy} FILE", "spinal policy inspect FILE"],
    "spinal policy verify FILE --config configs/finger.toml [--trust lab.key.pub]": [
        "spinal policy verify FILE --config configs/finger.toml"
    ],
    "spinal policy sign FILE --key lab.key": [
        "spinal policy sign FILE --key lab.key",
        "spinal policy verify FILE --config configs/finger.toml --trust lab.key.pub",
    ],
    "spinal upload FILE --config configs/finger.toml --activate": [
        "spinal upload FILE --config {live} --activate"
    ],
    "spinal status --config configs/finger.toml": ["spinal status --config {live} --once --json"],
    CONTROL: [f"spinal control {op} --config {{live}}" for op in CONTROL_OPS],
    # docs/results-fes.md: one seed's whole pipeline, at its smallest (S is the seed)
    "spinal sysid fes --seed S --out out/fes-S": [f"spinal sysid fes --seed 0 --out out/fes-0 {FES_SMALL}"],
    FES_PAGE_PPO: [
        "spinal train ppo --seed 0 --backend local --surrogates out/fes-0 --out out/fes-0/policies"
        " --subject 1 --iterations 1"
    ],
    "spinal tune pid --seed S --steps out/fes-S --out out/fes-S/policies": [
        "spinal tune pid --seed 0 --steps out/fes-0 --out out/fes-0/policies --subject 1"
    ],
    FES_PAGE_EVAL: [
        "spinal evaluate fes --seed 0 --policies out/fes-0/policies --surrogates out/fes-0"
        " --out out/fes-0/evaluation --record {tmp}/seed0.json --subject 1 --repetitions 2"
    ],
    # pages from the committed records: written into the scratch folder, never over the repository's
    FES_FROM: [
        "spinal evaluate fes --from {root}/docs/data/fes --doc {tmp}/page/results-fes.md"
        " --images {tmp}/page/img"
    ],
    "spinal evaluate soft --from docs/data/soft": [
        "spinal evaluate soft --from {root}/docs/data/soft --page {tmp}/page/results-soft.md"
        " --img {tmp}/page/img"
    ],
    "spinal report papers": ["spinal report papers --out {tmp}/papers"],
    "python -m bench.live_view --seconds 60": ["cd {root} && python -m bench.live_view --seconds 3"],
    "spinal run examples/pendulum/pendulum.toml --duration 2": [
        "spinal run {root}/examples/pendulum/pendulum.toml --duration 2 " + RT
    ],
}

# Lines documented before what they need has landed (none today).
XFAIL: dict[str, str] = {}


def normal(text: str) -> str:
    """The line as the tables key it: `.venv/bin/` dropped, spaces collapsed."""
    return " ".join(text.replace(".venv/bin/", "").split())


RUN = [c for c in ALL if not c.tag]
PARSE_ONLY = [c for c in ALL if c.tag]


def test_every_documented_command_is_covered() -> None:
    unknown_tags = {c.tag for c in ALL} - {"", *TAG_REASONS}
    assert not unknown_tags, f"fence tags without a reason in TAG_REASONS: {unknown_tags}"
    assert len(RUN) > 40, "the parser found too few commands"
    for c in RUN:
        key = normal(c.text)
        word = key.split()[0]
        assert word in ("spinal", "make", "python") or key in SKIP, (
            f"{c.id}: {c.text!r} neither runs nor is skipped"
        )
        assert not (key in SKIP and key in SUBSTITUTE), key
    keys = {normal(c.text) for c in RUN}
    stale = (set(SUBSTITUTE) | set(SKIP) | set(XFAIL)) - keys - {normal(c.text) for c in PARSE_ONLY}
    assert not stale, f"table entries for lines no doc has: {stale}"


@pytest.mark.parametrize("command", PARSE_ONLY, ids=[c.id for c in PARSE_ONLY])
def test_hardware_lines_parse(command: Command) -> None:
    """A `spinal` line that needs boards or root still names real subcommands and options."""
    argv = shlex.split(normal(command.text))
    if argv[0] != "spinal":
        pytest.skip(f"{command.tag}: {TAG_REASONS[command.tag]} ({argv[0]})")
    args = cli.build_parser().parse_args(argv[1:])
    assert callable(getattr(args, "func", None)), command.text


# The finger's timing limits widened for the live daemon (tests/test_bench_slcan.py's BENCH_TIMING): the
# commands are under test here, not a loaded machine's stalls, which the supervisor rightly answers.
LIVE_TIMING = {
    "max_consecutive_misses": "1000",
    "encoder_max_age_periods": "20.0",
    "heartbeat_timeout_s": "1.0",
    "watchdog_timeout_s": "0.5",
    "arming_timeout_s": "10.0",
}


class Scratch:
    """The folder a new user works in, and the processes the commands need (a live daemon, a pty)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen[str]] = []
        self.live_config: Path | None = None
        self.sha = ""

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
        env["COLUMNS"] = "200"
        return env

    def serve_pty(self) -> str:
        proc = self._start(["spinal", "sim", "serve", "finger", "--pty", "--duration", "120"])
        assert proc.stdout is not None
        return str(json.loads(proc.stdout.readline())["pty"])

    def live(self) -> Path:
        """A real-time finger daemon with a control channel on a free port and its own socket and store."""
        if self.live_config is not None:
            return self.live_config
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        text = (ROOT / "configs" / "finger.toml").read_text()
        text = re.sub(r'^file = "[^"]*"', f'file = "{POLICY}"', text, flags=re.M)
        text = re.sub(r'^listen = "[^"]*"', f'listen = "127.0.0.1:{port}"', text, flags=re.M)
        text = re.sub(r'^unix_socket = "[^"]*"', 'unix_socket = "live.sock"', text, flags=re.M)
        text = re.sub(r'^token_file = "[^"]*"', 'token_file = "live.token"', text, flags=re.M)
        text = re.sub(r'^dir = "[^"]*"', 'dir = "live-store"', text, flags=re.M)
        for key, value in LIVE_TIMING.items():
            text = re.sub(rf"^{key} = [^#\n]*", f"{key} = {value} ", text, flags=re.M)
        path = self.tmp / "live" / "finger.toml"
        path.parent.mkdir(exist_ok=True)
        path.write_text(text)
        self._start(["spinal", "run", str(path), "--duration", "0"])
        deadline = time.monotonic() + 120
        while not (path.parent / "live.token").exists() or not (path.parent / "live.sock").exists():
            assert time.monotonic() < deadline, "the live daemon did not come up"
            assert self.procs[-1].poll() is None, self.procs[-1].communicate()[1][-2000:]
            time.sleep(0.2)
        self.live_config = path
        return path

    def active_sha(self) -> str:
        """The live daemon's active policy, as `control list` prints it."""
        out = subprocess.run(
            f"spinal control list --config {self.live()}", shell=True, cwd=self.tmp, env=self.env(),
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        active = json.loads(out.stdout)["active"]
        return str(active["sha256"] if isinstance(active, dict) else active)

    def target(self) -> str:
        """A reachable target of the memory `identify soft` wrote: an entry other than the start."""
        from spinal.tools.evaluate.soft import start_entry
        from spinal.tools.identify.soft_memory import Memory

        memory = Memory.load(self.tmp / "out" / "soft" / "memory.json")
        start = start_entry(memory)
        tips, stiffness = memory.flat_tip(), memory.flat_stiffness()
        k = next(k for k in range(memory.size) if k != start and abs(tips[k] - tips[start]).max() > 5.0)
        x, y, z = (float(v) for v in tips[k])
        return f"--target={x:.3f},{y:.3f},{z:.3f} --stiffness {float(stiffness[k]):.4f}"

    def _start(self, argv: list[str]) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            argv, cwd=self.tmp, env=self.env(), text=True,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            proc.terminate()
        for proc in self.procs:
            try:
                proc.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()

    def expand(self, template: str) -> str:
        fields = {"tmp": str(self.tmp), "root": str(ROOT), "policy": str(POLICY)}
        if "{pty}" in template:
            fields["pty"] = self.serve_pty()
        if "{live}" in template:
            fields["live"] = str(self.live())
        if "{sha}" in template:
            fields["sha"] = self.sha
        if "{target}" in template:
            fields["target"] = self.target()
        line = template.format(**fields)
        # the shipped configs by absolute path: the scratch folder has none, as a user's folder has none
        return re.sub(r"(?<![\w/.])(configs|examples)/", rf"{ROOT}/\1/", line)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Scratch]:
    s = Scratch(tmp_path_factory.mktemp("newuser"))
    yield s
    s.close()


REAL_TIME = re.compile(r"^spinal run (?!.*--lockstep)")


def strict(text: str) -> object:
    def refuse(name: str) -> object:
        raise ValueError(f"bare {name} in JSON")

    return json.loads(text, parse_constant=refuse)


def _param(c: Command) -> object:
    reason = XFAIL.get(normal(c.text))
    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
    return pytest.param(c, id=c.id, marks=marks)


@pytest.mark.parametrize("command", [_param(c) for c in RUN])
def test_documented_command_runs(command: Command, scratch: Scratch) -> None:
    key = normal(command.text)
    if key in SKIP:
        pytest.skip(SKIP[key])
    for template in SUBSTITUTE.get(key, [key]):
        line = scratch.expand(template)
        out = subprocess.run(
            line, shell=True, cwd=scratch.tmp, env=scratch.env(), capture_output=True, text=True, timeout=600
        )
        said = f"{command.id}: {line}\nrc {out.returncode}\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
        assert "Traceback" not in out.stderr, said
        # A real-time run on this loaded machine may latch SAFE (exit 3): the supervisor working.
        ok = (0, 3) if REAL_TIME.match(template) else (0,)
        assert out.returncode in ok, said
        if "--json" in line.split():
            for doc in out.stdout.strip().splitlines()[-1:]:
                strict(doc)
        if line.startswith("spinal upload"):
            scratch.sha = scratch.active_sha()
    if key in CHECKS:
        CHECKS[key](scratch, out.stdout)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fes_chain_evaluated_what_it_made(scratch: Scratch) -> None:
    """README: sysid fes --subject 1, train ppo --task s1-high, tune pid --subject 1, then evaluate fes
    evaluates the three policies there are (s1-high RL and PID, s1-low PID), in strict JSON, files 0644."""
    evaluation = scratch.tmp / "out" / "fes" / "evaluation"
    summary = strict((evaluation / "summary.json").read_text())
    assert isinstance(summary, dict)
    done = {(row["task"], row["controller"]) for row in summary["per_task"]}
    assert done == {("s1-high", "RL"), ("s1-high", "PID"), ("s1-low", "PID")}, done
    strict((evaluation / "trials.json").read_text())
    for path in (scratch.tmp / "out" / "fes" / "policies").iterdir():
        assert path.stat().st_mode & 0o777 == 0o644 & ~_umask(), path


def training_logged_its_progress(scratch: Scratch) -> None:
    """Trainers leave their progress in a log file beside their results, not only on a terminal."""
    pi2 = (scratch.tmp / "out" / "train" / "pi2" / "progress.log").read_text()
    assert re.search(r"2/2 trials, .* trials/s, .*done; cost ", pi2), pi2
    ppo = (scratch.tmp / "out" / "fes" / "policies" / "progress.log").read_text()
    assert "PPO on local" in ppo and "1/1" in ppo, ppo


def soft_evaluation_printed_a_table(scratch: Scratch, stdout: str) -> None:
    lines = stdout.strip().splitlines()
    header = next(k for k, line in enumerate(lines) if line.startswith("target  variant"))
    assert len(lines) > header + 1 and not any(line.lstrip().startswith("{") for line in lines), stdout


# What a line's output must show besides a clean exit (each gets the scratch folder and the last stdout).
CHECKS = {
    "spinal evaluate fes": lambda s, _: fes_chain_evaluated_what_it_made(s),
    "spinal train ppo --task s1-high": lambda s, _: training_logged_its_progress(s),
    "spinal evaluate soft": soft_evaluation_printed_a_table,
}


def test_make_targets_exist() -> None:
    """`make test` is not run (it is this suite); both README targets must still be there."""
    for target in ("run", "test"):
        out = subprocess.run(
            ["make", "-n", "-C", str(ROOT), target], capture_output=True, text=True, timeout=60
        )
        assert out.returncode == 0, out.stderr
        assert ("spinal run" if target == "run" else "pytest") in out.stdout, out.stdout
