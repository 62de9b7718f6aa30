"""Seed 003's step-response identification (II-D.1) through the rig, and the PID it tunes (II-D.2).

From the relaxed arm, the agonist is stimulated at ū = 400 µs every tick for 50 ticks (Eq. 7), ten
times, each repetition from rest on a fresh emulated bench (the paper waits at least 10 s between
steps); the responses are averaged and G(z⁻¹) = b₁z⁻¹/(1 + a₁z⁻¹ + a₂z⁻²) is estimated by instrumental
variables. The input is the signed width the daemon delivered (+ triceps, − biceps: the `pid` policy's
convention, so the gain is positive either way), the output the reading the PID will see, from the
repetition's starting angle; a pulse withheld at the range margin is a zero in the input, not a gap.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from spinal.firmware_host.config import DaemonConfig
from spinal.policies.fes_signals import CHANNELS
from spinal.policies.pulse_train import PulseTrainPayload
from spinal.tools.fes.acquire import acquisition_rig, run_train
from spinal.tools.fes.tasks import Task, fes_spec
from spinal.tools.sysid.arx_iv import ArxModel, instrumental_variables, least_squares
from spinal.tools.tune.pid_tune import PidTuneConfig, PidTuning, pid_policy_file, tune_pid


@dataclass(frozen=True)
class StepProbeConfig:
    """Eq. 7's step: ū, N_tot and the repetitions averaged (the paper's 400 µs, 50, 10)."""

    width_us: float = 400.0
    steps: int = 50
    repetitions: int = 10
    margin_deg: float = 5.0
    seed: int = 0


@dataclass
class StepResponse:
    subject: int
    channel: str
    config: StepProbeConfig
    u: np.ndarray  # (repetitions, steps) signed width delivered, µs
    y: np.ndarray  # (repetitions, steps) reading − starting reading, deg

    def model(self) -> ArxModel:
        """IV estimate on the averaged record (the paper's route)."""
        return instrumental_variables(self.u.mean(axis=0), self.y.mean(axis=0))

    def fit(self, model: ArxModel) -> dict[str, float]:
        """How the model's step response meets the averaged one: RMS error and the share explained."""
        y = self.y.mean(axis=0)
        err = model.simulate(self.u.mean(axis=0)) - y
        return {
            "rms_deg": float(np.sqrt((err**2).mean())),
            "r2": float(1.0 - err.var() / max(y.var(), 1e-12)),
        }

    def record(self) -> dict[str, Any]:
        iv, ls = self.model(), least_squares(self.u.mean(axis=0), self.y.mean(axis=0))
        return {
            "subject": self.subject,
            "channel": self.channel,
            "probe": asdict(self.config),
            "iv": {
                **iv.as_dict(),
                "iterations": iv.iterations,
                "dc_gain_deg_per_us": iv.dc_gain,
                "poles": [[p.real, p.imag] for p in iv.poles],
                **self.fit(iv),
            },
            "least_squares": {**ls.as_dict(), **self.fit(ls)},
            "final_deg_mean": float(self.y[:, -1].mean()),
            "final_deg_sd": float(self.y[:, -1].std(ddof=1)) if self.y.shape[0] > 1 else 0.0,
        }


def probe(
    config: DaemonConfig,
    subject: int,
    channel: str,
    probe_config: StepProbeConfig = StepProbeConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> StepResponse:
    """Ten steps on `channel` of `subject` through the daemon."""
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}")
    cfg = acquisition_rig(config, subject)
    spec = fes_spec(cfg)
    current = float(spec.subject[f"{channel}_current_max_ma"])
    pc = probe_config
    payload = PulseTrainPayload(
        seed=0,
        steps=pc.steps,
        channels=(channel,),
        current_ma={channel: current},
        pulse_width_us={channel: pc.width_us},
        segment_steps=(pc.steps, pc.steps),
        probability=(1.0, 1.0),
        margin_deg=pc.margin_deg,
        range_deg=(float(spec.safety["angle_min_deg"]), float(spec.safety["angle_max_deg"])),
    )
    seeds = np.random.SeedSequence([pc.seed, subject, 7]).generate_state(pc.repetitions, np.uint64)
    u = np.empty((pc.repetitions, pc.steps))
    y = np.empty((pc.repetitions, pc.steps))
    for k in range(pc.repetitions):
        rep = run_train(cfg, payload, int(seeds[k] >> np.uint64(1)), f"step-s{subject}-{channel}-{k}")
        u[k] = rep.signed_width_us[: pc.steps]
        y[k] = rep.readings[: pc.steps, 0] - rep.readings[0, 0]
        if progress is not None:
            progress(k + 1, pc.repetitions)
    return StepResponse(subject, channel, pc, u, y)


BRAKE_BAND_DEG = 2.0


def tuning_config(
    task: Task, phase_margin_min_deg: float = 60.0, pulse_width_max_us: float = 500.0
) -> PidTuneConfig:
    """The design for one task: the linear loop with the phase-margin floor (MATLAB's `pidtune` default,
    60°), no overshoot, and the pulse width its step from rest asks within the cap; settling reported
    into the brake's 2° band."""
    step = abs(task.target_deg - task.rest_deg)
    return PidTuneConfig(
        phase_margin_min_deg=phase_margin_min_deg,
        settle_band=min(BRAKE_BAND_DEG / step, 0.5),
        reference_step_deg=step,
        pulse_width_max_us=pulse_width_max_us,
    )


def tuned_pid(
    response: StepResponse, task: Task, tune: PidTuneConfig | None = None
) -> tuple[ArxModel, PidTuning, PidTuneConfig, bytes]:
    """The paper's chain for one task: the IV model, the tuning (`tuning_config` by default) and the `pid`
    policy file with the subject's current on the agonist."""
    if response.channel != task.agonist:
        raise ValueError(f"task {task.name} needs the {task.agonist} step, got the {response.channel} one")
    model = response.model()
    cfg = tune or tuning_config(task)
    tuning = tune_pid(model, cfg)
    data = pid_policy_file(
        model,
        tuning,
        cfg,
        target_deg=task.target_deg,
        current_ma={task.agonist: task.currents[task.agonist]},
        channels=(task.agonist,),
        name=f"fes-pid-{task.name}",
        provenance={"subject": task.subject, "task": task.name, "step_probe": response.record()},
    )
    return model, tuning, cfg, data
