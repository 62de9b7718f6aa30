"""The finger limiter's rules that no other test drives (mutants of rigs/finger/limiter.py the rest of
the suite let through): a stale Iq, which only exists when the boards broadcast Get_Iq (iq_hz > 0)."""

from __future__ import annotations

import numpy as np
from lockstep_util import at, rig, run, with_section

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.supervisor import SafetyState
from spinal.rt.telemetry import read_telemetry

PERIOD_S = 0.005
IQ_HZ = 200.0


def with_iq(config: DaemonConfig, tag: str) -> DaemonConfig:
    cfg = with_section(config, "boards", iq_hz=IQ_HZ)
    return cfg.with_bus_addresses({"can0": f"{config.buses[0].address}-iq-{tag}"})


def test_a_stale_iq_goes_safe_within_its_age_limit(finger_config: DaemonConfig, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """At 200 Hz Get_Iq the limit is 2.5 Iq periods (12.5 ms): the third tick without one latches SAFE."""
    cfg = with_iq(finger_config, "stale")
    drop = at(1.0, lambda h: h.emulators["finger"].board("FDS").faults.drop_tx.add(cs.Cmd.GET_IQ))
    summary, _, _ = run(cfg, 1.5, setup=drop, telemetry_path=tmp_path / "t.tlm")
    moves = rig(summary)["safety_transitions"]
    safe = [t for t in moves if t["to"] == "SAFE"]
    assert len(safe) == 1 and safe[0]["cause"].startswith("FDS Iq stale: "), moves
    _, rows = read_telemetry(tmp_path / "t.tlm")
    safe_tick = int(rows["tick"][np.argmax(rows["state"] == SafetyState.SAFE)])
    fault_tick = round(1.0 / PERIOD_S)
    assert 1 <= safe_tick - fault_tick <= 3, (fault_tick, safe_tick)


def test_iq_on_time_never_trips(finger_config: DaemonConfig) -> None:
    summary, _, _ = run(with_iq(finger_config, "fresh"), 1.5)
    assert [t["to"] for t in rig(summary)["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]


def test_a_board_that_never_sends_iq_never_arms(finger_config: DaemonConfig) -> None:
    cfg = with_iq(finger_config, "never")

    def silent(h: Lockstep) -> None:
        h.emulators["finger"].board("LUM").faults.drop_tx.add(cs.Cmd.GET_IQ)

    summary, _, _ = run(cfg, 2.0, setup=silent)
    moves = rig(summary)["safety_transitions"]
    assert "RUNNING" not in [t["to"] for t in moves]
    assert [t["cause"] for t in moves if t["to"] == "SAFE"] == ["arming timed out: LUM Iq never received"]
