"""Where the FES tools keep what they make, under one directory a person can read back:

DIR/s{N}/acquisition.npz   states (repetitions, steps + 1, 3) and codes (repetitions, steps)
DIR/s{N}/acquisition.json  the protocol, the samples, the range covered
DIR/s{N}/rate_step_{channel}.npz  the surrogate's step probe: states and codes per repetition
DIR/s{N}/surrogate.msgpack the ANN surrogate with its normalisation (`Surrogate.save`)
DIR/s{N}/surrogate.json    its held-out MSE per output next to the paper's
DIR/s{N}/step_{channel}.npz / .json  the step responses and their IV model
DIR/policies/fes_ppo_{task}.spol / .json, fes_pid_{task}.spol / .json
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from spinal.policies.bundle import atomic_write
from spinal.rt import strict_json
from spinal.tools.fes.acquire import Acquisition, AcquisitionConfig
from spinal.tools.fes.step_probe import StepProbeConfig, StepResponse
from spinal.tools.sysid.surrogate import Surrogate

PAPER_MSE = {"phi_deg": 0.002, "phidot_deg_s": 0.019, "phiddot_deg_s2": 0.028}


def subject_dir(root: Path, subject: int) -> Path:
    return Path(root) / f"s{subject}"


def policy_dir(root: Path) -> Path:
    return Path(root) / "policies"


def write_json(path: Path, doc: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (strict_json.dumps(doc, indent=2) + "\n").encode())
    return path


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())




def save_acquisition(root: Path, acq: Acquisition) -> Path:
    d = subject_dir(root, acq.subject)
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "acquisition.npz", "wb") as f:
        np.savez_compressed(f, states=acq.states, codes=acq.codes)
    return write_json(d / "acquisition.json", acq.record())


def load_acquisition(root: Path, subject: int) -> Acquisition | None:
    """The subject's stored acquisition, or None where there is none."""
    d = subject_dir(root, subject)
    if not (d / "acquisition.npz").is_file():
        return None
    record = read_json(d / "acquisition.json")
    protocol = record["protocol"]
    config = AcquisitionConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in protocol.items()})
    with np.load(d / "acquisition.npz") as data:
        return Acquisition(subject, config, data["states"], data["codes"], dict(record.get("pulses", {})))


def save_rate_step(
    root: Path, subject: int, channel: str, states: np.ndarray, codes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    d = subject_dir(root, subject)
    d.mkdir(parents=True, exist_ok=True)
    with open(d / f"rate_step_{channel}.npz", "wb") as f:
        np.savez_compressed(f, states=states, codes=codes)
    return states, codes


def load_rate_step(root: Path, subject: int, channel: str) -> tuple[np.ndarray, np.ndarray] | None:
    path = subject_dir(root, subject) / f"rate_step_{channel}.npz"
    if not path.is_file():
        return None
    with np.load(path) as data:
        return data["states"], data["codes"]


def save_surrogate(root: Path, subject: int, surrogate: Surrogate, extra: dict[str, Any]) -> Path:
    d = subject_dir(root, subject)
    surrogate.save(d / "surrogate.msgpack")
    return write_json(
        d / "surrogate.json",
        {
            "subject": subject,
            "heldout_mse_scaled": surrogate.heldout_mse_scaled,
            "paper_mse": PAPER_MSE,
            "heldout_mse_physical": surrogate.heldout_mse,
            "heldout_rollout": surrogate.heldout_rollout,
            "scaling": "z-scored with the training data's mean and standard deviation "
            "(saved with the weights)",
            "config": surrogate.config,
            "data_sha256": surrogate.data_sha256,
            **extra,
        },
    )


def load_surrogate(root: Path, subject: int) -> Surrogate:
    return Surrogate.load(subject_dir(root, subject) / "surrogate.msgpack")


def save_step(root: Path, response: StepResponse) -> Path:
    d = subject_dir(root, response.subject)
    d.mkdir(parents=True, exist_ok=True)
    with open(d / f"step_{response.channel}.npz", "wb") as f:
        np.savez_compressed(f, u=response.u, y=response.y)
    return write_json(d / f"step_{response.channel}.json", response.record())


def load_step(root: Path, subject: int, channel: str) -> StepResponse:
    d = subject_dir(root, subject)
    record = read_json(d / f"step_{channel}.json")
    with np.load(d / f"step_{channel}.npz") as data:
        return StepResponse(subject, channel, StepProbeConfig(**record["probe"]), data["u"], data["y"])
