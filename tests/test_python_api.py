"""The Python API a lab scripts experiments with (docs/python-api.md): `import spinal` stays light, and
every example in `spinal.Client`'s docstrings and in the doc page runs against a real daemon."""

from __future__ import annotations

import doctest
import re
import subprocess
import sys
from typing import Any

import pytest
from bundles import DEFAULT, variant
from conftest import ROOT, LiveDaemon

from spinal.tools import client as client_module

FINDER = doctest.DocTestFinder()
CLIENT_EXAMPLES = sorted(
    (t for t in FINDER.find(client_module, globs={}) if t.examples), key=lambda t: t.lineno or 0
)
PAGE = ROOT / "docs" / "python-api.md"


def run_doctest(test: doctest.DocTest) -> None:
    """Run one docstring's examples; a failing example fails the test with doctest's own report."""
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    report: list[str] = []
    runner.run(test, out=report.append)
    assert runner.tries == len(test.examples) and runner.failures == 0, "".join(report)


@pytest.fixture(scope="module")
def names(live: LiveDaemon, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """What the examples call ADDRESS, TOKEN, POLICY, OTHER and CONFIG, for this test's daemon."""
    tmp = tmp_path_factory.mktemp("api")
    other = tmp / "gain150.spol"
    other.write_bytes(variant(150.0, name="gain-150"))
    config = tmp / "finger.toml"
    config.write_text(
        (ROOT / "configs" / "finger.toml").read_text().split("[control]")[0]
        + f'[control]\nlisten = "{live.address}"\ntoken = "{live.token}"\n'
    )
    return {"ADDRESS": live.address, "TOKEN": live.token, "POLICY": str(DEFAULT), "OTHER": str(other),
            "CONFIG": str(config)}  # fmt: skip


def test_importing_spinal_imports_nothing_heavy() -> None:
    code = (
        "import sys, spinal\n"
        "heavy = ('numpy', 'msgpack', 'mujoco', 'onnxruntime', 'torch', 'gymnasium', 'spinal.tools')\n"
        "assert not [m for m in sys.modules if m.startswith(heavy)], sorted(sys.modules)\n"
        "spinal.Client\n"
        "light = ('numpy', 'mujoco', 'spinal.firmware_host.daemon')\n"
        "assert not [m for m in sys.modules if m.startswith(light)], sorted(sys.modules)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_the_client_has_an_example_for_every_public_method() -> None:
    public = [n for n, v in vars(client_module.Client).items() if not n.startswith("_") and callable(v)]
    with_examples = {t.name.rsplit(".", 1)[-1] for t in CLIENT_EXAMPLES}
    missing = [n for n in [*public, "from_config"] if n not in with_examples]  # a classmethod is not callable
    assert not missing and "Client" in with_examples, missing


@pytest.mark.parametrize("test", CLIENT_EXAMPLES, ids=[t.name.rsplit(".", 1)[-1] for t in CLIENT_EXAMPLES])
def test_client_docstring_example_runs_against_a_daemon(
    test: doctest.DocTest, live: LiveDaemon, names: dict[str, Any]
) -> None:
    live.ensure_running()  # the examples before may have e-stopped or disarmed it
    test.globs = {"Client": client_module.Client, **names}
    run_doctest(test)


def test_a_connection_the_daemon_closed_is_opened_again_once(live: LiveDaemon) -> None:
    """The channel closes a connection idle for 120 s; a script that waited longer carries on."""
    import socket

    with client_module.Client(live.address) as c:
        assert c.status()["mode"] == "realtime"
        c._conn._sock.shutdown(socket.SHUT_RDWR)  # type: ignore[union-attr]  # as the idle close leaves it
        assert c.status()["mode"] == "realtime"
    fresh = client_module.Client(live.address)
    fresh._conn.connect()
    fresh._conn._sock.shutdown(socket.SHUT_RDWR)  # type: ignore[union-attr]
    with pytest.raises(OSError):  # never used: not an idle close, nothing is sent twice
        fresh.status()


def page_examples(globs: dict[str, Any]) -> doctest.DocTest:
    """Every ```pycon block of docs/python-api.md, in order, as one session (line numbers the page's)."""
    text = PAGE.read_text()
    parser = doctest.DocTestParser()
    examples = []
    for block in re.finditer(r"```pycon\n(.*?)```", text, re.S):
        first_line = text.count("\n", 0, block.start(1))
        for example in parser.get_examples(block.group(1), PAGE.name):
            example.lineno += first_line
            examples.append(example)
    assert len(examples) >= 15
    return doctest.DocTest(examples, globs, PAGE.name, str(PAGE), 0, text)


def test_the_pages_examples_run_against_a_daemon(
    live: LiveDaemon, names: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(ROOT)  # the page's paths are the repository's, as in the README
    live.ensure_running()
    run_doctest(page_examples(dict(names)))


def test_the_readme_links_the_page() -> None:
    assert "(docs/python-api.md)" in (ROOT / "README.md").read_text()
