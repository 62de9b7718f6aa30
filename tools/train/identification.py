"""How the synergy Jacobian's identification data are taken: plain data the experiments carry and the
identification episode reads (its own module, so neither imports the other)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Identification:
    """How the synergy Jacobian's data are taken (Eq. 13): random activations held for `hold` ticks,
    uniform up to `max_activation` (the 1800 mA cap over the 250 mA bias at a synergy's peak tendon: the
    range the learned policies command), over `episodes` episodes from the task's start, in contact;
    activations drop while a tendon is `guard_margin_m` or less from the supervisor's window."""

    ticks: int = 600
    episodes: int = 3
    hold: int = 10
    max_activation: float = 1550.0
    guard_margin_m: float = 0.008
    seed: int = 0


IDENTIFICATION = Identification()  # the papers' settings, every experiment's default
