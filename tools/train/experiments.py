"""The papers' experiments as runnable setups: the world, the initial policy and the learner's settings.

Seed 000: variable-impedance PI² on the switch, experiment 1 (gains only), 2 (gains and references),
3 (gains and references against the switch's virtual spring), each from the demonstration played back
at one gain. Seed 001: DMP PI² on tasks 1–4 (the switch; the knob with the index finger; the knob with a
terminal-only cost; the knob with index finger and thumb), in tendon space (a DMP per tendon tracked by
a PID) or synergy space (a DMP per observation synergy, tracked by the NNLS synergy controller). Every
setup is plain data that a backend's initializer can carry to its workers.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spinal.policies import dmp, schedule, synergy
from spinal.tools.train import pi2, pi2_dmp
from spinal.tools.train.finger_rollout import KNOB, KNOB_TERMINAL, SWITCH, RigTask
from spinal.tools.train.identification import IDENTIFICATION, Identification
from spinal.tools.train.names import FINGER_CONFIG, HAND_CONFIG, SYNERGY_RLS_DAMPING, TASK_NAMES

PLAYBACK_GAIN_MA_PER_MM = 180.0  # the demonstration played back at one gain (the papers' initial policy)
# Experiment 3's virtual spring f = k (x_max − x): the seed gives no k. 100 N/m pushes back with 2.75 N
# at the bottom stop, ten times the switch's friction, so a switch left behind springs home.
SPRING_N_PER_M = 100.0
# Seed 001: the thumb joins only task 4; tasks 2–3 leave its eight tendons where the demonstration had
# them (at rest), and PI² does not explore them.
INDEX_TENDONS = 6
# The synergy controller aims 10 ticks (50 ms) ahead of its DMP: on the emulated finger the literal
# one-tick Eq. 12 chatters between flexor and extensor synergies (~120 mA per tick), 10 ticks is smooth
# (~1 mA per tick) and replays the demonstration about as the tendon-space PID does (0.7 cm).
SYNERGY_LOOKAHEAD = 10
# Seed 001 gives neither the DMP exploration nor R. θ multiplies (g − y0) inside the forcing term, where a
# fitted demonstration's θ reaches ~400–700: σ_θ = 400 lets a rollout about double the forcing, which the
# emulated switch needs (the playback leaves it at 0.7 cm, the end of travel takes ~2× the flexor force).
# R = 1e-8 per tick on θ keeps the control cost at ~0.1–0.3 % of the initial state cost, a tie-breaker:
# at 1e-6 it grows with θ faster than a turned knob lowers the state cost.
DMP_SIGMA_THETA = 400.0
# Eq. 14 on the emulator, when asked for (`--rls-damping C`): batches of 50 ticks and a 0–10 mA dither
# on every activation for excitation. The seed's literal rule (a singular UUᵀ leaves J alone) with 20-tick
# batches accepted 3 of 20 batches of a switch episode; with the dither all 8 of 8 update. Off by default:
# in contact δx ≈ 0 whatever u is, so the revised J collapses towards 0, NNLS then saturates and the
# learned synergy policies chatter between flexors and extensors (see docs/results-pi2.md); the damping
# itself, SYNERGY_RLS_DAMPING, is in names.py.
SYNERGY_RLS_HORIZON = 50
SYNERGY_RLS_DITHER_MA = 10.0
DMP_CONTROL_COST = 1e-8


@dataclass(frozen=True)
class Setup:
    """One experiment or task: what a rollout is, how a trial learns, and from which policy."""

    name: str
    rig_task: RigTask
    learner: pi2.VariableImpedanceConfig | pi2_dmp.DmpPI2Config
    initial: Any  # SchedulePayload | DmpPayload | SynergyPayload
    demonstration_sha256: str
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        if isinstance(self.initial, schedule.SchedulePayload):
            return schedule.KIND
        return synergy.KIND if isinstance(self.initial, synergy.SynergyPayload) else dmp.KIND


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def switch_demonstration() -> np.ndarray:
    """Tendon excursions (m) of the switch demonstration on the emulated finger, (400, 6)."""
    from spinal.tools.default_policy import demo_reference

    return demo_reference()


def knob_demonstration(thumb: bool) -> np.ndarray:
    """Tendon excursions (m) of the knob demonstration on the emulated hand, (T, 14)."""
    from spinal.device_sim.rigs.finger.hand_demonstration import knob_demonstration as record

    return record(thumb=thumb).excursions_m


def variable_impedance(
    experiment: int,
    *,
    seed: int = 0,
    trials: int = 100,
    config: Path = FINGER_CONFIG,
    subsample: int = 1,
    **learner: Any,
) -> Setup:
    """Seed 000 experiment 1, 2 or 3 on the finger's switch; `subsample` > 1 plays the demonstration
    that many times faster in as many times fewer ticks (short tests and smoke runs)."""
    if experiment not in (1, 2, 3):
        raise ValueError(f"experiment {experiment}: seed 000 has experiments 1, 2 and 3")
    reference = switch_demonstration()[::subsample]
    emulator = (("spring_k_n_per_m", SPRING_N_PER_M),) if experiment == 3 else ()
    cfg = pi2.VariableImpedanceConfig(seed=seed, trials=trials, learn_references=experiment != 1, **learner)
    initial = schedule.SchedulePayload(np.full_like(reference, PLAYBACK_GAIN_MA_PER_MM), reference)
    return Setup(
        f"pi2-exp{experiment}",
        RigTask(str(config), SWITCH, len(reference), emulator),
        cfg,
        initial,
        _sha(reference),
        {"experiment": experiment, "spring_k_n_per_m": dict(emulator).get("spring_k_n_per_m", 0.0)},
    )


def tendon_template(demo: np.ndarray, dt: float) -> dmp.DmpPayload:
    """A DMP per tendon fitted to the demonstration, tracked by the playback's gain (P plus a little D)."""
    n = demo.shape[1]
    pid = dmp.PidGains.uniform(n, kp=PLAYBACK_GAIN_MA_PER_MM, ki=0.0, kd=0.5, bias=0.0)
    return dmp.DmpPayload(dmp.fit(demo, dt), pid)


def synergy_template(
    demo: np.ndarray,
    dt: float,
    rig_task: RigTask,
    ident: Identification = IDENTIFICATION,
    rls_damping: float = SYNERGY_RLS_DAMPING,
    rls_horizon: int = SYNERGY_RLS_HORIZON,
    lookahead: int = SYNERGY_LOOKAHEAD,
    rls_dither: float = SYNERGY_RLS_DITHER_MA,
) -> tuple[synergy.SynergyPayload, dict[str, Any]]:
    """Observation synergies by PCA (≥ 99 %), activation synergies by NMF of the rectified rates, J by
    regression on identification episodes through the daemon's stack (Eq. 13), and a DMP per synergy
    fitted to the demonstration's synergy positions."""
    from spinal.tools.train.identify import identify_jacobian

    obs, mean, kept = synergy.observation_synergies(demo)
    act, kept_w = synergy.activation_synergies(demo, dt, obs.shape[0])
    bias = np.full(demo.shape[1], 250.0)
    jac, fit = identify_jacobian(rig_task, obs, mean, act, bias, ident)
    x_demo = synergy.synergy_positions(demo, obs, mean)
    payload = synergy.SynergyPayload(
        obs,
        mean,
        act,
        jac,
        dmp.fit(x_demo, dt),
        bias,
        rls_horizon=rls_horizon,
        rls_damping=rls_damping,
        lookahead=lookahead,
        rls_dither=rls_dither,
    )
    notes = {
        "s": int(obs.shape[0]),
        "w": int(act.shape[1]),
        "pca_variance": round(kept, 5),
        "nmf_variance": round(kept_w, 5),
        "jacobian_fit_r2": fit,
        "positively_spans": synergy.positively_spans(jac),
    }
    return payload, notes


def dmp_task(
    task: int,
    space: str,
    *,
    seed: int = 0,
    trials: int = 100,
    finger_config: Path = FINGER_CONFIG,
    hand_config: Path = HAND_CONFIG,
    rls_damping: float = SYNERGY_RLS_DAMPING,
    subsample: int = 1,
    ident: Identification = IDENTIFICATION,
    **learner: Any,
) -> Setup:
    """Seed 001 task 1–4 in tendon or synergy space (`subsample` as for `variable_impedance`)."""
    if task not in TASK_NAMES:
        raise ValueError(f"task {task}: seed 001 has tasks 1–4")
    if space not in ("tendon", "synergy"):
        raise ValueError(f"space {space!r}: tendon or synergy")
    dt = 0.005
    if task == 1:
        demo = switch_demonstration()[::subsample]
        rig_task = RigTask(str(finger_config), SWITCH, len(demo))
    else:
        demo = knob_demonstration(thumb=task == 4)[::subsample]
        rig_task = RigTask(str(hand_config), KNOB_TERMINAL if task == 3 else KNOB, len(demo))
    frozen = tuple(range(INDEX_TENDONS, demo.shape[1])) if task in (2, 3) else ()
    notes: dict[str, Any] = {"task": task, "task_name": TASK_NAMES[task], "space": space}
    learner = {"sigma_theta": DMP_SIGMA_THETA, "control_cost": DMP_CONTROL_COST, **learner}
    if space == "tendon":
        initial: Any = tendon_template(demo, dt)
        cfg = pi2_dmp.DmpPI2Config(seed=seed, trials=trials, frozen=frozen, **learner)
    else:
        # Synergies of the moving tendons only: tasks 2–3 leave the thumb at rest, so PCA of the
        # whole demonstration already gives synergies with nothing on the thumb.
        initial, syn_notes = synergy_template(demo, dt, rig_task, ident, rls_damping=rls_damping)
        notes.update(syn_notes)
        cfg = pi2_dmp.DmpPI2Config(seed=seed, trials=trials, **learner)
    return Setup(f"pi2-dmp-task{task}-{space}", rig_task, cfg, initial, _sha(demo), notes)


def write_knob_playback(out: Path, *, thumb: bool = True) -> str:
    """The hand's first policy file: the knob demonstration played back at one gain (a `schedule`,
    the initial policy of seed 001 tasks 2–4); returns the payload SHA-256."""
    from spinal.device_sim.rigs.finger.hand_plant import TENDONS
    from spinal.policies.bundle import atomic_write, pack_bundle, unpack_bundle
    from spinal.tools.train.finger_rollout import manifest_for

    reference = knob_demonstration(thumb)
    payload = schedule.SchedulePayload(np.full_like(reference, PLAYBACK_GAIN_MA_PER_MM), reference)
    provenance = {
        "trainer": "demonstration-playback",
        "hyperparameters": {"gain_ma_per_mm": PLAYBACK_GAIN_MA_PER_MM, "thumb": thumb},
        "seed": None,
        "data_sha256": _sha(reference),
    }
    manifest = manifest_for(schedule.KIND, TENDONS, 200.0, name="hand-knob-playback", provenance=provenance)
    data = pack_bundle(manifest, schedule.encode_payload(payload))
    atomic_write(out, data)
    return unpack_bundle(data).payload_sha256
