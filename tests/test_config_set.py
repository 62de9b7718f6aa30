"""`--set SECTION.KEY=VALUE`: written into the config's TOML before it is checked, so the key tables judge
an override as they judge the file (one line naming the `--set`, exit 2), and a run with an override is
the run of the edited file, down to the telemetry."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from spinal.firmware_host.config import ConfigError, load_config
from spinal.firmware_host.config_overrides import parse_override
from spinal.tools import cli
from spinal.tools.telemetry import read

ROOT = Path(__file__).resolve().parents[1]
FINGER = ROOT / "configs" / "finger.toml"
FES = ROOT / "configs" / "fes.toml"


def one_line(err: str, prefix: str) -> str:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith(prefix), err
    assert "Traceback" not in err
    return lines[0]


def test_an_override_changes_the_loaded_config() -> None:
    base = load_config(FINGER)
    cfg = load_config(
        FINGER,
        [
            "loop.base_hz=400",
            "safety.cap_ma=1200",
            "emulator.seed=7",
            'bus.can0.address="inproc:elsewhere"',
            "tendons.FDS.node=9",
            "process.cpu_affinity=[0]",
            "process.mlockall=false",
            "control.listen=127.0.0.1:7555",  # not TOML: a bare string
        ],
    )
    assert (base.loop.base_hz, cfg.loop.base_hz) == (200.0, 400.0)
    assert cfg.rig().safety["cap_ma"] == 1200.0 and cfg.rig().emulator_section()["seed"] == 7
    assert cfg.bus("can0").address == "inproc:elsewhere" and cfg.process.cpu_affinity == (0,)
    assert cfg.process.mlockall is False and cfg.control.listen == "127.0.0.1:7555"
    assert {t.name: t.node_id for t in cfg.rig().tendons}["FDS"] == 9  # type: ignore[attr-defined]
    # Later overrides win; the file itself is untouched.
    assert load_config(FINGER, ["safety.cap_ma=1200", "safety.cap_ma=1300"]).rig().safety["cap_ma"] == 1300
    assert load_config(FINGER) == base


def test_values_are_toml_values() -> None:
    assert parse_override("a.b=2").value == 2 and parse_override("a.b=2.5").value == 2.5
    assert parse_override("a.b=true").value is True and parse_override("a.b=[1, 2]").value == [1, 2]
    assert parse_override('a.b="x y"').value == "x y" and parse_override("a.b=x").value == "x"
    assert parse_override("a.b.c = 1e3").path == ("a", "b", "c")
    for bad in ("a.b", "ab=1", "a..b=1", "a.b=[1", 'a.b="x', "a.b=1\nc = 2"):
        with pytest.raises(ConfigError, match=r"^--set "):
            parse_override(bad)


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("safety.cap_mA=1200", "--set safety.cap_mA=1200: [safety] unknown keys ['cap_mA']; known keys:"),
        ("safety.cap_ma=1e9", "--set safety.cap_ma=1e9: [safety] cap_ma = 1000000000.0: must be"),
        ("saftey.cap_ma=1", "--set saftey.cap_ma=1: unknown section [saftey]; known:"),
        ("loop.base_hz=fast", "--set loop.base_hz=fast: [loop] base_hz = 'fast': must be a finite number"),
        ("bus.can9.address=x", "--set bus.can9.address=x: no [[bus]] named 'can9'; there are ['can0']"),
        ("loop.base_hz=100", "--set loop.base_hz=100: [rig] rate_hz = 200.0: must be in"),  # a cross-check
    ],
)
def test_a_bad_override_is_the_files_error_naming_the_set(override: str, words: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(FINGER, ["emulator.seed=2", override, "safety.floor_ma=250"])
    assert str(err.value).startswith(words), err.value


def test_a_file_refused_on_its_own_keeps_its_own_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(FINGER.read_text().replace("cap_ma = 1800.0", "cap_ma = 1e9"))
    with pytest.raises(ConfigError) as err:
        load_config(bad, ["emulator.seed=2"])
    assert str(err.value).startswith("[safety] cap_ma = 1000000000.0"), err.value


COMMANDS = {
    "run": ["run", str(FINGER), "--lockstep", "--duration", "0.1"],
    "doctor": ["doctor", str(FINGER), "--listen", "0.1"],
    "config check": ["config", "check", str(FINGER)],
    "sim serve": ["sim", "serve", "--config", str(FINGER), "--duration", "0.1"],
    "sim serve bench": ["sim", "serve", "finger", "--duration", "0.1"],
    "tune pid": ["tune", "pid", "--config", str(FES), "--subject", "1"],
    "evaluate fes": ["evaluate", "fes", "--config", str(FES), "--subject", "1"],
    "sysid fes": ["sysid", "fes", "--config", str(FES), "--subject", "1"],
}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(
    ("override", "words"),
    [("loop.base_hzz=1", "[loop] unknown keys ['base_hzz']"), ("loop.base_hz=0.5", "[loop] base_hz = 0.5")],
    ids=["unknown-key", "out-of-range"],
)
def test_every_command_refuses_a_bad_override_in_one_line_with_exit_2(
    command: str, override: str, words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main([*COMMANDS[command], "--set", override]) == 2
    line = one_line(capsys.readouterr().err, f"spinal {command.removesuffix(' bench')}: --set {override}: ")
    assert words in line, line


def _copy_configs(tmp_path: Path) -> Path:
    """The shipped finger config and its policies in a folder of the test's own, to edit."""
    folder = tmp_path / "configs"
    folder.mkdir()
    shutil.copy(FINGER, folder / "finger.toml")
    (folder / "policies").symlink_to(FINGER.parent / "policies")
    return folder / "finger.toml"


def _lockstep(config: Path, telemetry: Path, *sets: str, capsys: pytest.CaptureFixture[str]) -> dict:
    argv = ["run", str(config), "--lockstep", "--duration", "1", "--json", "--telemetry", str(telemetry)]
    assert cli.main(argv + [f"--set={s}" for s in sets]) == 0
    return json.loads(capsys.readouterr().out)


def test_a_lockstep_run_with_set_is_the_run_of_the_edited_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = _copy_configs(tmp_path)
    edited = config.with_name("edited.toml")
    text = config.read_text()
    for old, new in (("slew_ma_per_tick = 200.0", "slew_ma_per_tick = 50.0"), ("seed = 1\n", "seed = 4\n")):
        assert old in text
        text = text.replace(old, new)
    edited.write_text(text)
    plain = _lockstep(config, tmp_path / "plain.tlm", capsys=capsys)
    by_file = _lockstep(edited, tmp_path / "file.tlm", capsys=capsys)
    sets = ("safety.slew_ma_per_tick=50", "emulator.seed=4")
    by_set = _lockstep(config, tmp_path / "set.tlm", *sets, capsys=capsys)
    rows = {name: read(tmp_path / f"{name}.tlm").rows for name in ("plain", "file", "set")}
    assert rows["set"].tobytes() == rows["file"].tobytes(), "the same run, bit for bit"
    assert rows["set"].tobytes() != rows["plain"].tobytes(), "and not the run of the unedited file"
    step = {name: np.abs(np.diff(r["command"], axis=0)).max() for name, r in rows.items()}
    assert step["set"] <= 50.0 < step["plain"], f"the override reached the limiter: {step}"
    task = [run["rigs"]["finger"]["task"] for run in (by_set, by_file, plain)]
    assert task[0] == task[1] != task[2], task


def test_a_real_time_run_hands_its_overrides_to_the_emulator_process(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The emulated bench is wired from the same overrides (`spinal sim serve --set`): FDS moved to node 9
    arms only if the emulator's FDS board answers as node 9 too."""
    argv = ["run", str(_copy_configs(tmp_path)), "--duration", "4", "--json", "--no-control"]
    # A loaded machine may stall the loop: timing faults have tests of their own, not this one.
    relaxed = [
        "safety.arming_timeout_s=5",
        "safety.heartbeat_timeout_s=10",
        "safety.encoder_max_age_periods=100",
    ]
    code = cli.main([*argv, *(f"--set={s}" for s in relaxed), "--set", "tendons.FDS.node=9"])
    out, err = capsys.readouterr()
    assert code != 2, err
    summary = json.loads(out)
    rig = summary["rigs"]["finger"]
    assert not rig.get("arming_timeouts") and code != cli.EXIT_ARMING_TIMEOUT, rig["safety_transitions"]
    assert any(t["to"] == "RUNNING" for t in rig["safety_transitions"]), rig["safety_transitions"]
