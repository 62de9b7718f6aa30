"""Frames as the loop's buses carry them (`spinal.firmware_host.protocols.kernel.Frame`), in batches,
and their python-can Messages for a python-can user or a log.

A finger tick moves thirteen frames on each side of the wire; buses that can (the in-process bus, our
SLCAN reader) move plain tuples and batches instead of Messages.
"""

from __future__ import annotations

from typing import NamedTuple

import can

from spinal.firmware_host.protocols.kernel import ERROR, EXTENDED, REMOTE, Frame

__all__ = ["ERROR", "EXTENDED", "REMOTE", "Batch", "Frame", "flags_of"]


class Batch(NamedTuple):
    """Standard data frames of one length sent together (a tick's six torque commands, six encoder
    estimates): their ids in order and their payloads back to back. A receiver that knows the group
    decodes it with one struct call; anyone else sees the frames one by one (`frames()`)."""

    ids: tuple[int, ...]
    payload: bytes
    size: int

    def frames(self) -> list[Frame]:
        size, payload = self.size, self.payload
        return [(arb_id, payload[i * size : (i + 1) * size], 0) for i, arb_id in enumerate(self.ids)]


def flags_of(msg: can.Message) -> int:
    return (
        (EXTENDED if msg.is_extended_id else 0)
        | (REMOTE if msg.is_remote_frame else 0)
        | (ERROR if msg.is_error_frame else 0)
    )


def to_message(
    frame: Frame, timestamp: float = 0.0, *, is_rx: bool = True, channel: str | None = None
) -> can.Message:
    arb_id, data, flags = frame
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arb_id,
        data=data,
        dlc=len(data),
        is_extended_id=bool(flags & EXTENDED),
        is_remote_frame=bool(flags & REMOTE),
        is_error_frame=bool(flags & ERROR),
        is_rx=is_rx,
        channel=channel,
        check=False,
    )


def from_message(msg: can.Message) -> Frame:
    return msg.arbitration_id, bytes(msg.data), flags_of(msg)
