"""The sequencer's promises (mutants of sequencer.py the rest of the suite let through): the shutdown
holds the floor exactly `hold_safe_s` before the disarm frames, counted on the wire; and the whole
sequence, tick by tick, against a driver that records what it is asked and when."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from lockstep_util import KT, Scripted, Sniffer, contract_of, rig, run

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.daemon_errors import CommandRefused
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.sequencer import Sequencer
from spinal.firmware_host.supervisor import SafetyState as S
from spinal.firmware_host.supervisor import Supervisor

RIG_HZ = 200.0
FLOOR_MA = 250.0
RUNNING_MA = 700.0


def wire_by_node(sniffer: Sniffer) -> dict[int, list[float | str]]:
    """Per node, in send order: each Set_Input_Torque as mA, each Set_Axis_State as its state's name."""
    out: dict[int, list[float | str]] = {}
    for m in sniffer.frames:
        node, cmd = cs.split_id(m.arbitration_id)
        d = cs.decode(m.arbitration_id, m.data)
        if cmd == cs.Cmd.SET_INPUT_TORQUE and isinstance(d, cs.Decoded):
            out.setdefault(node, []).append(round(d.msg.input_torque / KT * 1000.0, 3))
        elif cmd == cs.Cmd.SET_AXIS_STATE and isinstance(d, cs.Decoded):
            out.setdefault(node, []).append(cs.AxisState(d.msg.requested_state).name)
    return out


@pytest.mark.parametrize("hold_s", [0.1, 0.05])
def test_shutdown_holds_the_floor_for_the_hold_then_disarms(
    finger_config: DaemonConfig, hold_s: float
) -> None:
    """From the shutdown tick, one floor frame a tick per tendon; the disarm goes out after the command of
    the tick `hold_safe_s` later: hold × 200 + 1 floor frames, then IDLE, counted per node."""
    cfg = replace(finger_config, hold_safe_s=hold_s).with_bus_addresses(
        {"can0": f"{finger_config.buses[0].address}-hold{hold_s}"}
    )
    policy = Scripted(contract_of(cfg), lambda tick: np.full(6, RUNNING_MA))
    summary, sniffer, _ = run(cfg, 1.0, policy=policy)
    shutdown = rig(summary)["safety_transitions"][-1]
    assert (shutdown["from"], shutdown["to"]) == ("RUNNING", "IDLE")
    assert shutdown["cause"].startswith("shutdown")
    hold_ticks = round(hold_s * RIG_HZ)
    wire = wire_by_node(sniffer)
    assert len(wire) == 6
    for node, frames in wire.items():
        last_running = max(i for i, f in enumerate(frames) if f == RUNNING_MA)
        disarm = frames.index("IDLE", last_running)
        held = frames[last_running + 1 : disarm]
        assert held == [FLOOR_MA] * (hold_ticks + 1), f"node {node}: {len(held)} floor frames"
        assert "IDLE" not in frames[disarm + 1 :], f"node {node}: disarmed once"
        # The loop ran the shutdown's tick, the hold, and its last tick after the disarm.
        torques_after = [f for f in frames[disarm + 1 :] if not isinstance(f, str)]
        assert torques_after == [FLOOR_MA] * len(torques_after)
    # Tick counts: the disarm's tick is the shutdown's + hold; the run ends within a tick after it.
    assert summary["ticks"] - 1 - (shutdown["tick"] + hold_ticks) in (0, 1)


# --- the sequence itself, against a driver and a limiter that record what they are asked -----------


class Board:
    """A driver that logs each call with its time; CAN-like (disarm after the write) unless told."""

    arming_steps = 3

    def __init__(self, disarm_after_write: bool = True) -> None:
        self.calls: list[tuple[str, int]] = []
        self.disarm_after_write = disarm_after_write

    def arm_step(self, step: int, now_ns: int) -> None:
        self.calls.append((f"arm{step}", now_ns))

    def safe(self, now_ns: int) -> None:
        self.calls.append(("safe", now_ns))

    def estop(self, now_ns: int) -> None:
        self.calls.append(("estop", now_ns))

    def disarm(self, now_ns: int) -> None:
        self.calls.append(("disarm", now_ns))


class Rules:
    """A limiter whose sensor verdict the test sets."""

    def __init__(self) -> None:
        self.problem: str | None = None
        self.started: list[int] = []

    def check(self, now_ns: int) -> str | None:
        return self.problem

    def start_running(self, now_ns: int) -> None:
        self.started.append(now_ns)


MS = 1_000_000


class Rig:
    """One rig's sequencer driven tick by tick as the daemon does: step, supervise, flush around the write."""

    def __init__(self, board: Board | None = None, warmup: int = 2, hold: int = 3) -> None:
        self.board = board or Board()
        self.rules = Rules()
        self.sup = Supervisor("r")
        self.running: list[tuple[int, int]] = []
        self.seq = Sequencer(
            self.board,  # type: ignore[arg-type]
            self.rules,  # type: ignore[arg-type]
            self.sup,
            warmup_ticks=warmup,
            arming_timeout_ns=10 * MS,
            hold_ticks=hold,
            on_running=lambda tick, now: self.running.append((tick, now)),
        )
        self.tick = 0
        self.writes: list[int] = []

    def now(self, tick: int | None = None) -> int:
        return (self.tick if tick is None else tick) * MS + 7  # never 0: a lost time shows

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            now = self.now()
            self.seq.step(self.tick, now)
            self.seq.after_supervise()
            self.seq.flush_before(now)
            self.board.calls.append(("write", now))
            self.seq.flush_after(now)
            self.tick += 1

    def moves(self) -> list[tuple[int, str, str]]:
        return [(t.tick, t.to_state.name, t.cause) for t in self.sup.transitions]

    def calls(self) -> list[str]:
        return [name for name, _ in self.board.calls if name != "write"]


def test_arming_starts_at_the_warmup_tick_and_takes_one_step_a_tick() -> None:
    r = Rig(warmup=2)
    r.step(2)
    assert r.sup.state is S.IDLE and r.board.calls == [("write", r.now(0)), ("write", r.now(1))]
    r.step(4)
    assert r.moves() == [
        (2, "ARMING", "daemon start"),
        (5, "RUNNING", "armed: every actuator ready, sensors fresh"),
    ]
    # One arm step before each of ticks 2, 3, 4's writes, at that tick's time; RUNNING at tick 5.
    assert r.board.calls[2:8] == [
        ("arm0", r.now(2)), ("write", r.now(2)),
        ("arm1", r.now(3)), ("write", r.now(3)),
        ("arm2", r.now(4)), ("write", r.now(4)),
    ]  # fmt: skip
    assert r.rules.started == [r.now(5)] and r.running == [(5, r.now(5))]
    assert r.sup.transitions[0].t_ns == r.now(2)


def test_arming_times_out_only_past_its_timeout_and_counts_it() -> None:
    r = Rig(warmup=0)
    r.rules.problem = "X encoder stale"
    assert r.seq.arming_timeouts == 0
    r.step(11)  # started at tick 0; tick 10 is exactly 10 ms later: not past it
    assert r.sup.state is S.ARMING
    r.step()
    assert r.moves()[-1] == (11, "SAFE", "arming timed out: X encoder stale")
    assert r.sup.transitions[-1].t_ns == r.now(11)
    assert r.seq.arming_timeouts == 1
    assert r.calls() == ["arm0", "arm1", "arm2", "safe"]
    r.seq.arm("operator", r.tick, r.now())
    assert r.moves()[-1] == (12, "ARMING", "operator")
    assert r.sup.transitions[-1].t_ns == r.now(12)
    r.step(12)
    assert r.seq.arming_timeouts == 2 and r.sup.state is S.SAFE


def test_a_rig_that_was_running_rearms_as_re_armed() -> None:
    r = Rig(warmup=0)
    r.step(4)
    assert r.sup.state is S.RUNNING
    r.seq.disarm("operator disarm", r.tick, r.now())
    assert r.moves()[-1] == (4, "IDLE", "operator disarm")
    r.step(5)
    assert r.sup.state is S.IDLE, "disarmed stays disarmed"
    assert r.calls()[-1] == "disarm"
    assert r.seq.arm("operator arm", r.tick, r.now()) == "ARMING"
    assert r.seq.arm("again", r.tick, r.now()) == "ARMING", "arming already: nothing new"
    r.step(4)
    assert r.sup.state is S.RUNNING
    assert r.seq.arm("while running", r.tick, r.now()) == "RUNNING"
    assert [m for m in r.moves() if m[1] == "ARMING"] == [
        (0, "ARMING", "daemon start"),
        (9, "ARMING", "operator arm"),
    ]
    # Back to IDLE without a disarm (a SAFE acknowledged by re-arming is the same path): the sequencer
    # re-arms by itself, saying so.
    r2 = Rig(warmup=0)
    r2.step(4)
    r2.sup.transition(S.IDLE, "test", r2.tick, r2.now())
    r2.step()
    assert r2.moves()[-1] == (4, "ARMING", "re-armed")


def test_estop_every_time_and_refusals_say_why() -> None:
    r = Rig(warmup=0)
    r.step(4)
    r.seq.estop("operator e-stop", r.tick, r.now())
    r.seq.estop("again", r.tick, r.now())
    assert r.moves()[-1] == (4, "ESTOP", "operator e-stop")
    r.step()
    assert r.calls()[-2:] == ["estop", "estop"], "each e-stop goes out, before the write"
    assert r.board.calls[-3:] == [("estop", r.now(4)), ("estop", r.now(4)), ("write", r.now(4))]
    with pytest.raises(
        CommandRefused, match=r"^e-stop is latched: disarm first to acknowledge it, then arm$"
    ):
        r.seq.arm("x", r.tick, r.now())
    r.seq.disarm("ack", r.tick, r.now())
    r.seq.shutdown("end", r.tick, r.now())
    with pytest.raises(CommandRefused, match=r"^the daemon is shutting down$"):
        r.seq.arm("x", r.tick, r.now())


def test_disarm_goes_after_the_write_on_can_and_before_it_on_a_half_duplex_bus() -> None:
    for board, order in (
        (Board(), ["write", "disarm"]),
        (Board(disarm_after_write=False), ["disarm", "write"]),
    ):
        r = Rig(board, warmup=0)
        r.step(4)
        r.seq.disarm("d", r.tick, r.now())
        r.step()
        assert [name for name, _ in board.calls[-2:]] == order
        assert board.calls[-1][1] == board.calls[-2][1] == r.now(4)


def test_shutdown_holds_then_disarms_once_and_is_done() -> None:
    for board in (Board(), Board(disarm_after_write=False)):
        r = Rig(board, warmup=0, hold=3)
        r.step(5)
        r.seq.shutdown("shutdown: end of run", r.tick, r.now())
        assert r.moves()[-1] == (5, "IDLE", "shutdown: end of run")
        assert r.sup.transitions[-1].t_ns == r.now(5)
        r.seq.shutdown("twice", r.tick, r.now())
        assert len(r.moves()) == 3
        r.step(3)
        assert not r.seq.done and "disarm" not in r.calls()
        r.step()
        assert r.calls().count("disarm") == 1 and r.seq.done
        assert [c for c in board.calls if c[0] == "disarm"] == [("disarm", r.now(8))]
        r.step(3)
        assert r.calls().count("disarm") == 1


def test_an_estop_stays_latched_through_shutdown() -> None:
    r = Rig(warmup=0, hold=1)
    r.step(4)
    r.seq.estop("stop", r.tick, r.now())
    r.seq.shutdown("end", r.tick, r.now())
    r.step(3)
    assert r.sup.state is S.ESTOP and r.seq.done


def test_entering_safe_sends_the_safe_actions_once() -> None:
    r = Rig(warmup=0)
    r.step(4)
    assert "safe" not in r.calls()
    r.sup.fault("sensor", r.tick, r.now())
    r.step(3)
    assert r.calls().count("safe") == 1
    assert ("safe", r.now(4)) in r.board.calls
    r.seq.arm("again", r.tick, r.now())
    r.step(4)
    r.sup.fault("sensor", r.tick, r.now())
    r.step()
    assert r.calls().count("safe") == 2
