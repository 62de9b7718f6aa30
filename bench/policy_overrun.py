"""Attacks on the loop by a policy and by the models uploaded to it (issue 14): the finger (200 Hz) and the
FES elbow (25 Hz) in one real-time loop, the boards in their own process behind SLCAN adapters and a
serial pty (as `spinal run` has them), each attack reported against a quiet stretch of the same run.

Policy attacks (the FES rig's policy, swapped in after the quiet stretch; the rig is re-armed whenever
it went SAFE, so the attack goes on for the whole stretch):
  onnx_1ms, onnx_10ms     a chain of matrix products taking about that long a step on this machine
  onnx_one_node           one 2048 × 2048 product (~17 GFLOP) in a single node: nothing cuts it short
  onnx_many_nodes         four 1024 × 1024 products (~8 GFLOP): abandoned between nodes at the deadline
  onnx_shadow             onnx_many_nodes as the FES rig's shadow beside a quick active policy
  python_5ms              a pure-Python policy burning 5 ms of CPU a step (it steps on the loop thread)
Every ONNX attack model is first loaded as an upload would be, and its refusal printed (the load-time
checks stop all but onnx_1ms here); the run then injects it past those checks, standing for a model that
is slow for reasons they cannot see. Upload attacks (through the control channel, to the verification
worker):
  upload_bomb             a 1 KB model asking for a 32768 × 32768 tensor, committed again and again
  upload_slow_verify      a 4000-node model that takes about a second to verify, again and again

Per attack: the finger's wake lateness p50/p99/max, misses and SAFEs in each stretch, the FES rig's
policy SAFEs (it is re-armed whenever it went SAFE, in both stretches: its repetitions end every 2 s) and
the time from a late step's start to its safe command (every brake on) on the exoskeleton's CAN bus,
the daemon's peak RSS, and an e-stop sent at the end of each stretch (in the attack stretch while a
late step is still running, where one is) to the finger's e-stop frames on the wire.
Targets: no policy, model or request costs the finger a deadline (misses and p99 as in the quiet
stretch); the safe command within two FES periods (80 ms); a stop on the wire within a finger period.

    .venv/bin/python -m bench.policy_overrun [--duration 5] [--attack NAME ...]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import itertools
import json
import resource
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import numpy as np
from onnx import TensorProto, helper, numpy_helper

from bench.common import ROOT, emit, machine
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.policy_loader import LoadedPolicy, PolicyRejected, load_policy
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex
from spinal.firmware_host.supervisor import SafetyState
from spinal.policies import onnx_check
from spinal.policies.contract import Contract
from spinal.policies.fes_signals import ACTIONS, OBSERVATIONS, RATE_HZ, RIG
from spinal.policies.onnx_policy import DiscreteStim, OnnxPayload, OnnxPolicy
from spinal.rt import strict_json
from spinal.rt.process import below_the_loop
from spinal.tools.export.onnx_export import fes_discrete_policy

BOTH = ROOT / "configs" / "finger_fes.toml"
TOKEN = "bench-token"
FES_PERIOD_S = 0.04
FINGER_PERIOD_S = 0.005
ATTACKS = (
    "onnx_1ms",
    "onnx_10ms",
    "onnx_one_node",
    "onnx_many_nodes",
    "onnx_shadow",
    "python_5ms",
    "upload_bomb",
    "upload_slow_verify",
)
CONTRACT = Contract(RIG, RATE_HZ, OBSERVATIONS, ACTIONS)
MEAN, STD = (120.0, 0.0, 0.0), (10.0, 60.0, 1500.0)
CURRENT, WIDTH = {"biceps": 8.0, "triceps": 9.0}, {"biceps": 250.0, "triceps": 350.0}


# -- the models ---------------------------------------------------------------------------------------


def _model(nodes: list[Any], inits: list[Any]) -> bytes:
    g = helper.make_graph(
        nodes,
        "attack",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 3])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, [1, 3])],
        inits,
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m.SerializeToString()


def _tail(last: str) -> tuple[list[Any], list[Any]]:
    """probabilities = ReduceMean(last) · 0 + (0.1, 0.8, 0.1): a biceps pulse every step."""
    nodes = [
        helper.make_node("ReduceMean", [last], ["z"], keepdims=1),
        helper.make_node("Mul", ["z", "zero"], ["z0"]),
        helper.make_node("Add", ["z0", "P"], ["probabilities"]),
    ]
    inits = [
        numpy_helper.from_array(np.zeros((1, 3), np.float32), "zero"),
        numpy_helper.from_array(np.array([[0.1, 0.8, 0.1]], np.float32), "P"),
    ]
    return nodes, inits


def chain(products: int, n: int) -> bytes:
    """`products` n × n products that depend on the observation: y₀ = W Σobs, yᵢ₊₁ = yᵢ W."""
    nodes = [
        helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=1),
        helper.make_node("Mul", ["W", "s"], ["y0"]),
    ]
    nodes += [helper.make_node("MatMul", [f"y{i}", "W"], [f"y{i + 1}"]) for i in range(products)]
    tail, inits = _tail(f"y{products}")
    return _model(nodes + tail, [numpy_helper.from_array(np.full((n, n), 1.0 / n, np.float32), "W"), *inits])


def one_product(n: int) -> bytes:
    """y = W W + Σobs in one Gemm node, begun at once: no abort between nodes shortens it."""
    nodes = [
        helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=1),
        helper.make_node("Gemm", ["W", "W", "s"], ["y"]),
    ]
    tail, inits = _tail("y")
    return _model(nodes + tail, [numpy_helper.from_array(np.full((n, n), 1.0 / n, np.float32), "W"), *inits])


def bomb() -> bytes:
    shape = numpy_helper.from_array(np.array([1 << 15, 1 << 15], np.int64))
    nodes = [
        helper.make_node("Constant", [], ["shape"], value=shape),
        helper.make_node("ConstantOfShape", ["shape"], ["y"]),
    ]
    tail, inits = _tail("y")
    return _model(nodes + tail, inits)


def many_nodes(k: int = 4000) -> bytes:
    nodes = [helper.make_node("Identity", ["obs"], ["x0"])]
    nodes += [helper.make_node("Add", [f"x{i}", "one"], [f"x{i + 1}"]) for i in range(k)]
    tail, inits = _tail(f"x{k}")
    return _model(nodes + tail, [numpy_helper.from_array(np.ones((1, 3), np.float32), "one"), *inits])


def policy_file(onnx_bytes: bytes, name: str) -> bytes:
    return fes_discrete_policy(
        onnx_bytes, np.array(MEAN), np.array(STD), CURRENT, WIDTH, name, {"bench": "overrun"}
    )


def executor(onnx_bytes: bytes) -> OnnxPolicy:
    payload = OnnxPayload(
        onnx_bytes, MEAN, STD, input="obs", output="probabilities",
        discrete=DiscreteStim("probabilities", ("none", "biceps", "triceps"), CURRENT, WIDTH),
    )  # fmt: skip
    return OnnxPolicy(CONTRACT, payload)


class Burner:
    """A pure-Python policy that asks a biceps pulse after burning `cpu_s` of CPU each step."""

    def __init__(self, cpu_s: float) -> None:
        self.contract = CONTRACT
        self.cpu_s = cpu_s

    def reset(self) -> None:
        """Stateless."""

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        end = time.thread_time() + self.cpu_s
        while time.thread_time() < end:
            pass
        out[:] = (8.0, 250.0, 0.0, 0.0)


ONNX_ATTACKS = {
    "onnx_1ms": lambda: chain(1, 400),
    "onnx_10ms": lambda: chain(1, 1024),
    "onnx_one_node": lambda: one_product(2048),
    "onnx_many_nodes": lambda: chain(4, 1024),
    "onnx_shadow": lambda: chain(4, 1024),
}


# -- one run ------------------------------------------------------------------------------------------


def bench_config(addresses: dict[str, str]) -> DaemonConfig:
    """finger_fes.toml on the emulator process's buses, with a control channel and store of its own;
    misses are counted, not latched (the point is to measure them)."""
    cfg = load_config(BOTH).with_bus_addresses(addresses)
    return replace(
        cfg,
        control=ControlConfig(listen="127.0.0.1:0", token=TOKEN),
        loop=replace(cfg.loop, max_consecutive_misses=1 << 30),
        process=replace(cfg.process, mlockall=False),
    )


def lateness(rows: np.ndarray, t0: int, t1: int) -> dict[str, Any]:
    sel = rows[(rows["t_ns"] >= t0) & (rows["t_ns"] < t1)]
    lat = sel["lateness_ns"] / 1000.0 if len(sel) else np.zeros(1)
    return {
        "ticks": len(sel),
        "misses": int(sel["missed"].sum()),
        "lateness_p50_us": round(float(np.percentile(lat, 50)), 1),
        "lateness_p99_us": round(float(np.percentile(lat, 99)), 1),
        "lateness_max_us": round(float(lat.max()), 1),
    }


class Run:
    """The daemon on a thread, its control process, the emulator process, and the clocks' offset."""

    def __init__(self, tmp: Path, addresses: dict[str, str]) -> None:
        from spinal.firmware_host.control.process import ControlProcess
        from spinal.firmware_host.daemon import Daemon, RunOptions
        from spinal.firmware_host.policy_store import PolicyStore

        self.cfg = replace(bench_config(addresses), store_dir=tmp / "store")
        self.quick_file = policy_file(chain(1, 8), "quick")
        quick = load_policy(self.quick_file, self.cfg)
        self.control = ControlProcess.start(self.cfg)
        self.log = tmp / "can.log"
        options = RunOptions(duration_s=0, telemetry_path=tmp / "run.tlm", can_log=self.log, use_store=False)
        self.daemon = Daemon(self.cfg, options, store=PolicyStore(tmp / "store"), initial={"fes": quick})
        self.control.attach(self.daemon)
        self.quick = quick
        self.offset_ns = time.time_ns() - time.perf_counter_ns()  # loop clock → the CAN log's wall clock
        self.thread = threading.Thread(target=self.daemon.run, name="daemon", daemon=True)
        self.thread.start()
        # This thread drives the daemon as the control bridge's threads do, one priority below the loop.
        below_the_loop(self.cfg.process.sched_fifo_priority)

    def running(self, timeout_s: float = 30.0) -> None:
        """Every rig RUNNING (re-armed from SAFE or ESTOP as needed)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            states = [r.supervisor.state for r in self.daemon.rigs]
            if all(s == SafetyState.RUNNING for s in states):
                return
            for r, s in zip(self.daemon.rigs, states, strict=True):
                if s == SafetyState.ESTOP:
                    self.daemon.disarm(r.name)
                if s in (SafetyState.SAFE, SafetyState.ESTOP):
                    self.daemon.arm(r.name)
            time.sleep(0.05)
        raise RuntimeError(f"rigs not RUNNING within {timeout_s} s: {states}")

    def estop(self, when_busy: bool) -> dict[str, Any]:
        """An e-stop (once a late FES step runs, if asked and one comes within two seconds, re-arming
        the rig for it): when it was sent (wall clock) and whether a step was still running."""
        fes = self.daemon.rig("fes")
        end = time.monotonic() + 2.0
        while when_busy and not fes.active.call.busy and time.monotonic() < end:
            if fes.supervisor.state == SafetyState.SAFE:
                with contextlib.suppress(Exception):
                    self.daemon.arm("fes")
            time.sleep(0.0002)
        busy = fes.active.call.busy
        sent = time.time()
        self.daemon.request_estop("bench: operator stop")
        time.sleep(0.1)
        return {"sent": sent, "during_a_running_step": busy}

    def close(self) -> tuple[dict[str, Any], list[Any]]:
        from spinal.rt.telemetry import read_telemetry

        self.daemon.request_stop()
        self.thread.join(timeout=60)
        self.control.stop()
        rows = {r.name: read_telemetry(self.log.with_name(f"run.{r.name}.tlm"))[1] for r in self.daemon.rigs}
        return rows, list(can.CanutilsLogReader(str(self.log)))


def keep_arming(run: Run, end: float) -> None:
    """Re-arm the FES rig whenever it went SAFE (the attack, or its 2 s repetitions' end), until `end`
    (monotonic)."""
    fes = run.daemon.rig("fes")
    while time.monotonic() < end:
        if fes.supervisor.state == SafetyState.SAFE:
            with contextlib.suppress(Exception):
                run.daemon.arm("fes")
        time.sleep(0.02)


def upload(address: str, data: bytes) -> tuple[str, float]:
    """Upload and commit one file; (the answer, seconds it took)."""
    from spinal.firmware_host.control.protocol import ControlClient, RequestFailed

    sha = hashlib.sha256(data).hexdigest()
    t = time.perf_counter()
    with ControlClient(address, token=TOKEN, timeout=60.0) as c:
        try:
            c.call("upload_begin", sha256=sha, size=len(data))
            c.call("upload_chunk", upload_id=sha, offset=0, data=data, crc32=zlib.crc32(data))
            c.call("upload_commit", upload_id=sha)
            answer = "accepted"
        except RequestFailed as exc:
            answer = str(exc)
    return answer, time.perf_counter() - t


def uploader_main(what: str, address: str, duration_s: float) -> None:
    """The upload attacker, a process of its own: says it is ready, waits for "go", commits the same file
    again and again for `duration_s`, then a quick policy (the next request is served); one JSON line of
    what came back."""
    data = policy_file(bomb() if what == "upload_bomb" else many_nodes(), what)
    print(strict_json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()
    answers: list[str] = []
    seconds: list[float] = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        answer, took = upload(address, data)
        answers.append(answer)
        seconds.append(took)
    answer, next_s = upload(address, policy_file(chain(1, 8), "next"))
    result = {
        "uploads": len(answers),
        "answer": answers[0] if answers else None,
        "answer_s_median": round(float(np.median(seconds)), 3) if seconds else None,
        "next_upload": answer,
        "next_upload_s": round(next_s, 3),
    }
    print(strict_json.dumps(result), flush=True)


class Uploader:
    """The upload attacker's process, started (imports and model built) before the stretch it attacks."""

    def __init__(self, name: str, address: str, duration_s: float) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.policy_overrun", "--uploader", name, "--to", address,
             "--duration", str(duration_s)],
            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stdout is not None
        json.loads(self.proc.stdout.readline())

    def attack(self) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()
        result = dict(json.loads(self.proc.stdout.readline()))
        self.proc.wait(timeout=60)
        return result


def attack_policy(name: str) -> Any:
    if name == "python_5ms":
        return Burner(0.005)
    onnx_check.MAX_STEP_FLOP = 1 << 40  # past the load-time cap (its refusal is reported first)
    onnx_check.MAX_TENSOR_ELEMENTS = 1 << 24
    try:
        return executor(ONNX_ATTACKS[name]())
    finally:
        onnx_check.MAX_STEP_FLOP, onnx_check.MAX_TENSOR_ELEMENTS = 1 << 30, 1 << 22


def safe_on_the_wire(run: Run, frames: list[Any], a0: int, a1: int) -> dict[str, Any]:
    """For each SAFE the FES rig's policy caused in the attack stretch: the time from that RUNNING
    spell's first policy step (the tick after it armed) to the first RPDO1 frame with every brake on
    that the daemon sent at or after the SAFE tick."""
    node = int(run.cfg.rig("fes").exoskeleton["node_id"])
    cob = co.cob_id(co.Function.RPDO1, node)
    braked = sorted(
        m.timestamp for m in frames
        if not m.is_rx and m.arbitration_id == cob and all(ex.RPDO1.unpack(bytes(m.data)))
    )  # fmt: skip
    t0 = run.daemon.started_ns
    transitions = run.daemon.rig("fes").supervisor.summary(t0)
    waits = []
    for before, t in itertools.pairwise(transitions):
        at = t0 + round(t["t_s"] * 1e9)
        if t["to"] != "SAFE" or "policy" not in t["cause"] or before["to"] != "RUNNING" or not a0 <= at < a1:
            continue
        first_step = (t0 + round(before["t_s"] * 1e9) + round(FES_PERIOD_S * 1e9) + run.offset_ns) / 1e9
        safe_wall = (at + run.offset_ns) / 1e9
        after = [b for b in braked if b >= safe_wall - 0.0005]
        if after:
            waits.append((after[0] - first_step) * 1e3)
    return {
        "policy_safes": len(waits),
        "first_step_to_safe_on_wire_ms_median": round(float(np.median(waits)), 1) if waits else None,
        "first_step_to_safe_on_wire_ms_max": round(float(max(waits)), 1) if waits else None,
    }


def estop_on_the_wire(frames: list[Any], sent: float) -> float | None:
    times = [
        m.timestamp for m in frames
        if not m.is_rx and m.channel == "can0" and not m.is_extended_id
        and cs.split_id(m.arbitration_id)[1] == cs.Cmd.ESTOP and m.timestamp >= sent
    ]  # fmt: skip
    return round((min(times) - sent) * 1e3, 2) if times else None


def run_attack(name: str, duration_s: float, tmp: Path) -> dict[str, Any]:
    from spinal.device_sim.process import EmulatorProcess

    refusal = None
    if name in ONNX_ATTACKS:
        try:
            load_policy(policy_file(ONNX_ATTACKS[name](), name), load_config(BOTH))
        except PolicyRejected as exc:
            refusal = str(exc)
    policy = attack_policy(name) if not name.startswith("upload") else None
    with EmulatorProcess(BOTH) as emulator:
        run = Run(tmp, emulator.addresses)
        try:
            run.running()
            time.sleep(0.5)
            q0 = time.perf_counter_ns()
            keep_arming(run, time.monotonic() + duration_s)  # the FES rig's repetitions end every 2 s
            q1 = time.perf_counter_ns()
            quiet_stop = run.estop(when_busy=False)
            uploader = Uploader(name, run.control.address, duration_s) if name.startswith("upload") else None
            run.running()
            a0 = time.perf_counter_ns()
            end = time.monotonic() + duration_s
            uploads = None
            if policy is not None:
                loaded: LoadedPolicy = replace(run.quick, policy=policy)
                if name == "onnx_shadow":
                    run.daemon.set_shadow(loaded)
                else:
                    run.daemon.activate(loaded)
                keep_arming(run, end)
            else:
                assert uploader is not None
                uploads = uploader.attack()
            a1 = time.perf_counter_ns()
            attack_stop = run.estop(when_busy=name.startswith("onnx") and name != "onnx_shadow")
            peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        finally:
            rows, frames = run.close()

    def safes(rig: str, t0: int, t1: int) -> list[dict[str, Any]]:
        t_ns = run.daemon.started_ns
        summary = run.daemon.rig(rig).supervisor.summary(t_ns)
        return [t for t in summary if t["to"] == "SAFE" and t0 <= t_ns + t["t_s"] * 1e9 < t1]

    in_attack = [t for t in safes("fes", a0, a1) if "policy" in t["cause"]]
    shadow = run.daemon.rig("fes").shadow
    figures: dict[str, Any] = {
        "attack": name,
        "duration_s": duration_s,
        "refused_at_load": refusal,
        "finger_quiet": {**lateness(rows["finger"], q0, q1), "safe": len(safes("finger", q0, q1))},
        "finger_under_attack": {**lateness(rows["finger"], a0, a1), "safe": len(safes("finger", a0, a1))},
        "fes_policy_safe_in_attack": len(in_attack),
        "fes_safe_causes": sorted({t["cause"].split(" (")[0] for t in in_attack}),
        "fes_safe_on_wire": safe_on_the_wire(run, frames, a0, a1),
        "estop_to_wire_ms": {
            "quiet": estop_on_the_wire(frames, quiet_stop["sent"]),
            "attack": estop_on_the_wire(frames, attack_stop["sent"]),
            "attack_during_a_running_step": attack_stop["during_a_running_step"],
        },
        "daemon_process_peak_rss_mb": round(peak_rss_mb, 1),
    }
    if name == "onnx_shadow":
        figures["shadow_left"] = shadow is not None
    if uploads is not None:
        figures["uploads"] = uploads
    quiet, attack = figures["finger_quiet"], figures["finger_under_attack"]
    wire = figures["fes_safe_on_wire"]["first_step_to_safe_on_wire_ms_max"]
    stop = figures["estop_to_wire_ms"]["attack"]
    figures["pass"] = {
        "finger_misses": attack["misses"] <= quiet["misses"] and attack["safe"] <= quiet["safe"],
        "finger_p99": attack["lateness_p99_us"] <= 2 * quiet["lateness_p99_us"] + 20.0,
        "fes_safe_within_two_periods": wire is None or wire <= 2 * FES_PERIOD_S * 1e3,
        "estop_within_a_period": stop is not None and stop <= FINGER_PERIOD_S * 1e3,
    }
    return figures


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=5.0, help="seconds per stretch (quiet, then attack)")
    ap.add_argument("--attack", action="append", choices=ATTACKS, help="run only these (repeatable)")
    ap.add_argument("--uploader", choices=("upload_bomb", "upload_slow_verify"), help=argparse.SUPPRESS)
    ap.add_argument("--to", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.uploader:
        uploader_main(args.uploader, args.to, args.duration)
        return
    print(strict_json.dumps({"machine": machine()}), flush=True)
    ok = True
    for name in args.attack or ATTACKS:
        with tempfile.TemporaryDirectory() as tmp:
            figures = run_attack(name, args.duration, Path(tmp))
        emit("policy_overrun", figures)
        ok = ok and all(figures["pass"].values())
    print(strict_json.dumps({"all_pass": ok}))


if __name__ == "__main__":
    main()
