"""MCAP recordings (docs/live-view.md): `spinal run --mcap` and `spinal telemetry export --mcap` write one
channel per signal group of each rig, JSON messages with JSON Schemas, every message's log time the t_ns
of its tick; read back here with the `mcap` library and checked against the telemetry rows, for each
rig kind and for two rigs in one loop."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from conftest import ROOT
from mcap.reader import make_reader

from spinal.tools.cli import main
from spinal.tools.mcap_export import events, summary_beside, write_mcap
from spinal.tools.telemetry import Telemetry, read

RUNS = {
    "finger": ("finger.toml", ["finger"]),
    "fes_elbow": ("fes.toml", ["fes"]),
    "soft_arm": ("soft.toml", ["soft_arm"]),
    "two_rigs": ("finger_fes.toml", ["finger", "fes"]),
}
GROUPS = {"observed": "observed", "requested": "actuated", "command": "actuated", "supervised": "supervised"}


@pytest.fixture(scope="module", params=sorted(RUNS))
def run(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A short lockstep run of a shipped config with --telemetry and --mcap, and its summary."""
    config, rigs = RUNS[request.param]
    tmp = tmp_path_factory.mktemp(request.param)
    out = tmp / "run.mcap"
    argv = ["run", str(ROOT / "configs" / config), "--lockstep", "--duration", "1.5", "--seed", "4"]
    code = main([*argv, "--telemetry", str(tmp / "run.tlm"), "--mcap", str(out), "--json"])
    assert code == 0
    summary = json.loads((tmp / "run.tlm.stats.json").read_text())["summary"]
    tlms = {name: read(summary["rigs"][name]["telemetry"]["path"]) for name in rigs}
    return {"tmp": tmp, "mcap": out, "summary": summary, "tlms": tlms}


def read_back(path: Path) -> dict[str, Any]:
    """Everything the file holds, as a reader sees it."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary section: readers could not seek"
        messages = [
            (ch.topic, m.log_time, m.publish_time, json.loads(m.data)) for _, ch, m in reader.iter_messages()
        ]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        header = reader.get_header()
    return {
        "channels": {c.topic: c for c in summary.channels.values()},
        "schemas": summary.schemas,
        "messages": messages,
        "metadata": metadata,
        "header": header,
    }


def nested(message: dict[str, Any], name: str) -> Any:
    for part in name.split("."):
        message = message[part]
    return message


def same(value: Any, expected: float) -> bool:
    """A message value against the row's: non-finite values are written as null."""
    return value is None if not math.isfinite(expected) else value == expected


def expected_topics(tlm: Telemetry) -> set[str]:
    rig, meta = tlm.meta["rig"], tlm.meta
    groups = [g for g, table in GROUPS.items() if meta["signals"][table]]
    groups += ["loop", "safety", "events"] + (["task"] if meta["extras"] else [])
    return {f"/{rig}/{g}" for g in groups}


def test_channels_and_schemas(run: dict[str, Any]) -> None:
    got = read_back(run["mcap"])
    expected = set().union(*(expected_topics(t) for t in run["tlms"].values()))
    assert set(got["channels"]) == expected
    for topic, channel in got["channels"].items():
        schema = got["schemas"][channel.schema_id]
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        rig, group = topic.strip("/").split("/")
        assert schema.name == ("foxglove.Log" if group == "events" else f"spinal.{rig}.{group}")
        assert json.loads(schema.data)["type"] == "object"
        assert channel.metadata["rig"] == rig
    assert got["header"].library.startswith("spinal ")


def test_every_message_follows_its_schema(run: dict[str, Any]) -> None:
    got = read_back(run["mcap"])
    validators = {
        topic: jsonschema.Draft202012Validator(json.loads(got["schemas"][c.schema_id].data))
        for topic, c in got["channels"].items()
    }
    for topic, _, _, message in got["messages"]:
        validators[topic].validate(message)


def test_values_and_log_times_match_the_telemetry_rows(run: dict[str, Any]) -> None:
    got = read_back(run["mcap"])
    times = [t for _, t, _, _ in got["messages"]]
    assert times == sorted(times), "messages are not in log-time order"
    for rig, tlm in run["tlms"].items():
        rows, meta = tlm.rows, tlm.meta
        by_topic: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
        for topic, log_time, publish_time, message in got["messages"]:
            if topic.startswith(f"/{rig}/"):
                by_topic.setdefault(topic.split("/")[2], []).append((log_time, publish_time, message))
        assert len(rows) >= 30
        for group, table in GROUPS.items():
            signals = meta["signals"][table]
            if not signals:
                assert group not in by_topic
                continue
            assert len(by_topic[group]) == len(rows)
            for i, (log_time, publish_time, message) in enumerate(by_topic[group]):
                assert log_time == publish_time == int(rows["t_ns"][i])
                assert message["tick"] == int(rows["tick"][i])
                for j, (name, _unit) in enumerate(signals):
                    assert same(nested(message, name), float(rows[group][i][j])), (group, i, name)
        states = meta["states"]
        for i, (log_time, _, message) in enumerate(by_topic["safety"]):
            assert log_time == int(rows["t_ns"][i])
            assert message["state"] == int(rows["state"][i])
            assert message["state_name"] == states[int(rows["state"][i])]
            assert message["policy_seq"] == int(rows["policy_seq"][i])
        for i, (_, _, message) in enumerate(by_topic["loop"]):
            for name in ("tick", "t_ns", "lateness_ns", "exec_ns", "missed"):
                assert message[name] == int(rows[name][i])
        for i, (_, _, message) in enumerate(by_topic["task"]):
            for name, _unit in meta["extras"]:
                assert same(message[name], float(rows[name][i])), (name, i)
        assert {m["state_name"] for _, _, m in by_topic["safety"]} >= {"IDLE", "RUNNING"}


def test_events_are_the_runs_transitions_and_activations(run: dict[str, Any]) -> None:
    got = read_back(run["mcap"])
    for rig, tlm in run["tlms"].items():
        rig_summary = run["summary"]["rigs"][rig]
        logged = [(t, m) for topic, t, _, m in got["messages"] if topic == f"/{rig}/events"]
        transitions = rig_summary["safety_transitions"]
        activations = rig_summary["activations"]
        assert len(logged) == len(transitions) + len(activations) >= 3
        texts = [m["message"] for _, m in logged]
        for tr in transitions:
            text = f"{tr['from']} → {tr['to']}: {tr['cause']}"
            t, message = logged[texts.index(text)]
            row = int(np.flatnonzero(tlm.rows["tick"] == tr["tick"])[0])
            assert t == int(tlm.rows["t_ns"][row]), "an event's log time is its tick's t_ns"
            assert message["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
            assert message["name"] == rig and message["level"] == 2
        assert any(text.startswith(f"policy {activations[0]['name']} v") for text in texts)


def test_metadata_holds_each_rigs_header(run: dict[str, Any]) -> None:
    metadata = read_back(run["mcap"])["metadata"]
    assert set(metadata) == {f"spinal.rig.{rig}" for rig in run["tlms"]}
    for rig, tlm in run["tlms"].items():
        record = metadata[f"spinal.rig.{rig}"]
        assert record["kind"] == tlm.meta["kind"]
        assert json.loads(record["signals"]) == tlm.meta["signals"]
        assert json.loads(record["policy"]) == tlm.meta["policy"]


def test_export_from_the_files_writes_the_same_bytes(
    run: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    """`telemetry export --mcap` after the run, from the .tlm files and the .stats.json beside them."""
    out = run["tmp"] / "exported.mcap"
    files = [str(t.path) for t in run["tlms"].values()]
    assert main(["telemetry", "export", *files, "--mcap", str(out)]) == 0
    assert f"wrote {out} (" in capsys.readouterr().out
    assert out.read_bytes() == run["mcap"].read_bytes()


def test_safe_and_estop_are_warnings_and_errors(run: dict[str, Any]) -> None:
    tlm = next(iter(run["tlms"].values()))
    tick = int(tlm.rows["tick"][-1])
    summary = {
        "activations": [],
        "safety_transitions": [
            {"tick": tick, "t_s": 0.0, "from": "RUNNING", "to": "SAFE", "cause": "FDP encoder stale"},
            {"tick": tick, "t_s": 0.0, "from": "SAFE", "to": "ESTOP", "cause": "hand in the rig"},
        ],
    }
    assert [(level, text) for _, level, text in events(tlm, summary)] == [
        (3, "RUNNING → SAFE: FDP encoder stale"),
        (4, "SAFE → ESTOP: hand in the rig"),
    ]


def test_a_run_without_telemetry_still_writes_its_mcap(tmp_path: Path) -> None:
    out = tmp_path / "only.mcap"
    argv = [
        "run",
        str(ROOT / "configs" / "finger.toml"),
        "--lockstep",
        "--duration",
        "0.5",
        "--mcap",
        str(out),
    ]
    assert main(argv) == 0
    got = read_back(out)
    assert len([m for m in got["messages"] if m[0] == "/finger/observed"]) > 50
    assert list(tmp_path.iterdir()) == [out], "the scratch telemetry is not left behind"


def test_refusals_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    not_tlm = tmp_path / "x.tlm"
    not_tlm.write_bytes(b"not telemetry")
    assert main(["telemetry", "export", str(not_tlm), "--mcap", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("spinal telemetry export: ") and "\n" not in err
    assert main(["telemetry", "export", str(not_tlm), str(not_tlm), "--csv", str(tmp_path / "x.csv")]) == 2
    assert "--csv takes one .tlm file, got 2" in capsys.readouterr().err
    config = str(ROOT / "configs" / "finger.toml")
    assert main(["run", config, "--lockstep", "--duration", "0.1", "--mcap", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("spinal run: --mcap: ") and "is a folder" in err and "\n" not in err


def test_without_the_mcap_package_the_error_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "mcap", None)
    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    config = str(ROOT / "configs" / "finger.toml")
    assert main(["run", config, "--lockstep", "--duration", "0.1", "--mcap", str(tmp_path / "a.mcap")]) == 2
    assert capsys.readouterr().err.strip() == (
        "spinal run: --mcap: MCAP export needs the mcap package: pip install 'spinal[view]'"
    )


def test_two_files_of_one_rig_are_refused(run: dict[str, Any], tmp_path: Path) -> None:
    tlm = next(iter(run["tlms"].values()))
    with pytest.raises(ValueError, match="give each rig once"):
        write_mcap([tlm, tlm], tmp_path / "twice.mcap")
    assert summary_beside(tmp_path / "none.tlm") is None
