"""How the synergy Jacobian's identification data are taken: plain data the experiments carry and the
identification episode reads (its own module, so neither imports the other)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Identification:
    """How the synergy Jacobian's data are taken (Eq. 13): random activations held for `hold` ticks."""

    ticks: int = 600
    hold: int = 10
    max_activation: float = 300.0  # mA at the activation synergy's peak tendon: 600 flexes past the window
    seed: int = 0


IDENTIFICATION = Identification()  # the papers' settings, every experiment's default
