"""The FES surrogates in three forms, each validated where PPO uses it: open loop over the training
horizon, on the held-out repetitions of the acquisition and on the rate-step probe, beside the one-step
MSE that the papers report (and that cannot show a bias that accumulates over a rollout).

- `absolute`: the papers' Eq. 4 as written, the network outputs s_{n+1}, fitted one step ahead.
- `increment`: the network outputs s_{n+1} − s_n, fitted one step ahead (same data, units, loss).
- `refined`: `increment`, then refined on its own open-loop rollouts over the acquisition's training
  repetitions (`fit_surrogate`); beyond the papers, which fit one step only.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from spinal.tools.sysid.surrogate import Surrogate, SurrogateConfig, fit_surrogate, rollout_error

FORMS: dict[str, SurrogateConfig] = {
    "absolute": SurrogateConfig(target="absolute", rollout_epochs=0),
    "increment": SurrogateConfig(rollout_epochs=0),
    "refined": SurrogateConfig(),
}
DEFAULT_FORM = "refined"


def fit_forms(
    states: np.ndarray,
    codes: np.ndarray,
    probes: dict[str, tuple[np.ndarray, np.ndarray]],
    forms: tuple[str, ...] = tuple(FORMS),
    epochs: int | None = None,
    seed: int = 0,
) -> tuple[dict[str, Surrogate], dict[str, dict[str, Any]]]:
    """Each form fitted on one acquisition (`states`, `codes` per repetition) with `seed` (and `epochs`
    one-step epochs where given), and its record: the held-out one-step MSE, the held-out open-loop error
    and the open-loop error on each rate-step probe (`probes` by channel: states, codes)."""
    models: dict[str, Surrogate] = {}
    records: dict[str, dict[str, Any]] = {}
    for name in forms:
        config = replace(FORMS[name], seed=seed)
        if epochs is not None:
            config = replace(config, epochs=epochs)
        model = fit_surrogate(states, codes, config)
        models[name] = model
        records[name] = {
            "target": model.target,
            "rollout_epochs": config.rollout_epochs,
            "heldout_mse": model.heldout_mse,
            "heldout_mse_scaled": model.heldout_mse_scaled,
            "heldout_rollout": model.heldout_rollout,
            "step_rollout": {ch: rollout_error(model, s, c) for ch, (s, c) in probes.items()},
        }
    return models, records
