"""Helpers the benchmark scripts share: the finger config on a private bus, CPU clocks, medians, printing.

This machine may be shared: wall time there is inflated by whoever else runs, so the lockstep figures
are CPU time of the benchmark's own thread, always next to raw `mj_step` of the same model measured in
the same run (their ratio is what carries from one machine to another).
"""

from __future__ import annotations

import itertools
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import mujoco

from spinal.device_sim.rigs.finger.plant import FingerPlant
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.rt import strict_json

ROOT = Path(__file__).resolve().parents[1]
FINGER = ROOT / "configs" / "finger.toml"
_channel = itertools.count()


def finger_config(address: str | None = None) -> DaemonConfig:
    """The shipped finger config without store or control channel, on its own in-process channel
    unless an address is given."""
    cfg = replace(load_config(FINGER), store_dir=None, control=ControlConfig(enabled=False))
    return cfg.with_bus_addresses({"can0": address or f"inproc:bench-{next(_channel)}"})


def median(values: list[float]) -> float:
    return statistics.median(values)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    load = ", load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()) if hasattr(os, "getloadavg") else ""
    return f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}{load}"


def timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """(result, wall s, CPU s of this thread) of one call."""
    wall, cpu = time.perf_counter(), time.thread_time()
    out = fn()
    return out, time.perf_counter() - wall, time.thread_time() - cpu


def raw_mj_step(seconds: float, plant: FingerPlant | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of raw `mj_step` of the finger model for `seconds` of simulated time, in one
    call into MuJoCo from the settled start (the physics alone, no Python per step)."""
    plant = plant or FingerPlant()
    plant.reset()
    steps = round(seconds / plant.timestep_s)
    _, wall, cpu = timed(lambda: mujoco.mj_step(plant.model, plant.data, steps))
    return wall, cpu


def emit(name: str, figures: dict[str, Any]) -> None:
    """One JSON line per benchmark so bench/run_all.py can collect them."""
    print(strict_json.dumps({"bench": name, **figures}))
