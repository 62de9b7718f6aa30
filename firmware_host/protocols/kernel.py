"""What every codec shares: a CAN frame as the loop carries it, the shape of a decode fault, its tally.

Building a python-can Message costs more than decoding the frame it holds, so codecs, buses and the
emulator pass plain `(arbitration_id, data, flags)` tuples; the flags say what a Message's booleans
would. Decoding never raises: a frame or packet that does not decode becomes a `DecodeError` (each
codec subclasses it with the raw parts it keeps), and `FrameCounters` tallies them by the codec's own
`Fault` names, which are the keys of the summary's counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar

EXTENDED = 1
REMOTE = 2
ERROR = 4

Frame = tuple[int, bytes, int]


class Fault(StrEnum):
    """Why a codec dropped a frame or packet: each codec's subclass names its own faults."""


@dataclass(frozen=True, slots=True)
class DecodeError:
    """A frame or packet that did not decode, and why; a codec's subclass keeps its raw parts."""

    reason: Fault


@dataclass(slots=True)
class FrameCounters:
    """Tallies what the loop received, so dropped frames show up in telemetry (a codec's subclass
    sets `FAULTS`, its fault names)."""

    FAULTS: ClassVar[type[Fault]] = Fault
    decoded: int = 0
    errors: dict[Any, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.errors:
            self.errors = fault_counts(self.FAULTS)

    def record(self, result: object) -> None:
        """Count one decode result; anything but a DecodeError counts as decoded."""
        if isinstance(result, DecodeError):
            self.errors[result.reason] += 1
        else:
            self.decoded += 1

    @property
    def total_errors(self) -> int:
        """All dropped frames, whatever the reason."""
        return sum(self.errors.values())

    def as_dict(self) -> dict[str, int]:
        """Flat counts keyed by fault name, ready for telemetry."""
        return {
            "decoded": self.decoded,
            **{fault.value: count for fault, count in self.errors.items()},
            "total_errors": self.total_errors,
        }


def fault_counts(faults: type[Fault]) -> dict[Any, int]:
    """A zero count for each of a codec's faults, in their order."""
    return dict.fromkeys(faults, 0)
