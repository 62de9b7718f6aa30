"""Every shipped config's lockstep telemetry SHA-256, per rig, seed and scenario: run it on two commits
and compare the lines (a refactor that keeps behaviour keeps every line).

The scenarios walk the lifecycle: a plain run (arming, running, shutdown), an e-stop, a disarm and a
re-arm, a fault latched SAFE then re-armed, and a fault during the shutdown hold (logged, not latched).
`--quick` runs one seed and the shorter runs.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.daemon import RunOptions

ROOT = Path(__file__).resolve().parents[1]
Act = Callable[[Lockstep], None]


def _each(fn: Callable[[object, int, int], None]) -> Act:
    def act(h: Lockstep) -> None:
        now = h.clock.now_ns()
        for r in h.daemon.rigs:
            fn(r, r.rig_tick, now)

    return act


SCENARIOS: dict[str, list[tuple[float, Act]]] = {
    "plain": [],
    "estop": [(1.0, lambda h: h.daemon.request_estop("bench e-stop"))],
    "disarm-arm": [
        (1.0, _each(lambda r, t, n: r.sequencer.disarm("bench disarm", t, n))),  # type: ignore[attr-defined]
        (1.5, _each(lambda r, t, n: r.sequencer.arm("bench arm", t, n))),  # type: ignore[attr-defined]
    ],
    "fault-rearm": [
        (1.0, _each(lambda r, t, n: r.supervisor.fault("bench fault", t, n))),  # type: ignore[attr-defined]
        (1.5, _each(lambda r, t, n: r.sequencer.arm("bench arm", t, n))),  # type: ignore[attr-defined]
    ],
    "fault-in-hold": [
        (2.52, _each(lambda r, t, n: r.supervisor.fault("bench late fault", t, n))),  # type: ignore[attr-defined]
    ],
}


def config(path: Path, tag: str) -> DaemonConfig:
    cfg = replace(load_config(path), store_dir=None, control=ControlConfig(enabled=False))
    addresses = {
        b.name: (f"inproc://sha-{tag}-{b.name}" if b.kind == "serial" else f"inproc:sha-{tag}-{b.name}")
        for b in cfg.buses
    }
    return cfg.with_bus_addresses(addresses)


def run(path: Path, seed: int, scenario: str, duration_s: float, out: Path) -> dict[str, str]:
    tag = f"{path.stem}-{seed}-{scenario}"
    cfg = config(path, tag)
    seeds = {spec.name: seed for spec in cfg.rigs}
    h = Lockstep(
        cfg, RunOptions(duration_s=duration_s, lockstep=True, telemetry_path=out / f"{tag}.tlm"), seeds=seeds
    )
    for t_s, act in SCENARIOS[scenario]:
        done: list[int] = []

        def listener(t_ns: int, t_s: float = t_s, act: Act = act, done: list[int] = done) -> None:
            if t_ns >= t_s * 1e9 and not done:
                done.append(t_ns)
                act(h)

        h.clock.add_listener(listener)
    summary = h.run()
    return {name: r["telemetry_sha256"] for name, r in summary["rigs"].items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed, 2.5 s runs")
    ap.add_argument("--configs", nargs="*", default=None, help="config files (default: configs/*.toml)")
    args = ap.parse_args(argv)
    paths = [Path(p) for p in args.configs] if args.configs else sorted((ROOT / "configs").glob("*.toml"))
    seeds = [1] if args.quick else [1, 2]
    duration = 2.5
    with tempfile.TemporaryDirectory() as tmp:
        for path in paths:
            for seed in seeds:
                for scenario in SCENARIOS:
                    for rig, sha in sorted(run(path, seed, scenario, duration, Path(tmp)).items()):
                        print(f"{path.name:18} seed {seed} {scenario:13} {rig:8} {sha}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
