"""`--can ADDRESS` / `--can NAME=ADDRESS`: bus addresses given on the command line, for `run` and `doctor`."""

from __future__ import annotations

from spinal.firmware_host.config import ConfigError, DaemonConfig


def parse_can_overrides(values: list[str]) -> dict[str, str]:
    """`--can ADDRESS` (the only bus, under the name "") or `--can NAME=ADDRESS` (one of several)."""
    out: dict[str, str] = {}
    for v in values:
        name, sep, address = v.partition("=")
        if sep and ":" not in name:
            out[name] = address
        else:
            out[""] = v
    return out


def bus_overrides(config: DaemonConfig, values: list[str]) -> dict[str, str]:
    """The overrides by bus name; a bare ADDRESS needs a config with one bus."""
    overrides = parse_can_overrides(values)
    if "" in overrides:
        if len(config.buses) != 1:
            raise ConfigError("--can ADDRESS needs a single-bus config; use --can NAME=ADDRESS")
        overrides[config.buses[0].name] = overrides.pop("")
    return overrides
