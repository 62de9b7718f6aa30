"""The daemon against the emulated FES elbow rig on the simulated clock: outcome, start-up, every safety
rule and every device fault, checked on what reached the wire (the stimulator's serial bytes and the
exoskeleton's CAN frames, decoded); determinism; the episode API against `spinal run --lockstep`."""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import can
import numpy as np
import pytest
from fes_lockstep_util import (
    PERIOD_NS,
    Wire,
    fes_config,
    run,
    safe_causes,
    safe_time_ns,
    steady,
    transitions,
    with_rate,
    with_section,
)
from lockstep_util import at

from spinal.device_sim.episode import run_episode
from spinal.device_sim.lockstep import Lockstep
from spinal.device_sim.rigs.fes_elbow.rig import FRAME_LATENCY_NS
from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex
from spinal.firmware_host.supervisor import SafetyState
from spinal.rt.telemetry import read_telemetry

BICEPS, TRICEPS = 0, 1  # the stimulator channels configs/fes.toml wires


@pytest.fixture
def cfg() -> DaemonConfig:
    return fes_config()


def check_wire(wire: Wire, summary: dict[str, Any], *, co_stimulation: bool = False) -> None:
    """No pulse above its caps, ever; at most one per channel per tick, one channel per tick; every pulse
    a charge-balanced biphasic one; and from the tick a safe state latched: no pulse, an Ll_Stop, and
    every brake commanded on."""
    spec = summary["rigs"]["fes"]["limits"]
    caps = {BICEPS: spec["biceps.current_mA"]["max"], TRICEPS: spec["triceps.current_mA"]["max"]}
    width_cap = max(spec["biceps.pulse_width_us"]["max"], spec["triceps.pulse_width_us"]["max"])
    per_tick: dict[int, list[int]] = {}
    for p in wire.pulses():
        assert p.current_ma <= caps[p.channel] and p.width_us <= width_cap, p
        assert p.current_ma > 0 and p.width_us > 0, p
        (a, gap, b) = p.points
        assert a.current_ma == -b.current_ma and a.duration_us == b.duration_us and gap.current_ma == 0, p
        per_tick.setdefault(p.t_ns, []).append(p.channel)
    for t, channels in per_tick.items():
        assert len(channels) == len(set(channels)), f"two pulses on one channel at {t / 1e9} s"
        assert co_stimulation or len(channels) == 1, f"both channels at {t / 1e9} s"
    stops = [tr for tr in transitions(summary) if tr[1] in ("SAFE", "ESTOP")]
    if not stops:
        return
    t_safe = safe_time_ns(summary)
    late = [p for p in wire.pulses() if p.t_ns >= t_safe]
    assert not late, f"pulses after the safe state latched at {t_safe / 1e9} s: {late[:3]}"
    assert t_safe in wire.stops(), "Ll_Stop goes out on the tick the safe state latches"
    after = [b for t, b in wire.brake_commands() if t >= t_safe]
    assert after and after[0] == (True, True, True), "every brake on, on that same tick"
    assert all(b == (True, True, True) for b in after)


def test_default_policy_settles_with_the_brake_and_reports(cfg: DaemonConfig, tmp_path) -> None:  # type: ignore[no-untyped-def]
    emulators: list[Any] = []
    summary, wire, _ = run(
        cfg, 3.0, setup=lambda h: emulators.append(h.emulators["fes"]), telemetry_path=tmp_path / "t.tlm"
    )
    r = summary["rigs"]["fes"]
    assert [to for _, to, _ in transitions(summary)] == ["ARMING", "RUNNING", "IDLE"]
    task = r["task"]
    assert task["settled"] and 1.0 < task["setting_time_s"] < 2.0, task
    assert task["final_error_deg"] < 2.0 and task["pulses"]["biceps"] == 0 and task["pulses"]["triceps"] > 20
    check_wire(wire, summary)
    # Start-up on the wire, in order: the general commands, then Ll_Init, then the first pulse.
    order = [p.command for _, p in wire.packets]
    first_config = order.index(sm.Cmd.LL_CHANNEL_CONFIG)
    start_up = [sm.Cmd.GET_DEVICE_ID, sm.Cmd.GET_EXTENDED_VERSION, sm.Cmd.GET_STIM_STATUS, sm.Cmd.LL_INIT]
    assert order[:4] == start_up and set(order[4:first_config]) <= {sm.Cmd.GET_STIM_STATUS}
    # From the low level's start to the Ll_Stop, every tick asks the stimulator something it must answer:
    # its pulses, or Get_Stim_Status (so a silent stimulator shows on the next tick, pulses or not).
    init_at, stop_at = wire.of(sm.Cmd.LL_INIT)[0][0], wire.stops()[0]
    asked = {t for t, p in wire.packets if p.command in (sm.Cmd.LL_CHANNEL_CONFIG, sm.Cmd.GET_STIM_STATUS)}
    assert set(range(init_at + PERIOD_NS, stop_at, PERIOD_NS)) <= asked
    assert not {t for t, p in wire.packets if p.command == sm.Cmd.GET_STIM_STATUS} & {
        p.t_ns for p in wire.pulses()
    }
    assert r["frames"]["stimulator"]["device"]["device_id"] == "EMUP240001"
    assert r["frames"]["stimulator"]["pending_acks"] == 0 and r["frames"]["stimulator"]["stray_acks"] == 0
    assert r["frames"]["exoskeleton"]["device"]["product_code"] == ex.PRODUCT_CODE
    # Every pulse on the wire is the one the telemetry says was commanded, and reached the muscle.
    _, rows = read_telemetry(tmp_path / "t.tlm")  # t_ns: each tick's deadline on the harness's clock
    commanded = {
        (int(t), k): (float(c[2 * k]), int(c[2 * k + 1]))
        for t, c in zip(rows["t_ns"], rows["command"], strict=True)
        for k in (0, 1)
        if c[2 * k + 1] > 0
    }
    sent = {(p.t_ns, p.channel): (p.current_ma, p.width_us) for p in wire.pulses()}
    assert sent == commanded
    assert len(sent) == task["pulses"]["triceps"] == emulators[0].pulses["triceps"]
    # The brake trigger: the setting tick engages the elbow brake, and stimulation stops there.
    t_set = round((task["setting_time_s"] + _running_since(summary)) * 1e9)
    assert max(p.t_ns for p in wire.pulses()) < t_set
    brakes = dict(wire.brake_commands())
    assert brakes[t_set - PERIOD_NS] == (False, True, True) and brakes[t_set] == (True, True, True)
    i = int(np.flatnonzero(rows["t_ns"] == t_set)[0])
    angle, velocity = rows["observed"][i][:2]
    assert abs(angle - task["target_deg"]) < 2.0 and abs(velocity) < 5.0
    # The shoulder stays locked throughout, as the papers lock it.
    assert all(b[1] and b[2] for _, b in wire.brake_commands())


def _running_since(summary: dict[str, Any]) -> float:
    return next(t for t, to, _ in transitions(summary) if to == "RUNNING")


def test_exoskeleton_start_up_on_the_wire(cfg: DaemonConfig) -> None:
    summary, wire, _ = run(cfg, 1.0)
    node = wire.node
    host_sent = [(t, m) for t, m in wire.frames if m.arbitration_id in (0, 0x600 + node)]
    kinds = []
    for _, m in host_sent:
        if m.arbitration_id == 0:
            kinds.append(("nmt", m.data[0]))
        else:
            request = co.decode_sdo_request(bytes(m.data))
            kinds.append(("sdo", type(request).__name__, request.index, request.subindex))  # type: ignore[union-attr]
    assert kinds[:5] == [
        ("nmt", co.NmtCommand.RESET_COMMUNICATION),
        ("sdo", "SdoDownloadRequest", ex.CONSUMER_HEARTBEAT, 1),
        ("sdo", "SdoDownloadRequest", ex.PRODUCER_HEARTBEAT, 0),
        ("sdo", "SdoUploadRequest", ex.IDENTITY, 2),
        ("nmt", co.NmtCommand.START),
    ], kinds
    # The elbow brake is released only once running, and the host beats every tick from the first.
    released = [t for t, b in wire.brake_commands() if not b[0]]
    assert released and released[0] >= round(_running_since(summary) * 1e9)
    beats = wire.host_heartbeats()
    assert beats[0] == PERIOD_NS and all(b - a == PERIOD_NS for a, b in itertools.pairwise(beats))


RULES = [
    ("current", steady(triceps=(9.5, 300.0)), {}, "triceps current 9.5 mA above its cap 9 mA"),
    ("width", steady(triceps=(9.0, 600.0)), {}, "triceps pulse width 600 µs above its cap 500 µs"),
    ("co-stimulation", steady((5.0, 200.0), (5.0, 200.0)), {}, "does not allow co-stimulation"),
    ("per minute", steady(biceps=(8.0, 200.0)), {"max_pulses_per_minute": 20}, "more than 20 pulses"),
    ("range", steady(biceps=(8.0, 500.0)), {"angle_min_deg": 85.0}, "outside [85, 180]°"),
    ("timeout", steady(), {}, "repetition timeout: not settled within 2 s"),
    (
        "non-finite",
        lambda t: np.array([0.0, 0.0, 9.0, np.nan if t >= 10 else 100.0]),
        {},
        "policy output nan for triceps.pulse_width_us",
    ),
]


@pytest.mark.parametrize(("name", "fn", "safety", "fragment"), RULES, ids=[r[0] for r in RULES])
def test_a_policy_that_breaks_a_rule_is_stopped_on_the_wire(
    cfg: DaemonConfig, name: str, fn: Any, safety: dict[str, Any], fragment: str
) -> None:
    if safety:
        cfg = with_section(cfg, "safety", **safety)
    summary, wire, _ = run(cfg, 3.0, fn=fn)
    causes = safe_causes(summary)
    assert len(causes) == 1 and fragment in causes[0], causes
    check_wire(wire, summary)
    t_safe = safe_time_ns(summary)
    running = round(_running_since(summary) * 1e9)
    if name in ("current", "width", "co-stimulation"):
        assert t_safe == running + PERIOD_NS and not wire.pulses(), "the first request is refused"
    elif name == "per minute":
        assert len(wire.pulses()) == 20
    elif name == "timeout":
        assert t_safe - running == 2_000_000_000
    elif name == "non-finite":
        assert t_safe - running == 10 * PERIOD_NS


def test_two_pulses_in_one_40_ms_step_are_refused_on_a_faster_rig(cfg: DaemonConfig) -> None:
    """The 25 Hz policy on the rig at 50 Hz: its held request would pulse every 20 ms."""
    fast = replace(with_rate(cfg, 50.0), loop=replace(cfg.loop, base_hz=50.0))
    summary, wire, _ = run(fast, 2.0, fn=steady(triceps=(9.0, 200.0)))
    causes = safe_causes(summary)
    assert len(causes) == 1 and "two triceps pulses 20 ms apart: at most one per 40 ms" in causes[0], causes
    assert len(wire.pulses()) == 1
    check_wire(wire, summary)


def test_an_envelope_that_allows_co_stimulation_lets_both_channels_pulse(cfg: DaemonConfig) -> None:
    from spinal.firmware_host.policy_loader import load_for_rig
    from spinal.policies.bundle import Manifest, pack_bundle, read_bundle

    spec = cfg.rig()
    bundle = read_bundle(spec.policy.path)
    manifest = replace(bundle.manifest, envelope={**bundle.manifest.envelope, "co_stimulation": True})
    loaded = load_for_rig(pack_bundle(manifest, bundle.payload), spec, cfg.loop.base_hz)
    assert isinstance(manifest, Manifest) and loaded.limits.co_stimulation
    from lockstep_util import Scripted

    loaded = replace(
        loaded, policy=Scripted(loaded.bundle.manifest.contract, steady((4.0, 100.0), (4.0, 100.0)))
    )
    wire = Wire(cfg)
    h = Lockstep(cfg, _options(1.0), initial={"fes": loaded})
    wire.attach(h)
    summary = h.run()
    wire.close()
    assert safe_causes(summary) == []
    both = {p.t_ns for p in wire.pulses() if p.channel == BICEPS} & {
        p.t_ns for p in wire.pulses() if p.channel == TRICEPS
    }
    assert len(both) > 10
    check_wire(wire, summary, co_stimulation=True)


def _options(duration: float) -> Any:
    from spinal.firmware_host.daemon import RunOptions

    return RunOptions(duration_s=duration, lockstep=True)


def _fault(request: dict[str, Any]) -> Any:
    return lambda h: h.emulators["fes"].fault({**request, "after_armed_s": 0.4})


FAULTS = [
    ("no acknowledgement", {"board": "stimulator", "fault": "no_ack"}, "no acknowledgement of"),
    ("garbled reply", {"board": "stimulator", "fault": "garble", "n": 1}, "no acknowledgement of"),
    ("stimulator silent", {"board": "stimulator", "fault": "silent"}, "no acknowledgement of"),
    ("duplicate acknowledgement", {"board": "stimulator", "fault": "duplicate", "n": 1}, "a duplicate or"),
    ("refused pulse", {"board": "stimulator", "fault": "refuse", "n": 1}, "refused triceps pulse"),
    ("stimulator reboot", {"board": "stimulator", "fault": "reboot"}, "pulse (packet"),
    ("board silent", {"board": "exoskeleton", "fault": "silent"}, "goniometer stale: no reading for 1 tick"),
    ("EMCY", {"board": "exoskeleton", "fault": "emcy", "code": 0x5000}, "EMCY 0x5000 (HARDWARE)"),
    ("stuck goniometer", {"board": "exoskeleton", "fault": "stuck"}, "goniometer stuck: 10 pulses"),
]
STIMULATOR_LOST = ("no acknowledgement", "garbled reply", "stimulator silent")
TPDO1_COB = co.cob_id(co.Function.TPDO1, 16)


@pytest.mark.parametrize(("name", "request_", "fragment"), FAULTS, ids=[f[0] for f in FAULTS])
def test_a_device_fault_is_stopped_on_the_wire_within_two_periods_of_the_last_good_message(
    cfg: DaemonConfig, name: str, request_: dict[str, Any], fragment: str
) -> None:
    """The faults come from the emulator after the devices were up for 0.4 s, while the PID stimulates;
    the wire shows stimulation off (Ll_Stop, no pulse after) and every brake on, timed from what the
    devices last said (the emulator's own clock)."""
    emulators: list[Any] = []
    summary, wire, _ = run(
        cfg, 3.0, setup=[lambda h: emulators.append(h.emulators["fes"]), at(0.0, _fault(request_))]
    )
    causes = safe_causes(summary)
    assert len(causes) == 1 and fragment in causes[0], causes
    check_wire(wire, summary)
    t_safe = safe_time_ns(summary)
    if request_["board"] == "stimulator":
        good = [t for t, r in wire.replies if t < t_safe]
        assert t_safe - max(good) <= 2 * PERIOD_NS
    if name in STIMULATOR_LOST:
        first, packet = wire.unanswered()[0]
        assert t_safe - first == PERIOD_NS, f"one period after the first unanswered request ({packet})"
    elif name == "duplicate acknowledgement":
        numbers = [(t, r.number) for t, r in wire.replies]
        twice = next(t for (t, n), (_, m) in itertools.pairwise(numbers) if n == m)
        assert t_safe - twice == PERIOD_NS, "seen on the tick that reads it"
    elif name in ("refused pulse", "stimulator reboot"):
        refused = next(t for t, r in wire.replies if r.command == sm.Cmd.LL_CHANNEL_CONFIG_ACK and r.data[0])
        assert t_safe - refused == PERIOD_NS, "seen on the tick that reads it"
        assert emulators[0].pulses["triceps"] == len(wire.pulses()) - 1, "the refused pulse reached nobody"
        assert ("ELECTRODE_ERROR" if name == "refused pulse" else "NOT_INITIALIZED_ERROR") in causes[0]
    elif name == "board silent":
        last_tpdo = wire.board_last(co.Function.TPDO1)
        assert t_safe - last_tpdo == 2 * PERIOD_NS - FRAME_LATENCY_NS, "the next tick's reading is missing"
    elif name == "EMCY":
        assert 0 <= t_safe - wire.board_last(co.Function.SYNC_EMCY) <= PERIOD_NS, "read on the next tick"
    elif name == "stuck goniometer":
        # The freeze: the first of the board's last run of identical angles before SAFE. The pulses the
        # readings since should show, with at least half the triceps cap's charge (9 mA × 500 µs / 2):
        angles = [(t, d[:2]) for t, c, d in wire.board_sent if c == TPDO1_COB and t < t_safe]
        i = len(angles) - 1
        while angles[i - 1][1] == angles[-1][1]:
            i -= 1
        frozen = angles[i][0]
        shown = [p for p in wire.pulses() if frozen - PERIOD_NS <= p.t_ns < t_safe - PERIOD_NS]
        assert len([p for p in shown if p.current_ma * p.width_us >= 0.5 * 9.0 * 500.0]) == 10, shown


@pytest.mark.parametrize(
    ("fault", "fragment"),
    [
        ("silent", "no acknowledgement of stimulator status"),
        ("reboot", "left its low level: status UNINITIALIZED"),
    ],
)
def test_a_stimulator_lost_while_no_pulse_is_asked_is_seen_on_the_next_tick(
    cfg: DaemonConfig, fault: str, fragment: str
) -> None:
    """With the low level up, a tick without pulses asks Get_Stim_Status: the device must answer it,
    and in its low level, whatever the policy does."""
    summary, wire, _ = run(
        cfg, 2.0, fn=steady(), setup=at(0.0, _fault({"board": "stimulator", "fault": fault}))
    )
    causes = safe_causes(summary)
    assert len(causes) == 1 and fragment in causes[0], causes
    assert wire.pulses() == []
    check_wire(wire, summary)
    t_safe = safe_time_ns(summary)
    status = [t for t, p in wire.packets if p.command == sm.Cmd.GET_STIM_STATUS and t < t_safe]
    assert t_safe - status[-1] == PERIOD_NS, "the last tick's request, answered wrongly or not at all"
    assert t_safe - max(t for t, _ in wire.replies if t < t_safe) <= 2 * PERIOD_NS


def test_a_malformed_emcy_is_a_fault(cfg: DaemonConfig) -> None:
    def short_emcy(h: Lockstep) -> None:
        h.emulators["fes"].bus.send(
            can.Message(arbitration_id=0x090, data=b"\x00\x50\x01", is_extended_id=False)
        )

    summary, wire, _ = run(cfg, 2.0, setup=at(1.0, short_emcy))
    assert safe_causes(summary) == ["exoskeleton sent a malformed EMCY"]
    check_wire(wire, summary)
    assert 0 <= safe_time_ns(summary) - wire.board_last(co.Function.SYNC_EMCY) <= PERIOD_NS


def test_the_board_brakes_by_itself_when_the_hosts_heartbeat_stops(cfg: DaemonConfig) -> None:
    """Kill the daemon side's heartbeat at 1.0 s: within the board's 100 ms consumer time its own rule
    engages every brake (while the daemon still commands the elbow free) and sends EMCY 0x8130; the
    daemon goes SAFE on that EMCY, and the plant's elbow is locked."""
    board_brakes: list[tuple[int, tuple[bool, bool, bool]]] = []
    plant_locked: list[tuple[int, bool]] = []

    def kill_heartbeat(h: Lockstep) -> None:
        exo = h.daemon.rigs[0].rt.driver.exo
        port_send = exo.port.send
        beat = co.Function.HEARTBEAT | exo.host
        exo.port.send = lambda arb_id, data: arb_id == beat or port_send(arb_id, data)

    def watch(h: Lockstep) -> None:
        emu = h.emulators["fes"]

        def look(t: int) -> None:
            board_brakes.append((t, emu.board.brakes_engaged()))
            plant_locked.append((t, emu.plant.brakes().elbow))

        h.clock.add_listener(look)

    summary, wire, _ = run(cfg, 2.0, setup=[watch, at(1.0, kill_heartbeat)])
    last_beat = max(wire.host_heartbeats())
    assert last_beat < 1_000_000_000
    engaged = next(t for t, b in board_brakes if t > 1_000_000_000 and b == (True, True, True))
    assert engaged - last_beat <= 100_000_000 + 2 * PERIOD_NS, "within the consumer time (and a tick)"
    asked = [b for t, b in wire.brake_commands() if t < engaged]
    assert asked[-1] == (False, True, True), "the board braked while the daemon still asked the elbow free"
    assert any(e.code == co.EmcyCode.HEARTBEAT for e in wire.emcys())
    causes = safe_causes(summary)
    assert len(causes) == 1 and "EMCY 0x8130 (HEARTBEAT)" in causes[0], causes
    assert safe_time_ns(summary) == engaged, "the EMCY goes out with the brakes"
    assert all(locked for t, locked in plant_locked if t > engaged)
    check_wire(wire, summary)


def test_estop_stops_stimulation_and_brakes_on_its_tick(cfg: DaemonConfig) -> None:
    summary, wire, _ = run(cfg, 2.0, setup=at(1.0, lambda h: h.daemon.request_estop("operator e-stop")))
    assert transitions(summary)[-1][1] == "ESTOP"
    t_stop = safe_time_ns(summary)
    assert t_stop == 1_000_000_000
    check_wire(wire, summary)


def test_re_arming_after_safe_runs_the_start_up_again_and_a_new_repetition(cfg: DaemonConfig) -> None:
    def rearm(h: Lockstep) -> None:
        r = h.daemon.rigs[0]
        r.sequencer.arm("armed again", r.rig_tick, h.clock.now_ns())

    summary, wire, _ = run(
        cfg,
        6.0,
        setup=[at(0.0, _fault({"board": "exoskeleton", "fault": "emcy"})), at(2.5, rearm)],
    )
    states = [to for _, to, _ in transitions(summary)]
    assert states == ["ARMING", "RUNNING", "SAFE", "ARMING", "RUNNING", "IDLE"], transitions(summary)
    inits = wire.of(sm.Cmd.LL_INIT)
    assert len(inits) == 2 and len(wire.stops()) >= 2
    task = summary["rigs"]["fes"]["task"]
    assert task["repetitions"] == 2 and task["settled"], task


def test_same_seed_same_log_different_seed_different_log(cfg: DaemonConfig) -> None:
    a = run_episode(cfg, 3.0, seed=1)
    b = run_episode(cfg, 3.0, seed=1)
    c = run_episode(cfg, 3.0, seed=2)
    sha = [e.rig_summary()["telemetry_sha256"] for e in (a, b, c)]
    assert sha[0] == sha[1] != sha[2]
    assert a.rows["fes"].tobytes() == b.rows["fes"].tobytes()


def test_the_episode_api_returns_the_rows_of_spinal_run_lockstep(cfg: DaemonConfig, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fes_lockstep_util import FES_CONFIG

    from spinal.tools.cli import main

    out = tmp_path / "run.tlm"
    assert (
        main(
            ["run", str(FES_CONFIG), "--lockstep", "--duration", "3", "--seed", "7", "--telemetry", str(out)]
        )
        == 0
    )
    _, cli_rows = read_telemetry(out)
    episode = run_episode(cfg, 3.0, seed=7)
    assert episode.rows["fes"].dtype == cli_rows.dtype
    assert episode.rows["fes"].tobytes() == cli_rows.tobytes()
    assert episode.metrics() == episode.rig_summary()["task"] and episode.metrics()["settled"]
    angle = episode.signal("elbow.angle_deg")
    assert angle.shape == (len(cli_rows),) and np.nanmax(angle) < episode.metrics()["target_deg"] + 5.0
    assert (episode.rows["fes"]["state"] == SafetyState.RUNNING).sum() > 50


def test_normal_runs_trip_no_device_or_sensor_fault() -> None:
    """Every task of both papers with the shipped PID, two seeds each: the only stop is the repetition's
    own timeout. And seed 003's step probe (ū = 400 µs every tick for 50 ticks, the arm held still by
    stimulation at the end, where a stuck-goniometer rule would trip first) on every subject's agonist,
    twice: it raises if a repetition stops early."""
    from spinal.tools.fes.step_probe import StepProbeConfig, probe
    from spinal.tools.fes.tasks import TASKS, base_config, task_config

    base = base_config()
    for task in TASKS:
        for seed in (1, 2):
            summary = run_episode(task_config(base, task), 3.0, seed=seed).summary
            causes = safe_causes(summary)
            assert "RUNNING" in [to for _, to, _ in transitions(summary)], (task, seed)
            assert all("repetition timeout" in c for c in causes), (task, seed, causes)
    for subject, channel in sorted({(t.subject, t.agonist) for t in TASKS}):
        response = probe(base, subject, channel, StepProbeConfig(repetitions=2))
        assert response.y.shape == (2, 50) and np.abs(response.y[:, -1]).min() > 5.0, (subject, response.y)
