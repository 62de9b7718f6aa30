"""The FES rig's config: sections parsed and checked with the key in every error, policy envelopes that
may only narrow, the bus budgets (the stimulator's serial bytes at its baud rate), the signal table,
and the default policy file rebuilt byte for byte."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from fes_lockstep_util import FES_CONFIG, ROOT

from spinal.firmware_host.config import ConfigError, DaemonConfig, load_config, parse_config
from spinal.firmware_host.daemon import DaemonError, check_bus_loads, compute_bus_loads
from spinal.firmware_host.policy_loader import PolicyRejected, load_for_rig
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rig import EnvelopeError
from spinal.firmware_host.rigs import known_kinds, rig_sections
from spinal.firmware_host.rigs.fes_elbow.spec import FesSpec
from spinal.firmware_host.transports.bus_load import SerialLoad
from spinal.policies import fes_signals
from spinal.policies.bundle import pack_bundle, read_bundle


def raw() -> dict[str, Any]:
    return tomllib.loads(FES_CONFIG.read_text())


def parse(doc: dict[str, Any]) -> DaemonConfig:
    return parse_config(doc, FES_CONFIG.parent)


def changed(section: str, **values: Any) -> dict[str, Any]:
    doc = raw()
    doc[section] = {**doc.get(section, {}), **values}
    return doc


def test_the_shipped_config_parses() -> None:
    cfg = load_config(FES_CONFIG)
    spec = cfg.rig()
    assert isinstance(spec, FesSpec) and "fes_elbow" in known_kinds()
    assert spec.rate_hz == 25.0 and spec.divisor(cfg.loop.base_hz) == 1
    assert spec.channel_numbers == {"biceps": 0, "triceps": 1}
    assert spec.emulated_subject == 1 and spec.subject["target_deg"] == 120.0
    assert set(rig_sections("fes_elbow")) == {
        "rig",
        "subject",
        "stimulator",
        "exoskeleton",
        "safety",
        "policy",
        "emulator",
    }


@pytest.mark.parametrize(
    ("section", "values", "message"),
    [
        ("subject", {"biceps_current_max_ma": 131.0}, "biceps_current_max_ma = 131.0: must be"),
        ("subject", {"triceps_current_max_ma": 0.0}, "triceps_current_max_ma = 0.0"),
        ("subject", {"pulse_width_max_us": 5000.0}, "pulse_width_max_us = 5000.0"),
        ("subject", {"target_deg": 45.0}, "target_deg = 45.0"),
        ("subject", {"cap": 3}, "unknown keys ['cap']"),
        ("stimulator", {"triceps_channel": 0}, "biceps_channel and triceps_channel must differ"),
        ("stimulator", {"biceps_channel": 4}, "biceps_channel = 4"),
        ("stimulator", {"bus": "exoskeleton"}, "not a serial [[bus]]"),
        ("stimulator", {"ack_timeout_s": 0.5}, "must not exceed the time the goniometer's reading may take"),
        ("exoskeleton", {"bus": "stimulator"}, "not a can [[bus]]"),
        ("exoskeleton", {"node_id": 1}, "node_id and host_node_id must differ"),
        ("exoskeleton", {"host_heartbeat_ms": 50}, "whole number of rig periods"),
        ("exoskeleton", {"consumer_heartbeat_ms": 60}, "at least two host heartbeats"),
        ("safety", {"angle_min_deg": 130.0}, "target_deg = 120.0: outside the elbow range"),
        ("safety", {"angle_min_deg": 190.0}, "angle_min_deg = 190.0"),
        ("safety", {"brake_tolerance_deg": 0.0}, "brake_tolerance_deg = 0.0"),
        ("rig", {"rate_hz": 10.0}, "integer multiple"),
        ("emulator", {"subject": 0}, "subject = 0"),
    ],
)
def test_a_bad_value_is_refused_with_its_key(section: str, values: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse(changed(section, **values))
    assert message in str(err.value)


def test_a_misspelt_section_is_refused() -> None:
    doc = raw()
    doc["stimulater"] = {}
    with pytest.raises(ConfigError, match=r"unknown section \[stimulater\]"):
        parse(doc)


def test_the_signal_table_is_what_the_policies_bind_to() -> None:
    table = load_config(FES_CONFIG).rig().signals()
    observed = dict(table.observed_spec)
    for s in fes_signals.OBSERVATIONS:
        assert observed[s.name] == s.unit
    assert [(s.name, s.unit) for s in fes_signals.ACTIONS] == table.actuated_spec
    assert [n for n, _ in table.supervised_spec] == [
        "elbow.brake",
        "shoulder_rotation.brake",
        "shoulder_elevation.brake",
    ]


def test_envelopes_may_only_narrow() -> None:
    spec = load_config(FES_CONFIG).rig()
    limits = spec.envelope_limits({"triceps.current_mA": {"max": 6.0}, "co_stimulation": True})
    assert limits.describe()["triceps.current_mA"] == {"min": 0.0, "max": 6.0}
    assert limits.co_stimulation and not spec.envelope_limits({}).co_stimulation
    for envelope, message in [
        ({"triceps.current_mA": {"max": 9.5}}, "above the rig's 9"),
        ({"biceps.pulse_width_us": {"max": 600.0}}, "above the rig's 500"),
        ({"biceps.pulse_width_us": {"slew_per_tick": 10.0}}, "no slew limit"),
        ({"biceps.pulse_width_us": {"min": 100.0}}, "min must be 0"),
        ({"co_stimulation": "yes"}, "must be true or false"),
        ({"elbow.angle_deg": {"max": 1.0}}, "not an action of this rig"),
    ]:
        with pytest.raises(EnvelopeError, match=message):
            spec.envelope_limits(envelope)
    strict = replace(spec, safety={**spec.safety, "allow_co_stimulation": False})
    with pytest.raises(EnvelopeError, match="allow_co_stimulation = false"):
        strict.envelope_limits({"co_stimulation": True})


def test_a_policy_whose_envelope_is_wider_than_the_subject_is_refused_at_load() -> None:
    cfg = parse(changed("subject", triceps_current_max_ma=5.0))
    data = (ROOT / "configs" / "policies" / "fes_pid_default.spol").read_bytes()
    with pytest.raises(PolicyRejected, match=r"triceps.current_mA max 9 is above the rig's 5"):
        load_for_rig(data, cfg.rig(), cfg.loop.base_hz)


def test_the_stimulators_serial_budget_at_its_baud_rate() -> None:
    cfg = load_config(FES_CONFIG)
    (load,) = [x for x in compute_bus_loads(cfg) if isinstance(x, SerialLoad)]
    # Worst case a tick: two executed 3-point configs and their acks, every body byte stuffed.
    per_tick = sm.serial_bytes_per_tick(2)
    assert per_tick == 2 * (sm.packet_bytes(13) + sm.packet_bytes(3)) == 120
    assert load.bytes_per_s == per_tick * 25.0
    assert load.share == pytest.approx(per_tick * 25.0 * 11 / 3_000_000)  # 8N2 at 3 Mbaud: 1.1 %
    slow = parse({**raw(), "bus": [{**raw()["bus"][0], "baud": 19200}, raw()["bus"][1]]})
    with pytest.raises(
        DaemonError, match=r"bus stimulator: 3000 bytes/s at 19200 baud uses 172% of the line"
    ):
        check_bus_loads(slow)


def test_the_default_policy_file_is_rebuilt_byte_for_byte(tmp_path: Path) -> None:
    from spinal.tools.cli import main

    out = tmp_path / "pid.spol"
    assert main(["policy", "fes-pid", "--config", str(FES_CONFIG), "--out", str(out)]) == 0
    shipped = ROOT / "configs" / "policies" / "fes_pid_default.spol"
    assert out.read_bytes() == shipped.read_bytes()
    bundle = read_bundle(shipped)
    assert bundle.manifest.kind == "pid" and "by hand" in bundle.manifest.provenance["trainer"]
    other = tmp_path / "other.spol"
    assert main(["policy", "fes-pid", "--config", str(FES_CONFIG), "--out", str(other), "--kp", "3"]) == 0
    assert other.read_bytes() != shipped.read_bytes()
    assert pack_bundle(bundle.manifest, bundle.payload) == shipped.read_bytes()
