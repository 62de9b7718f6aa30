"""The hardware pages say what the code does: the exoskeleton's object table is the EDS, every quoted
frame is what the codecs and a real (lockstep) run put on the wire, the check scripts the pages give
run against the emulator, and every plain `sh` command of the pages runs."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import canopen
import pytest

from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = ("fes-stimulator", "exoskeleton-board", "soft-arm-bus", "host-setup", "real-boards")


def page(name: str) -> str:
    return (DOCS / f"{name}.md").read_text()


def test_every_hardware_page_is_linked_from_the_readme_and_the_odrive_page() -> None:
    readme, boards = (ROOT / "README.md").read_text(), page("real-boards")
    for name in PAGES:
        assert len(page(name)) > 3000, name
        assert f"docs/{name}.md" in readme, name
        if name != "real-boards":
            assert f"]({name}.md" in boards, name


def blocks(text: str) -> list[tuple[str, str]]:
    """(info string, body) of every fenced block."""
    return re.findall(r"^```([^\n]*)\n(.*?)^```", text, re.S | re.M)


def test_blocks_that_need_a_board_or_root_are_marked() -> None:
    """A `sh` block is either runnable here or says what it needs; sudo is never in a plain one."""
    for name in PAGES:
        for info, body in blocks(page(name)):
            if info.split(" ")[0] in ("sh", "python"):
                assert info in ("sh", "sh hardware", "sh root", "python hardware"), (name, info)
                if info == "sh":
                    assert "sudo" not in body and "/dev/tty" not in body, (name, body)


def test_every_plain_sh_command_of_the_pages_runs() -> None:
    for name in PAGES:
        for info, body in blocks(page(name)):
            if info != "sh":
                continue
            for line in body.splitlines():
                command = line.split("  #")[0].strip()
                if not command:
                    continue
                out = subprocess.run(
                    shlex.split(command), cwd=ROOT, capture_output=True, text=True, timeout=300
                )
                assert out.returncode == 0, (name, command, out.stderr[-2000:])


# --- the exoskeleton board ---------------------------------------------------------------------------------


def od_rows() -> list[list[str]]:
    section = page("exoskeleton-board").split("## 2. The object dictionary")[1].split("## 3.")[0]
    rows = [line.strip("|").split("|") for line in section.splitlines() if line.startswith("| 0x")]
    return [[cell.strip() for cell in row] for row in rows]


def test_the_object_table_is_the_eds() -> None:
    od = canopen.import_od(str(ex.EDS_PATH), ex.DEFAULT_NODE_ID)
    expected = {}
    for index in od:
        obj = od[index]
        members = [obj] if isinstance(obj, canopen.objectdictionary.ODVariable) else [obj[s] for s in obj]
        for var in members:
            expected[var.index, var.subindex] = var
    rows = od_rows()
    assert len(rows) == len(expected)
    for index, sub, name, dtype, access, default, pdo, _meaning in rows:
        var = expected[int(index, 16), int(sub)]
        assert name == var.name, (index, sub)
        assert dtype == co.DataType(var.data_type).name, (index, sub)
        assert access == var.access_type, (index, sub)
        assert pdo == ("yes" if var.pdo_mappable else "no"), (index, sub)
        shown: Any = default.strip('"') if default.startswith('"') else int(default, 0)
        assert shown == var.default, (index, sub)


def test_the_startup_frames_are_the_drivers() -> None:
    node, host = ex.DEFAULT_NODE_ID, ex.HOST_NODE_ID
    u32 = co.encode_value(co.DataType.UNSIGNED32, ex.consumer_heartbeat_value(host, 100))
    u16 = co.encode_value(co.DataType.UNSIGNED16, 100)
    sent = [
        co.encode_nmt(co.NmtCommand.RESET_COMMUNICATION, node),
        co.encode_sdo_download_request(node, ex.CONSUMER_HEARTBEAT, 1, u32),
        co.encode_sdo_download_request(node, ex.PRODUCER_HEARTBEAT, 0, u16),
        co.encode_sdo_upload_request(node, ex.IDENTITY, 2),
        co.encode_nmt(co.NmtCommand.START, node),
    ]
    section = page("exoskeleton-board").split("## 4.")[1].split("What latches")[0]
    quoted = re.findall(r"\| `([0-9A-F]{3}#[0-9A-F]*)` \|", section)
    assert quoted == [f"{cob:03X}#{data.hex().upper()}" for cob, data in sent]


def test_the_can_log_excerpt_is_a_real_run(tmp_path: Path) -> None:
    log = tmp_path / "fes.log"
    out = subprocess.run(
        [sys.executable, "-m", "spinal", "run", "configs/fes.toml", "--lockstep", "--duration", "1",
         "--no-control", "--can-log", str(log), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    excerpt = page("exoskeleton-board").split("candump format;")[1].split("```\n")[1].splitlines()
    lines = log.read_text().splitlines()
    position = 0
    for line in excerpt:  # in the log, in this order (the page leaves lines out between)
        position = lines.index(line, position) + 1


# --- the stimulator ----------------------------------------------------------------------------------------


def test_every_sciencemode_frame_on_the_stimulator_page_frames_and_decodes() -> None:
    text = page("fes-stimulator")
    frames = re.findall(r"F0(?: [0-9A-F]{2})+ 0F", text)
    assert len(frames) >= 5
    for frame in frames:
        framer = sm.Framer()
        (packet,) = framer.feed(bytes.fromhex(frame))
        assert not isinstance(sm.decode(packet), sm.DecodeError), frame
    startup = [sm.GetDeviceId(), sm.GetExtendedVersion(), sm.GetStimStatus(), sm.LlInit()]
    assert frames[:4] == [" ".join(f"{b:02X}" for b in sm.encode(msg, n)) for n, msg in enumerate(startup)]
    assert frames[4] == " ".join(f"{b:02X}" for b in sm.encode_biphasic_config(4, 0, 20.5, 200))


# --- the check scripts, against the emulator ---------------------------------------------------------------


@contextmanager
def served(rig: str) -> Iterator[dict[str, Any]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "spinal", "sim", "serve", rig, "--pty"],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        yield json.loads(proc.stdout.readline())
    finally:
        proc.terminate()
        proc.communicate(timeout=30)


def script(rig: str, args: Callable[[dict[str, Any]], list[str]]) -> str:
    """A check script's output against a fresh emulator. The peers' own reply timeouts are short
    (dynamixel-sdk's is about 34 ms at 1 Mbaud, canopen's SDO 0.3 s) and this shared machine stalls
    for longer now and then: a timed-out attempt is retried on a new emulator, three attempts at most."""
    failures = []
    for _ in range(3):
        with served(rig) as where:
            out = subprocess.run(
                [sys.executable, *args(where)], cwd=ROOT, capture_output=True, text=True, timeout=120
            )
        if out.returncode == 0:
            return out.stdout
        failures.append(out.stderr[-1000:])
        if not re.search(
            r"no status packet|timed out|Timeout|No SDO response|heartbeat received", out.stderr
        ):
            break  # not a timing failure: no retry
    raise AssertionError(failures)


def test_the_exoskeleton_check_script_against_the_emulated_board() -> None:
    out = script(
        "fes_elbow",
        lambda where: ["docs/scripts/exoskeleton_check.py", "slcan", where["buses"]["exoskeleton"]["pty"]],
    )
    shown = page("exoskeleton-board").split("prints:\n\n```\n")[1].split("```")[0]
    angle = re.compile(r"elbow angle \(deg\): (\d+\.\d)")  # the emulated arm at rest, to a tenth or so
    assert angle.sub("ANGLE", out) == angle.sub("ANGLE", shown)
    assert abs(float(angle.search(out)[1]) - float(angle.search(shown)[1])) < 1.0  # type: ignore[index]


def test_the_p24_check_script_against_the_emulated_stimulator() -> None:
    out = script(
        "fes_elbow", lambda where: ["docs/scripts/p24_check.py", where["buses"]["stimulator"]["pty"]]
    )
    assert "device id: EMUP240001" in out and "ScienceMode: 4.0.0" in out
    assert "stimulation status: NO_LEVEL_INITIALIZED" in out


@pytest.mark.parametrize(("old_id", "new_id"), [(3, 3), (2, 7)])
def test_the_xm430_setup_script_against_the_emulated_bus(old_id: int, new_id: int) -> None:
    out = script(
        "soft",
        lambda where: ["docs/scripts/xm430_setup.py", where["pty"], str(old_id), str(new_id), "1000000"],
    )
    assert out.splitlines() == [
        "model number: 1020",
        f"servo {new_id}: position control, limits 0-1024, 1 Mbaud",
    ]
    assert "`model number: 1020` and `servo 3: position control, limits 0-1024, 1 Mbaud`" in page(
        "soft-arm-bus"
    ).replace("\n", " ")
