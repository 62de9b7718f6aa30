"""Issue 17's papercuts for a new user: strict JSON everywhere, files a shared lab account can read, the
shipped daemons side by side, and an idle emulated ODrive that keeps broadcasting at its rate."""

from __future__ import annotations

import json
import math
import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from spinal.firmware_host.config import load_config
from spinal.policies.bundle import atomic_write
from spinal.rt import strict_json

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("rt", "firmware_host", "policies", "device_sim", "tools", "bench")


def strict_loads(text: str) -> object:
    """json.loads that refuses NaN, Infinity and -Infinity, as strict readers do."""

    def refuse(name: str) -> object:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_strict_json_writes_null_for_every_non_finite_value(tmp_path: Path) -> None:
    doc = {
        "nan": float("nan"),
        "inf": [math.inf, -math.inf, 1.5],
        "numpy": {"f": np.float64("nan"), "i": np.int32(3), "a": np.array([1.0, np.nan])},
        "path": tmp_path,
        "bytes": b"\x01\xff",
        "nested": ({"x": np.float32("inf")},),
    }
    with pytest.raises(ValueError):
        strict_loads(json.dumps({"x": float("nan")}))  # the reader below does reject bare NaN
    back = strict_loads(strict_json.dumps(doc))
    assert back == {
        "nan": None,
        "inf": [None, None, 1.5],
        "numpy": {"f": None, "i": 3, "a": [1.0, None]},
        "path": str(tmp_path),
        "bytes": "01ff",
        "nested": [{"x": None}],
    }
    assert strict_loads(strict_json.write(tmp_path / "d" / "x.json", doc).read_text()) == back


def test_every_json_writer_goes_through_the_strict_helper() -> None:
    """json.dumps/json.dump write bare NaN; only rt/strict_json.py may call them."""
    offenders = []
    for layer in LIBRARY:
        for path in (ROOT / layer).rglob("*.py"):
            if path == ROOT / "rt" / "strict_json.py" or "mutation" in path.parts:
                continue  # bench/mutation writes mutmut's own TOML lists, no floats
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if re.search(r"\bjson\.dumps?\(", line):
                    offenders.append(f"{path.relative_to(ROOT)}:{n}")
    assert not offenders, offenders


def test_written_files_are_readable_by_the_lab_account(tmp_path: Path) -> None:
    """atomic_write (every policy and FES JSON file) gives 0666 less the umask, not mkstemp's 0600."""
    old = os.umask(0o022)
    try:
        atomic_write(tmp_path / "p.spol", b"x")
        os.umask(0o027)
        atomic_write(tmp_path / "q.spol", b"x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "p.spol").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "q.spol").stat().st_mode) == 0o640


def test_the_shipped_daemons_can_run_side_by_side() -> None:
    """Every shipped config with a control channel listens on its own port and socket."""
    seen: dict[str, str] = {}
    for path in sorted((ROOT / "configs").glob("*.toml")):
        control = load_config(path).control
        if not control.enabled:
            continue
        for where in (control.listen, str(control.unix_socket)):
            assert where not in seen, f"{path.name} and {seen[where]} both use {where}"
            seen[where] = path.name
    assert {"fes.toml", "soft.toml", "finger.toml", "finger_fes.toml"} <= set(seen.values())


def _encoder_rate(pty: str, window_s: float) -> float:
    """Encoder estimates of node 1 (id 0x029) per second on the adapter, with nothing sent to it after
    the adapter's open commands. Read all along, so no backlog in the pty inflates the count."""
    import can

    bus = can.Bus(interface="slcan", channel=pty, bitrate=1_000_000, sleep_after_open=0.0)
    try:
        start = time.monotonic() + 1.0  # past sim serve's 0.5 s idle detection
        n = 0
        while (now := time.monotonic()) < start + window_s:
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x029 and now >= start:
                n += 1
        return n / window_s
    finally:
        bus.shutdown()


def test_an_idle_emulated_odrive_broadcasts_at_its_configured_rate() -> None:
    """configs/finger.toml: encoder_hz = 200. With no host sending, sim serve used to step at 20 Hz."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "spinal", "sim", "serve", "finger", "--pty", "--duration", "60"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        info = strict_loads(proc.stdout.readline())
        assert isinstance(info, dict)
        # The bench's encoder_hz is 200. A loaded machine delays the emulator's steps (a late step sends
        # one estimate, not a backlog), so take the best of three windows; the old idle rate was 20 Hz.
        rates = []
        for _ in range(3):
            rates.append(_encoder_rate(info["pty"], window_s=2.0))
            if rates[-1] > 100.0:
                break
        assert 100.0 < max(rates) < 220.0, f"{rates} encoder frames/s while idle"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_shadow_that_compared_nothing_says_so(finger_config) -> None:  # type: ignore[no-untyped-def]
    """Started while the rig is SAFE, a shadow compares no tick: its report has no divergence figures
    (not 0.0, which reads as identical) and `spinal status` says nothing was compared."""
    import io

    from bundles import variant
    from rich.console import Console

    from spinal.firmware_host.policy_loader import load_policy
    from spinal.firmware_host.shadow import ShadowRun
    from spinal.tools.status_view import render

    spec = finger_config.rig()
    shadow = ShadowRun(
        load_policy(variant(400.0, name="candidate"), finger_config), spec.signals().actuated_spec
    )
    report = shadow.report()
    assert report["ticks_compared"] == 0
    assert report["mean_abs_diff"] is None and report["max_abs_diff"] is None
    assert set(report["per_action_max_abs_diff"].values()) == {None}
    strict_loads(strict_json.dumps(report))
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(render({"state": "SAFE", "shadow": report}))
    text = console.export_text()
    assert "nothing compared" in text, text
    assert "0.0" not in text and "divergence mean" not in text, text


def test_the_fes_summary_names_its_frame_counts_readably() -> None:
    """The text summary's `frames` lines: a line per device, names and counts, never a Python dict."""
    out = subprocess.run(
        [sys.executable, "-m", "spinal", "run", str(ROOT / "configs" / "fes.toml"), "--lockstep",
         "--duration", "1"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    at = next(k for k, line in enumerate(lines) if line.strip().startswith("frames"))
    block = lines[at : at + 3]
    assert block[1].split()[0] == "stimulator" and block[2].split()[0] == "exoskeleton", block
    assert "pulses (triceps" in block[1] and "science mode 4.0.0" in block[1], block
    assert not any(c in line for line in block for c in "{}'"), block


def test_evaluate_fes_refuses_in_one_line_what_it_cannot_evaluate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With nothing named it evaluates the policy files there are (tests/test_docs_commands.py runs the
    README chain); with no file at all, or a named task's file missing, it says which, in one line."""
    from spinal.tools.cli import main

    empty = tmp_path / "policies"
    empty.mkdir()
    assert main(["evaluate", "fes", "--policies", str(empty), "--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"spinal evaluate fes: missing in {empty}: fes_ppo_s1-low.spol") and "\n" not in err
    (empty / "fes_pid_s1-high.spol").write_bytes(b"")  # present: the refusal names only the PPO file
    argv = ["evaluate", "fes", "--policies", str(empty), "--task", "s1-high", "--out", str(tmp_path / "e")]
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == f"spinal evaluate fes: missing in {empty}: fes_ppo_s1-high.spol"
    assert not (tmp_path / "e").exists()


@pytest.mark.parametrize(
    "argv",
    [["sysid", "fes"], ["tune", "pid"], ["evaluate", "fes"], ["identify", "soft"], ["evaluate", "soft"]],
)
def test_a_host_tool_with_a_missing_config_says_so_in_one_line(argv: list[str], tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "spinal", *argv, "--config", "nope.toml", "--out", str(tmp_path / "o")],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(f"spinal {' '.join(argv)}: config file not found: ") and "nope.toml" in last, last
