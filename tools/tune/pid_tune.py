"""Automatic tuning of seed 003's incremental PID (its Eq. 5, 8, 9) on the identified G(z⁻¹), in place of
the MATLAB tuning tool the paper used.

C(z⁻¹) = [k_I + k_P(1 − z⁻¹) + k_D(1 − z⁻¹)²] / (1 − z⁻¹), H = CG / (1 + CG). The paper prints the
derivative factor as (1 − 2z⁻¹ − z⁻²), which at z = 1 is −2 and would make k_D a second integrator; the
second difference it names is (1 − z⁻¹)², used here and in the `pid` executor alike.

The paper tuned the linear loop (MATLAB's `pidtune` aims at a fixed phase margin, 60° by default, and
the fastest loop that meets it), keeping gains with a stable closed loop and no overshoot. Here that is
an explicit search on the linear, unclipped loop: over a grid of (k_P, k_I, k_D) scaled by the plant's DC
gain, the admissible gains are those whose nominal closed loop is stable, has at least
`phase_margin_min_deg` of phase margin and `gain_margin_min_db` of gain margin, does not overshoot a
step, and asks no more pulse width than the stimulator's cap for the task's step from rest
(`reference_step_deg`), all on the linear loop; among them the fastest, by the integrated absolute error
of the step, refined by Nelder–Mead from the best few grid points under the same constraints. Which
constraint binds at the optimum is reported (`limited_by`). Nothing here simulates the width clip: a
loop that needs the clip to behave is a relay, and that is what tuning through the clip produced (large
gains that chatter between 0 and the cap on the rig). Margins come from the loop's frequency response
(the plant's `scipy.signal.freqz` times the controller's analytic response), on a grid of frequencies.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import optimize, signal

from spinal.policies.bundle import Manifest, pack_bundle
from spinal.policies.fes_signals import ACTIONS, OBSERVATIONS, RATE_HZ, RIG
from spinal.policies.pid import KIND, PidPayload, encode_payload
from spinal.tools.sysid.arx_iv import ArxModel


@dataclass(frozen=True)
class PidTuneConfig:
    """Design requirements and the search grid (gains relative to 1/|DC gain|)."""

    phase_margin_min_deg: float = 60.0
    gain_margin_min_db: float = 6.0
    overshoot_tol: float = 0.005
    reference_step_deg: float = 20.0
    pulse_width_max_us: float = 500.0
    settle_band: float = 0.02
    horizon_s: float = 8.0
    grid_points: int = 24
    refine_starts: int = 3
    frequency_points: int = 1024


@dataclass(frozen=True)
class PidTuning:
    """The chosen gains (µs per degree of error, per step) and what they give on the nominal linear loop;
    `settling_s` is into `settle_band` of the step, `limited_by` the constraints that bind (within 1 % of
    their limit; the one with the least slack when none does)."""

    kp: float
    ki: float
    kd: float
    phase_margin_deg: float
    gain_margin_db: float
    crossover_hz: float
    overshoot: float
    settling_s: float
    peak_width_us: float
    closed_loop_poles: tuple[complex, ...]
    limited_by: tuple[str, ...]

    def as_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["closed_loop_poles"] = [[p.real, p.imag] for p in self.closed_loop_poles]
        d["limited_by"] = list(self.limited_by)
        return d


def controller(kp: float, ki: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    """C(z⁻¹) as (numerator, denominator) in powers of z⁻¹."""
    return np.array([ki + kp + kd, -kp - 2.0 * kd, kd]), np.array([1.0, -1.0])


def closed_loop(plant: ArxModel, kp: float, ki: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    """H(z⁻¹) = CG / (1 + CG) as (numerator, denominator) in powers of z⁻¹ (np.convolve, not np.polymul,
    which would drop the leading zero that is G's one-sample delay)."""
    nc, dc = controller(kp, ki, kd)
    num = np.convolve(nc, plant.numerator)
    den = np.convolve(dc, plant.denominator)
    return num, den + num


def _evaluate(plant: ArxModel, gains: np.ndarray, cfg: PidTuneConfig) -> dict[str, np.ndarray]:
    """Stability, margins, overshoot, settling, IAE and peak pulse width of the linear loop for candidate
    rows (kp, ki, kd), all at once."""
    kp, ki, kd = gains[:, 0], gains[:, 1], gains[:, 2]
    b1, a1, a2 = plant.b1, plant.a1, plant.a2
    # (1 − z⁻¹)(1 + a₁z⁻¹ + a₂z⁻²) + z⁻¹b₁·C's numerator: H's denominator, 1 + c₁z⁻¹ + c₂z⁻² + c₃z⁻³.
    c = np.stack(
        [a1 - 1.0 + b1 * (ki + kp + kd), a2 - a1 + b1 * (-kp - 2.0 * kd), -a2 + b1 * kd],
        axis=1,
    )
    companion = np.zeros((gains.shape[0], 3, 3))
    companion[:, 0, :] = -c
    companion[:, 1:, :2] = np.eye(2)
    poles = np.linalg.eigvals(companion)
    stable = np.abs(poles).max(axis=1) < 1.0 - 1e-9

    # Step responses of y and of u to a unit reference step (H = CG/(1 + CG) and C/(1 + CG)): for a grid,
    # by the loop's difference equations on every candidate at once, u(n) = u(n−1) + k_I e + k_P Δe +
    # k_D Δ²e; for a few candidates (the refinement's), by scipy's filters, which cost less per row.
    steps = round(cfg.horizon_s / plant.ts_s)
    n = gains.shape[0]
    y = np.empty((n, steps))
    u = np.empty((n, steps))
    with np.errstate(over="ignore", invalid="ignore"):
        if n <= 8:
            unit = np.ones(steps)
            for i, k in enumerate(gains):
                num, den = closed_loop(plant, *k)
                y[i] = signal.lfilter(num, den, unit)
                u[i] = signal.lfilter(np.convolve(controller(*k)[0], plant.denominator), den, unit)
        else:
            y1, y2, u1, e1, e2 = (np.zeros(n) for _ in range(5))
            for t in range(steps):
                yt = -a1 * y1 - a2 * y2 + b1 * u1
                e = 1.0 - yt
                ut = u1 + ki * e + kp * (e - e1) + kd * (e - 2.0 * e1 + e2)
                y[:, t], u[:, t] = yt, ut
                y2, y1, u1, e2, e1 = y1, yt, ut, e1, e
    finite = np.isfinite(y).all(axis=1) & np.isfinite(u).all(axis=1)
    y = np.where(finite[:, None], y, 0.0)
    overshoot = np.where(finite, y.max(axis=1) - 1.0, np.inf)
    # Settling time into the band (a share of the step), interpolated between the last sample outside the
    # band and the next one.
    band = cfg.settle_band
    dev = np.abs(y - 1.0)
    outside = dev > band
    last = np.where(outside.any(axis=1), steps - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
    rows = np.arange(n)
    d0 = dev[rows, np.maximum(last, 0)]
    d1 = dev[rows, np.minimum(last + 1, steps - 1)]
    frac = np.where((last >= 0) & (last < steps - 1), (d0 - band) / np.maximum(d0 - d1, 1e-12), 1.0)
    settling = np.where(last >= 0, (last + np.clip(frac, 0.0, 1.0)) * plant.ts_s, 0.0)
    iae = dev.sum(axis=1) * plant.ts_s
    peak = np.where(finite, np.abs(np.where(finite[:, None], u, 0.0)).max(axis=1), np.inf)
    pm, gm, _ = _margins(plant, gains, cfg.frequency_points)
    return {
        "stable": stable & finite,
        "phase_margin": pm,
        "gain_margin": gm,
        "overshoot": overshoot,
        "settling": settling,
        "iae": np.where(finite, iae, np.inf),
        "peak_width": peak * cfg.reference_step_deg,
        "poles": poles,
    }


def _admissible(ev: dict[str, np.ndarray], cfg: PidTuneConfig) -> np.ndarray:
    return (
        ev["stable"]
        & (ev["phase_margin"] >= cfg.phase_margin_min_deg)
        & (ev["gain_margin"] >= cfg.gain_margin_min_db)
        & (ev["overshoot"] <= cfg.overshoot_tol)
        & (ev["peak_width"] <= cfg.pulse_width_max_us)
    )


def _margins(plant: ArxModel, gains: np.ndarray, points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(phase margin °, gain margin dB, crossover Hz) of L = CG per candidate row, the smallest over all
    crossings, each interpolated between the two frequencies of a log-spaced grid that bracket it; NaN
    where |L| never crosses 1, +inf gain margin where the phase never crosses −180°."""
    w = np.pi * np.logspace(-5.0, 0.0, points)
    _, g = signal.freqz(plant.numerator, plant.denominator, worN=w)
    zinv = np.exp(-1j * w)
    basis = np.stack([g * (1.0 - zinv), g, g * (1.0 - zinv) ** 2]) / (1.0 - zinv)  # kp, ki, kd
    loop = np.asarray(gains, dtype=np.float64) @ basis
    with np.errstate(divide="ignore"):
        db = 20.0 * np.log10(np.abs(loop))
    phase = np.degrees(np.unwrap(np.angle(loop), axis=1))
    hz = w / (2.0 * np.pi * plant.ts_s)
    rows = np.arange(loop.shape[0])[:, None]
    k = np.arange(points - 1)[None, :]

    def at(x: np.ndarray, frac: np.ndarray) -> np.ndarray:
        return x[rows, k] + frac * (x[rows, k + 1] - x[rows, k]) if x.ndim == 2 else x[k] + frac * np.diff(x)

    # Gain crossings |L| = 1 (0 dB) for the phase margin.
    cross = np.diff(np.sign(db), axis=1) != 0
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.clip(np.nan_to_num(-db[:, :-1] / np.diff(db, axis=1)), 0.0, 1.0)
    pms = (180.0 + at(phase, f) + 180.0) % 360.0 - 180.0
    pm_at = np.where(cross, pms, np.inf)
    i = np.argmin(pm_at, axis=1)
    r = rows[:, 0]
    has = cross.any(axis=1)
    pm = np.where(has, pm_at[r, i], np.nan)
    wc = np.where(has, at(hz, f)[r, i], np.nan)
    # Phase crossings of −180° (mod 360°) for the gain margin. The z⁻¹ delay puts L's phase at exactly
    # −180° at the Nyquist frequency, the grid's last point.
    turns = np.floor((phase + 180.0) / 360.0)
    pc = np.diff(turns, axis=1) != 0
    edge = np.where(np.diff(turns, axis=1) > 0, turns[:, 1:], turns[:, :-1]) * 360.0 - 180.0
    with np.errstate(divide="ignore", invalid="ignore"):
        g_f = np.clip(np.nan_to_num((edge - phase[:, :-1]) / np.diff(phase, axis=1)), 0.0, 1.0)
    gm_at = np.where(pc, -at(db, g_f), np.inf)
    nyquist = np.abs((phase[:, -1] + 180.0 + 180.0) % 360.0 - 180.0) < 0.5
    gm = np.minimum(gm_at.min(axis=1), np.where(nyquist, -db[:, -1], np.inf))
    return pm, gm, wc


def margins(
    plant: ArxModel, kp: float, ki: float, kd: float, points: int = 1024
) -> tuple[float, float, float]:
    """(phase margin °, gain margin dB, crossover Hz) of L = CG; the smallest margin over all crossings."""
    pm, gm, wc = _margins(plant, np.array([[kp, ki, kd]]), points)
    return float(pm[0]), float(gm[0]), float(wc[0])


def _slack(ev: dict[str, np.ndarray], cfg: PidTuneConfig) -> dict[str, float]:
    """Each design constraint's slack at one candidate, as a share of its limit."""
    return {
        "phase margin": (float(ev["phase_margin"][0]) - cfg.phase_margin_min_deg) / cfg.phase_margin_min_deg,
        "gain margin": (float(ev["gain_margin"][0]) - cfg.gain_margin_min_db) / cfg.gain_margin_min_db,
        "overshoot": (cfg.overshoot_tol - float(ev["overshoot"][0])) / cfg.overshoot_tol,
        "pulse-width cap": (cfg.pulse_width_max_us - float(ev["peak_width"][0])) / cfg.pulse_width_max_us,
    }


def tune_pid(plant: ArxModel, config: PidTuneConfig = PidTuneConfig()) -> PidTuning:
    """The fastest (least IAE) stable linear loop with the margins, no overshoot and the width in the cap."""
    if plant.dc_gain <= 0.0:
        raise ValueError(
            f"plant DC gain {plant.dc_gain:.4g} deg/µs ≤ 0: give the step response in the signed convention "
            "(+ extension on the triceps, − flexion on the biceps) so that more width moves toward the target"
        )
    scale = 1.0 / plant.dc_gain
    g = config.grid_points
    ki_grid = scale * np.logspace(-3.0, 0.0, g)
    kp_grid = scale * np.concatenate([[0.0], np.logspace(-2.0, 1.0, g - 1)])
    kd_grid = scale * np.concatenate([[0.0], np.logspace(-2.0, 1.0, g - 1)])
    gains = np.stack(np.meshgrid(kp_grid, ki_grid, kd_grid, indexing="ij"), axis=-1).reshape(-1, 3)
    ev = _evaluate(plant, gains, config)
    ok = _admissible(ev, config)
    if not ok.any():
        raise ValueError(
            f"no gains on the grid give a stable loop with {config.phase_margin_min_deg:g}° phase margin, "
            f"{config.gain_margin_min_db:g} dB gain margin, no overshoot and a peak width within "
            f"{config.pulse_width_max_us:g} µs for a {config.reference_step_deg:g}° step"
        )
    candidates = np.nonzero(ok)[0]
    starts = candidates[np.argsort(ev["iae"][candidates])[: max(config.refine_starts, 1)]]

    def cost(log_gains: np.ndarray) -> float:
        """The IAE of admissible gains; 10⁶ otherwise."""
        e = _evaluate(plant, np.exp(log_gains)[None, :], config)
        return float(e["iae"][0]) if _admissible(e, config)[0] else 1e6

    floor = 1e-6 * scale
    best_x = np.log(np.maximum(gains[starts[0]], floor))
    best_cost = cost(best_x)
    for i in starts:
        x0 = np.log(np.maximum(gains[i], floor))
        res = optimize.minimize(
            cost, x0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 400}
        )
        if res.fun < best_cost:
            best_x, best_cost = res.x, float(res.fun)
    chosen = np.exp(best_x)
    chosen[chosen <= floor * 1.0001] = 0.0
    if not _admissible(_evaluate(plant, chosen[None, :], config), config)[0]:
        chosen = np.exp(best_x)  # rounding a gain to zero left the admissible set: keep it as found

    final = _evaluate(plant, chosen[None, :], config)
    pm, gm, wc = margins(plant, *chosen, points=config.frequency_points)
    slack = _slack(final, config)
    return PidTuning(
        kp=float(chosen[0]),
        ki=float(chosen[1]),
        kd=float(chosen[2]),
        phase_margin_deg=pm,
        gain_margin_db=gm,
        crossover_hz=wc,
        overshoot=float(final["overshoot"][0]),
        settling_s=float(final["settling"][0]),
        peak_width_us=float(final["peak_width"][0]),
        closed_loop_poles=tuple(complex(p) for p in final["poles"][0]),
        limited_by=tuple(k for k, v in slack.items() if v < 0.01) or (min(slack, key=slack.__getitem__),),
    )


def pid_policy_file(
    plant: ArxModel,
    tuning: PidTuning,
    config: PidTuneConfig,
    target_deg: float,
    current_ma: dict[str, float],
    channels: tuple[str, ...],
    name: str,
    provenance: dict[str, object] | None = None,
) -> bytes:
    """An unsigned `pid` policy file: the tuned gains, the subject's current, the identified model, the
    design limits and what the tuner measured, all in the provenance."""
    payload = PidPayload(
        target_deg=target_deg,
        kp=tuning.kp,
        ki=tuning.ki,
        kd=tuning.kd,
        current_ma=dict(current_ma),
        pulse_width_max_us=config.pulse_width_max_us,
        channels=channels,
        ts_s=plant.ts_s,
    )
    manifest = Manifest(
        name=name,
        version="1",
        rig=RIG,
        rate_hz=RATE_HZ,
        kind=KIND,
        observations=OBSERVATIONS,
        actions=ACTIONS,
        provenance={
            "algorithm": "incremental PID (Eq. 5), IV-identified ARX(2,1), tuned on the linear loop with "
            "margin floors (grid + Nelder-Mead)",
            "plant": plant.as_dict(),
            "hyperparameters": asdict(config),
            "tuning": tuning.as_dict(),
            **(provenance or {}),
        },
    )
    return pack_bundle(manifest, encode_payload(payload))
