"""What every codec shares: a CAN frame as the loop carries it, `(arbitration_id, data, flags)`.

Building a python-can Message costs more than decoding the frame it holds, so codecs, buses and the
emulator pass these plain tuples; the flags say what a Message's booleans would.
"""

from __future__ import annotations

EXTENDED = 1
REMOTE = 2
ERROR = 4

Frame = tuple[int, bytes, int]
