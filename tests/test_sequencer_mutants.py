"""The sequencer's promises counted on the wire (mutants of sequencer.py the rest of the suite let
through): the shutdown holds the floor exactly `hold_safe_s` before the disarm frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from lockstep_util import KT, Scripted, Sniffer, contract_of, rig, run

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.protocols import cansimple as cs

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
