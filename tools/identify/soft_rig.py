"""Running the soft arm through the daemon for the host tools: the rig's config with a probe and task, a
held-setpoint policy, and the rows of the running state.

Everything here goes through the episode API: the daemon's own stack (policy → limiter → Dynamixel
Sync Write → emulated winches, valves, tracker and probe → MuJoCo), in lockstep on the simulated clock.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from spinal.device_sim.episode import Episode
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.rigs.soft_arm.spec import ACTIONS
from spinal.firmware_host.supervisor import SafetyState
from spinal.policies.setpoints import setpoints_bundle
from spinal.tools.paths import CONFIGS

DEFAULT_CONFIG = CONFIGS / "soft.toml"
RATE_HZ = 50.0
ARMING_MARGIN_S = 1.0  # the loop's warm-up and the start-up sequence come before the policy's tick 0


@lru_cache(maxsize=4)
def _base(path: str) -> DaemonConfig:
    cfg = load_config(Path(path))
    return replace(cfg, store_dir=None, control=ControlConfig(enabled=False))


def rig_config(path: Path | str = DEFAULT_CONFIG, **sections: dict[str, Any]) -> DaemonConfig:
    """The soft arm's config without its store or control channel; `sections` override keys of the rig's
    sections, e.g. probe={"push_at_s": 3.0}, task={"target_x_mm": …}."""
    cfg = _base(str(Path(path).resolve()))
    spec = cfg.rig()
    if spec.kind != "soft_arm":
        raise ValueError(f"{path} drives a {spec.kind!r} rig, not the soft arm")
    changes = {name: {**getattr(spec, name), **values} for name, values in sections.items()}
    return cfg.with_rig(replace(spec, **changes)) if changes else cfg


def emulator_seed(cfg: DaemonConfig) -> int:
    return int(cfg.rig().emulator["seed"])


def hold_policy(steps: Sequence[tuple[float, Sequence[float]]], name: str = "hold") -> bytes:
    """A `setpoints` policy file: each (from_s, T1-T3 deg + P1-P3 bar) from that many seconds of running."""
    return setpoints_bundle(name=name, rig="soft_arm", rate_hz=RATE_HZ, actions=ACTIONS, steps=steps)


def running(episode: Episode) -> np.ndarray:
    """The rows of the running state, in order: row j is policy tick j (the policy runs every rig tick)."""
    rows = episode.rows["soft_arm"]
    return rows[rows["state"] == int(SafetyState.RUNNING)]


def observed(episode: Episode, rows: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """(len(rows), len(names)) observed signals by name."""
    spec = [n for n, _ in episode.headers["soft_arm"]["meta"]["signals"]["observed"]]
    return rows["observed"][:, [spec.index(n) for n in names]]


TIP = ("tip.x_mm", "tip.y_mm", "tip.z_mm")
