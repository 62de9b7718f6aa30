"""The rig registry: one `RigPlugin` per rig found by its `spinal.rigs` entry point, aliases resolved
through it (`spinal sim serve fes --pty` serves the FES bench), an unknown kind refused in one line
naming the installed ones, and each built-in rig's parts loading from its plug-in's references."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
from pathlib import Path

import pytest

from spinal.firmware_host import rigs
from spinal.firmware_host.plugin import PluginError, Ref, RigPlugin
from spinal.firmware_host.rig import ConfigError
from spinal.tools import cli

ROOT = Path(__file__).resolve().parents[1]
BUILT_IN = {"finger": (), "fes_elbow": ("fes",), "soft_arm": ("soft",)}


def test_the_built_in_rigs_are_found_by_their_entry_points() -> None:
    found = {p.kind: p for p in rigs.plugins()}
    for kind, aliases in BUILT_IN.items():
        assert isinstance(found[kind], RigPlugin) and found[kind].aliases == aliases
        assert rigs.distribution(kind) == "spinal"
        for name in (kind, *aliases):
            assert rigs.plugin(name) is found[kind]
        assert rigs.rig_sections(kind)[0] == "rig"


@pytest.mark.parametrize("kind", sorted(BUILT_IN))
def test_every_reference_of_a_built_in_rig_loads(kind: str) -> None:
    p = rigs.plugin(kind)
    refs = [r for r in (p.runtime, p.emulator, p.bench, p.doctor, p.status_panel, p.cli) if r is not None]
    refs += [*p.default_policies.values(), *p.device_tables.values()]
    assert p.runtime is not None and p.emulator is not None and p.bench is not None
    for ref in refs:
        ref.load()
    assert Path(p.bench.load()).is_file()


def test_an_unknown_kind_is_one_line_naming_the_installed_ones() -> None:
    with pytest.raises(ConfigError) as err:
        rigs.plugin("pendulumx")
    text = str(err.value)
    assert "\n" not in text and "'pendulumx'" in text
    assert f"must be one of {rigs.known_kinds()}" in text and "fes = fes_elbow" in text


def test_a_reference_says_what_is_wrong_with_it() -> None:
    with pytest.raises(PluginError, match="module:attribute"):
        Ref("spinal.firmware_host.plugin")
    with pytest.raises(PluginError, match="does not load"):
        Ref("spinal.firmware_host.plugin:Nothing").load()
    assert Ref("spinal.firmware_host.plugin:Ref.load").load() is Ref.load


def test_sim_serve_takes_an_alias_and_refuses_an_unknown_rig(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["sim", "serve", "pendulumx", "--pty"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("spinal sim serve: ") and "fes_elbow" in err and err.count("\n") == 1
    proc = subprocess.Popen(
        [sys.executable, "-m", "spinal", "sim", "serve", "fes", "--pty", "--duration", "30"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 120)
        assert ready, "no announcement within 120 s"
        where = json.loads(proc.stdout.readline())  # type: ignore[union-attr]
        assert where["kinds"] == {"fes": "fes_elbow"}
        assert where["buses"]["exoskeleton"]["address"].startswith("slcan:/dev/pts/")
        assert where["buses"]["stimulator"]["pty"].startswith("/dev/pts/")
    finally:
        proc.terminate()
        proc.wait(timeout=30)
