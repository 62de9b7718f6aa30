"""spinal: a real-time controller, hardware emulator and host tooling for bio-inspired rigs.

The layers live in the repository's top-level folders and install as subpackages of this one
(`spinal.rt`, `spinal.firmware_host`, `spinal.policies`, `spinal.device_sim`, `spinal.tools`).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("spinal")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"


# The Python API (docs/python-api.md), imported on first use so that `import spinal` stays light.
_LAZY = {
    "Client": "spinal.tools.client",
    "RequestFailed": "spinal.firmware_host.control.protocol",
    "load_config": "spinal.firmware_host.config",
    "run_episode": "spinal.device_sim.episode",
}
__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> object:
    if name not in _LAZY:
        raise AttributeError(f"module 'spinal' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(_LAZY[name]), name)
