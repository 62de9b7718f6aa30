"""The emulators' one refusal type: every emulated board parses its own fault requests (the ODrive's in
`boards/odrive_faults.py`, the exoskeleton's and the Dynamixel devices' beside them) and refuses a bad one
with a `FaultError`, which `spinal sim serve` answers on its stdout without stopping.
"""

from __future__ import annotations


class FaultError(ValueError):
    """A fault request that names no known fault or carries bad parameters."""
