"""Seed 003's acquisition protocol (III-A.2) on the FES rig, through the daemon and the wire.

A relaxed subject; the stimulation rate modulated at random by a per-tick pulse probability; the two
channels stimulated in turn to cover the range; 35,000 samples at 25 Hz. Each repetition is one
`pulse_train` policy file run by the daemon through the episode API (policy → limiter → ScienceMode 4 →
emulated stimulator → MuJoCo arm → CANopen board → daemon), `steps` ticks long from rest, as the
surrogate's episodes are (so h and h′ restart with each one, as they do in training). 700 repetitions
of 50 ticks are the 35,000 samples: 23 minutes of stimulation on a bench, seconds in lockstep.

The readings lag the arm by one period (see `spinal.tools.fes.rows`). The transition the surrogate
learns is therefore taken on the arm's time: the state at tick j is the reading r_{j+1}, taken as a_j
is delivered, and s_{j+1} = f(s_j, a_j) is causal; the surrogate environment shows the policy the state
one step old, as the daemon does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from spinal.device_sim.episode import run_episode
from spinal.device_sim.rigs.fes_elbow.subjects import subject_by_number
from spinal.firmware_host.config import DaemonConfig
from spinal.policies.bundle import Manifest, pack_bundle
from spinal.policies.fes_signals import ACTIONS, CHANNELS, OBSERVATIONS, RATE_HZ, RIG
from spinal.policies.pulse_train import KIND, PulseTrainPayload, encode_payload
from spinal.tools.fes.rows import RepetitionError, repetition
from spinal.tools.fes.tasks import configure, fes_spec
from spinal.tools.sysid.surrogate import transitions

OBSERVATION_DELAY = 1  # ticks between the arm and the reading the policy gets


@dataclass(frozen=True)
class AcquisitionConfig:
    """The protocol's settings; `asdict` goes into the surrogate file and the acquisition's record."""

    samples: int = 35_000
    steps: int = 50
    segment_steps: tuple[int, int] = (5, 40)
    probability: tuple[float, float] = (0.0, 1.0)
    margin_deg: float = 10.0
    seed: int = 0

    @property
    def repetitions(self) -> int:
        return math.ceil(self.samples / self.steps)


@dataclass
class Acquisition:
    """Per repetition: the states on the arm's time (steps + 1 of [φ, φ̇, φ̈]) and the delivered codes."""

    subject: int
    config: AcquisitionConfig
    states: np.ndarray
    codes: np.ndarray
    pulses: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0

    def training_set(self) -> tuple[np.ndarray, np.ndarray]:
        """X (N × 8: extended state with h, h′ and the action) and Y (N × 3), repetitions in time order."""
        xs, ys = [], []
        for s, a in zip(self.states, self.codes, strict=True):
            x, y = transitions(s, a)
            xs.append(x)
            ys.append(y)
        x, y = np.concatenate(xs), np.concatenate(ys)
        return x[: self.config.samples], y[: self.config.samples]

    def start_state(self) -> tuple[float, float]:
        """Mean and standard deviation of the starting angle: the surrogate episodes' start."""
        phi0 = self.states[:, 0, 0]
        return float(phi0.mean()), float(phi0.std())

    def record(self) -> dict[str, Any]:
        return {
            "subject": self.subject,
            "protocol": asdict(self.config),
            "repetitions": int(self.states.shape[0]),
            "samples": int(min(self.codes.size, self.config.samples)),
            "pulses": self.pulses,
            "pulse_share": {ch: float((self.codes == k + 1).mean()) for k, ch in enumerate(CHANNELS)},
            "angle_range_deg": [float(self.states[..., 0].min()), float(self.states[..., 0].max())],
            "start_deg": self.start_state(),
            "wall_s": round(self.wall_s, 2),
        }


def acquisition_rig(config: DaemonConfig, subject: int) -> DaemonConfig:
    """The subject on the rig for acquisition: no repetition timeout within a train, and the brake
    trigger's target at the straight end, which the margin keeps the arm from (no reaching task here)."""
    spec = fes_spec(config)
    far = float(spec.safety["angle_max_deg"])
    return configure(config, subject, far, safety={"episode_timeout_s": 3600.0})


def train_file(config: DaemonConfig, payload: PulseTrainPayload, name: str) -> bytes:
    """A `pulse_train` policy file for the rig in `config`: the FES contract, caps from the subject."""
    manifest = Manifest(
        name=name,
        version="1",
        rig=RIG,
        rate_hz=RATE_HZ,
        kind=KIND,
        observations=OBSERVATIONS,
        actions=ACTIONS,
        provenance={"protocol": "seed 003 III-A.2 acquisition / II-D.1 step", "payload": asdict(payload)},
    )
    return pack_bundle(manifest, encode_payload(payload))


def run_train(config: DaemonConfig, payload: PulseTrainPayload, seed: int, name: str = "pulse-train"):
    """One pulse train through the daemon; the repetition from the first policy tick, `steps` + 2 long."""
    spec = fes_spec(config)
    duration = config.warmup_s + spec.arming_timeout_s + (payload.steps + 3) / spec.rate_hz
    episode = run_episode(config, duration, seed=seed, policy=train_file(config, payload, name))
    rep = repetition(episode)
    need = payload.steps + OBSERVATION_DELAY + 1
    if rep.running_ticks() < need:
        raise RepetitionError(
            f"the train ran {rep.running_ticks()} of {need} ticks: "
            f"{episode.rig_summary()['safety_transitions']}"
        )
    return rep


def acquire(
    config: DaemonConfig,
    subject: int,
    protocol: AcquisitionConfig = AcquisitionConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> Acquisition:
    """Run the protocol on `subject`; repetition j uses pulse-train seed and emulator seed from
    (protocol.seed, j), so the whole acquisition is one seed's."""
    import time

    start = time.perf_counter()
    cfg = acquisition_rig(config, subject)
    spec = fes_spec(cfg)
    s = spec.subject
    currents = {ch: float(s[f"{ch}_current_max_ma"]) for ch in CHANNELS}
    width = subject_by_number(subject).pulse_width_us
    seeds = np.random.SeedSequence([protocol.seed, subject]).generate_state(
        2 * protocol.repetitions, np.uint64
    )
    n = protocol.repetitions
    states = np.empty((n, protocol.steps + 1, 3))
    codes = np.empty((n, protocol.steps), dtype=np.int64)
    pulses = dict.fromkeys(CHANNELS, 0)
    for j in range(n):
        payload = PulseTrainPayload(
            seed=int(seeds[2 * j] >> np.uint64(1)),
            steps=protocol.steps,
            channels=CHANNELS,
            current_ma=currents,
            pulse_width_us=dict.fromkeys(CHANNELS, width),
            segment_steps=protocol.segment_steps,
            probability=protocol.probability,
            margin_deg=protocol.margin_deg,
            range_deg=(float(spec.safety["angle_min_deg"]), float(spec.safety["angle_max_deg"])),
        )
        rep = run_train(cfg, payload, int(seeds[2 * j + 1] >> np.uint64(1)), f"acquisition-s{subject}-{j}")
        d = OBSERVATION_DELAY
        states[j] = rep.readings[d : d + protocol.steps + 1]
        codes[j] = rep.codes[: protocol.steps]
        for k, ch in enumerate(CHANNELS):
            pulses[ch] += int((codes[j] == k + 1).sum())
        if progress is not None:
            progress(j + 1, n)
    return Acquisition(subject, protocol, states, codes, pulses, time.perf_counter() - start)


@dataclass(frozen=True)
class RateStepConfig:
    """The surrogate's step probe: the pulse rate stepped from 0 to every tick on one channel."""

    steps: int = 50
    repetitions: int = 10
    margin_deg: float = 5.0
    seed: int = 0


def rate_step(
    config: DaemonConfig, subject: int, channel: str, probe: RateStepConfig = RateStepConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Seed 003 II-D.1's step in the surrogate's own input: from the relaxed arm, a pulse on `channel` at
    the subject's current and width on every tick (the action the policies take), `repetitions` times.
    States on the arm's time (repetitions, steps + 1, 3) and the delivered codes, as `acquire` records
    them (a pulse withheld at the range margin is a 0)."""
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}")
    cfg = acquisition_rig(config, subject)
    spec = fes_spec(cfg)
    payload = PulseTrainPayload(
        seed=0,
        steps=probe.steps,
        channels=(channel,),
        current_ma={channel: float(spec.subject[f"{channel}_current_max_ma"])},
        pulse_width_us={channel: subject_by_number(subject).pulse_width_us},
        segment_steps=(probe.steps, probe.steps),
        probability=(1.0, 1.0),
        margin_deg=probe.margin_deg,
        range_deg=(float(spec.safety["angle_min_deg"]), float(spec.safety["angle_max_deg"])),
    )
    seeds = np.random.SeedSequence([probe.seed, subject, 11, CHANNELS.index(channel)]).generate_state(
        probe.repetitions, np.uint64
    )
    states = np.empty((probe.repetitions, probe.steps + 1, 3))
    codes = np.empty((probe.repetitions, probe.steps), dtype=np.int64)
    d = OBSERVATION_DELAY
    for k in range(probe.repetitions):
        rep = run_train(cfg, payload, int(seeds[k] >> np.uint64(1)), f"rate-step-s{subject}-{channel}-{k}")
        states[k] = rep.readings[d : d + probe.steps + 1]
        codes[k] = rep.codes[: probe.steps]
    return states, codes
