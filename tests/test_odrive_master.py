"""The ODrive axes master's encoder plausibility rule, on the wire: an encoder velocity beyond the boards'
back-EMF speed at their overvoltage trip is a sensor fault (SAFE with its cause, the floor on every
tendon), whether it arrives in the tick's batch of estimates or as a frame of its own; one just inside
is a measurement; the refusal lasts until the next arming clears it."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from lockstep_util import Scripted, contract_of, rig, run
from test_daemon_lockstep import check_wire, safe_causes

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.boards.odrive import back_emf_speed_turns_s
from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.transports.can_transport import open_bus
from spinal.firmware_host.transports.frames import Batch

FLOOR_MA = 250.0
INJECT_S = 1.0


def bound(cfg: DaemonConfig) -> float:
    spec = cfg.rig()
    return back_emf_speed_turns_s(
        spec.boards["dc_bus_overvoltage_trip_v"], spec.motor["torque_constant_nm_per_a"]
    )


def test_the_bound_is_the_back_emf_speed_at_the_overvoltage_trip(finger_config: DaemonConfig) -> None:
    # Kt = 8.27 / Kv: Kt 0.0276 Nm/A is Kv 299.6 rpm/V, 16,783 rpm at 56 V, 279.7 turns/s.
    assert bound(finger_config) == pytest.approx(8.27 / 0.0276 * 56.0 / 60.0)
    assert 279.0 < bound(finger_config) < 280.0


def inject(cfg: DaemonConfig, velocity: float, *, as_batch: bool, node: int = 2):  # type: ignore[no-untyped-def]
    """At INJECT_S, one Get_Encoder_Estimates with `velocity` (turns/s) for `node` on the daemon's bus:
    inside a whole batch of the six tendons' estimates (the others at rest), or as a frame alone."""

    def setup(h: Lockstep) -> None:
        bus = open_bus(cfg.buses[0].address)
        nodes = [t.node_id for t in cfg.rig().tendons]
        sent: list[int] = []

        def listener(t_ns: int) -> None:
            if t_ns < INJECT_S * 1e9 or sent:
                return
            sent.append(t_ns)
            ids = tuple(cs.arbitration_id(n, cs.Cmd.GET_ENCODER_ESTIMATES) for n in nodes)
            if as_batch:
                payload = b"".join(struct.pack("<ff", 0.0, velocity if n == node else 0.0) for n in nodes)
                bus.send_batch(Batch(ids, payload, 8))
            else:
                bus.send_frame(*cs.encode_encoder_estimates(node, 0.0, velocity))
            bus.shutdown()

        h.clock.add_listener(listener)

    return setup


def steady(cfg: DaemonConfig, ma: float = 700.0) -> Scripted:
    return Scripted(contract_of(cfg), lambda tick: np.full(6, ma))


@pytest.mark.parametrize("as_batch", [True, False])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_velocity_beyond_the_board_latches_safe_with_its_cause(
    finger_config: DaemonConfig, as_batch: bool, sign: float
) -> None:
    cfg = finger_config.with_bus_addresses({"can0": f"{finger_config.buses[0].address}-vel{as_batch}{sign}"})
    velocity = sign * bound(cfg) * 1.001
    summary, sniffer, _ = run(cfg, 1.5, policy=steady(cfg), setup=inject(cfg, velocity, as_batch=as_batch))
    causes = safe_causes(summary)
    assert len(causes) == 1 and causes[0].startswith(
        f"FDS encoder velocity {velocity:.4g} turns/s is beyond"
    ), causes
    safe = next(t for t in rig(summary)["safety_transitions"] if t["to"] == "SAFE")
    assert INJECT_S <= safe["t_s"] <= INJECT_S + 0.010, "on the tick the estimate arrived, or the next"
    assert rig(summary)["frames"]["refused_velocity"] == 1
    torques = check_wire(sniffer)
    for values in torques.values():  # 700 mA while running, the floor from the latch to the end
        assert values[-1] == pytest.approx(FLOOR_MA) and max(values) == pytest.approx(700.0)


def test_a_velocity_just_inside_the_board_is_a_measurement(finger_config: DaemonConfig) -> None:
    cfg = finger_config.with_bus_addresses({"can0": f"{finger_config.buses[0].address}-vel-inside"})
    velocity = bound(cfg) * 0.999
    summary, _, _ = run(cfg, 1.5, policy=steady(cfg), setup=inject(cfg, velocity, as_batch=True))
    assert [t["to"] for t in rig(summary)["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]
    assert rig(summary)["frames"]["refused_velocity"] == 0


def test_the_refusal_lasts_until_the_next_arming(finger_config: DaemonConfig) -> None:
    """SAFE stays SAFE (later good estimates do not clear the refusal); an arm clears it with the
    boards' errors, and the rig runs again."""
    cfg = finger_config.with_bus_addresses({"can0": f"{finger_config.buses[0].address}-vel-rearm"})

    def rearm(h: Lockstep) -> None:
        done: list[int] = []

        def listener(t_ns: int) -> None:
            if t_ns >= 1.5e9 and not done:
                done.append(t_ns)
                r = h.daemon.rigs[0]
                r.sequencer.arm("re-armed by the test", r.rig_tick, t_ns)

        h.clock.add_listener(listener)

    setup = [inject(cfg, bound(cfg) * 2.0, as_batch=True), rearm]
    summary, _, _ = run(cfg, 2.5, policy=steady(cfg, 300.0), setup=setup)
    moves = [(t["to"], t["t_s"]) for t in rig(summary)["safety_transitions"]]
    assert [m[0] for m in moves] == ["ARMING", "RUNNING", "SAFE", "ARMING", "RUNNING", "IDLE"], moves
    assert moves[3][1] == pytest.approx(1.5, abs=0.006), "SAFE held until the arm"
