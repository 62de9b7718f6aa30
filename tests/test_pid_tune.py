"""The PID tuner on known plants: the fastest linear loop that keeps the phase- and gain-margin floors, does
not overshoot and stays within the pulse-width cap unclipped, with the margins it reports."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from spinal.tools.sysid.arx_iv import ArxModel
from spinal.tools.tune.pid_tune import PidTuneConfig, closed_loop, controller, margins, tune_pid

PLANTS = {
    "slow": ArxModel(b1=0.0025, a1=-1.65, a2=0.68),
    "fast": ArxModel(b1=0.004, a1=-1.2, a2=0.3),
    "underdamped": ArxModel(b1=0.003, a1=-1.7, a2=0.745),  # poles 0.85 ± 0.15j: the open loop overshoots
    # The emulated S2's triceps as `spinal sysid fes` identified it (poles 0.96 ± 0.08j), for its 47° step.
    "s2-triceps": ArxModel(b1=0.000991, a1=-1.9226, a2=0.9298),
}


def _linear_step(plant: ArxModel, k: np.ndarray, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """y and u of the unclipped loop for a unit reference step, by scipy's filters (not the tuner's loop)."""
    num, den = closed_loop(plant, *k)
    y = signal.lfilter(num, den, np.ones(n))
    u = signal.lfilter(np.convolve(controller(*k)[0], plant.denominator), den, np.ones(n))
    return y, u


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_tuned_loop_keeps_the_margins_without_overshoot_within_the_cap(name: str) -> None:
    plant = PLANTS[name]
    cfg = PidTuneConfig(grid_points=16, reference_step_deg=47.0 if name == "s2-triceps" else 20.0)
    tuning = tune_pid(plant, cfg)
    k = np.array([tuning.kp, tuning.ki, tuning.kd])
    assert np.abs(np.roots(closed_loop(plant, *k)[1])).max() < 1.0
    y, u = _linear_step(plant, k)
    assert y.max() <= 1.0 + cfg.overshoot_tol
    assert y[-1] == pytest.approx(1.0, abs=1e-4)  # the integrator removes the steady-state error
    outside = np.nonzero(np.abs(y - 1.0) > cfg.settle_band)[0]
    # The reported settling time lies between the last sample outside the band and the next one.
    assert outside[-1] * plant.ts_s <= tuning.settling_s <= (outside[-1] + 1) * plant.ts_s
    # The unclipped width for the reference step stays inside the cap: nothing leans on the clip.
    assert np.abs(u).max() * cfg.reference_step_deg <= cfg.pulse_width_max_us + 1e-6
    assert tuning.peak_width_us == pytest.approx(np.abs(u).max() * cfg.reference_step_deg, rel=1e-6)
    pm, gm, _ = margins(plant, *k, points=20_000)
    assert pm >= cfg.phase_margin_min_deg - 0.5 and tuning.phase_margin_deg == pytest.approx(pm, abs=0.5)
    assert gm >= cfg.gain_margin_min_db - 0.1
    assert tuning.limited_by and set(tuning.limited_by) <= {
        "phase margin",
        "gain margin",
        "overshoot",
        "pulse-width cap",
    }


def test_a_higher_phase_margin_floor_binds_and_slows_the_loop() -> None:
    """On the emulated S1's triceps for its 28° step the fastest loop sits near the 60° floor; asking 75° gets
    at least 75°, binding, and a slower loop: the trade the floor is there to make."""
    plant = ArxModel(b1=0.00103, a1=-1.9233, a2=0.9307)
    at60 = tune_pid(plant, PidTuneConfig(grid_points=16, reference_step_deg=28.0))
    at75 = tune_pid(plant, PidTuneConfig(grid_points=16, reference_step_deg=28.0, phase_margin_min_deg=75.0))
    assert 59.5 <= at60.phase_margin_deg < 65.0
    assert at75.phase_margin_deg >= 74.5 and "phase margin" in at75.limited_by
    iae = [np.abs(_linear_step(plant, np.array([t.kp, t.ki, t.kd]))[0] - 1.0).sum() for t in (at60, at75)]
    assert iae[1] > iae[0]


def test_the_relay_is_gone_on_the_emulated_subjects_large_step() -> None:
    """Tuned through the clip, S2-high had k_P 777 and k_D 725 µs/° (a relay, gain margin −47 dB); on the
    linear loop the first width alone, (k_P + k_I + k_D)·47°, must fit the 500 µs cap."""
    tuning = tune_pid(PLANTS["s2-triceps"], PidTuneConfig(grid_points=16, reference_step_deg=47.0))
    assert (tuning.kp + tuning.ki + tuning.kd) * 47.0 <= 500.0 + 1e-6
    assert tuning.gain_margin_db >= 6.0 and tuning.phase_margin_deg >= 59.5


def test_no_admissible_gains_near_the_chosen_ones_are_faster() -> None:
    """Admissible gains near the chosen ones have no smaller integrated error (a local optimality check)."""
    plant = PLANTS["slow"]
    cfg = PidTuneConfig(grid_points=16)
    best = tune_pid(plant, cfg)
    k0 = np.array([best.kp, best.ki, best.kd])
    y0, _ = _linear_step(plant, k0, 200)
    iae0 = np.abs(y0 - 1.0).sum()
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(60):
        k = k0 * np.exp(0.1 * rng.standard_normal(3))
        y, u = _linear_step(plant, k, 200)
        pm, gm, _ = margins(plant, *k)
        admissible = (
            np.abs(np.roots(closed_loop(plant, *k)[1])).max() < 1.0
            and pm >= cfg.phase_margin_min_deg
            and gm >= cfg.gain_margin_min_db
            and y.max() <= 1.0 + cfg.overshoot_tol
            and np.abs(u).max() * cfg.reference_step_deg <= cfg.pulse_width_max_us
        )
        if admissible:
            checked += 1
            assert np.abs(y - 1.0).sum() >= iae0 * (1.0 - 1e-3)
    assert checked >= 5


def test_phase_margin_of_a_pure_integrator_loop() -> None:
    """L = k_I·z⁻¹/(1 − z⁻¹) (b₁ = 1, no poles): |L| = 1 where 2 sin(ω/2) = k_I, by hand."""
    plant = ArxModel(b1=1.0, a1=0.0, a2=0.0)
    ki = 0.2
    pm, gm, wc_hz = margins(plant, 0.0, ki, 0.0, points=20_000)
    w = 2.0 * np.arcsin(ki / 2.0)
    # L(e^{jω}) = k_I e^{−jω} / (1 − e^{−jω}) has phase −ω − (π/2 − ω/2) = −π/2 − ω/2, and at Nyquist
    # (phase −180°) |L| = k_I / 2: the gain margin is 20 log₁₀(2 / k_I).
    assert pm == pytest.approx(90.0 - np.degrees(w) / 2.0, abs=0.01)
    assert wc_hz == pytest.approx(w / (2 * np.pi * plant.ts_s), rel=1e-3)
    assert gm == pytest.approx(20.0 * np.log10(2.0 / ki), abs=0.01)


def test_margins_of_a_loop_of_known_gain_margin() -> None:
    """A proportional loop on b₁z⁻¹/(1 − 0.5z⁻¹)² crosses −180° where the two poles give −90° each with the
    delay: found by brute force on a fine grid, the batched interpolation must agree."""
    plant = ArxModel(b1=0.1, a1=-1.0, a2=0.25)
    kp = 2.0
    w = np.linspace(1e-4, np.pi, 400_001)
    zinv = np.exp(-1j * w)
    loop = kp * 0.1 * zinv / (1 - 0.5 * zinv) ** 2
    phase = np.degrees(np.unwrap(np.angle(loop)))
    i = np.argmin(np.abs(phase + 180.0))
    expected_gm = -20.0 * np.log10(np.abs(loop[i]))
    _, gm, _ = margins(plant, kp, 0.0, 0.0)
    assert gm == pytest.approx(expected_gm, abs=0.05)


def test_negative_gain_plant_is_refused_with_the_sign_convention() -> None:
    with pytest.raises(ValueError, match="signed convention"):
        tune_pid(ArxModel(b1=-0.0025, a1=-1.65, a2=0.68))


def test_an_impossible_design_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match="no gains on the grid") as exc:
        tune_pid(PLANTS["slow"], PidTuneConfig(grid_points=8, pulse_width_max_us=1e-3))
    assert "\n" not in str(exc.value)
