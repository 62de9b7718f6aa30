"""The emulated pendulum bench: the MuJoCo model behind spinal's emulated ODrive, on one CAN bus.

The board is spinal's own `EmulatedODrive` (its state machine, watchdog, rates and faults); the bench
turns its commanded torque into the motor's torque on the hinge (zero unless the axis is in closed-loop
torque control, clamped at the board's current limit) and samples the encoder into it. Direct drive:
the board's "spool" is 1 m, so its travel in metres is the joint angle in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import mujoco
import numpy as np

from spinal.device_sim.boards.odrive_board import BoardConfig, EmulatedODrive, measure_all, tick_due
from spinal.device_sim.boards.odrive_faults import apply_fault
from spinal.device_sim.faults import FaultError
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.transports.frames import EXTENDED, REMOTE, Batch, from_message
from spinal_pendulum.spec import PendulumSpec

MODEL = Path(__file__).with_name("pendulum.xml")
BENCH = Path(__file__).with_name("bench.toml")
ENCODER_COUNTS = 16384  # a 14-bit absolute encoder on the joint


@dataclass(frozen=True)
class BenchConfig:
    """How the bench is wired and set (the physics comes from the model file)."""

    node: int = 1
    heartbeat_period_s: float = 0.05
    encoder_period_s: float = 0.01
    watchdog_timeout_s: float = 0.1
    encoder_noise_rad: float = 2.0e-4
    start_angle_rad: float = 0.0
    seed: int = 1


class PendulumBench:
    """Plant + board; `advance_to(t)` consumes received frames, steps the physics, broadcasts."""

    def __init__(self, bus: can.BusABC, config: BenchConfig) -> None:
        self.bus = bus
        self.config = config
        self.model = mujoco.MjModel.from_xml_path(str(MODEL))
        self.data = mujoco.MjData(self.model)
        kt = self._constant("motor_torque_constant_nm_per_a")
        board = BoardConfig(
            torque_constant_nm_per_a=kt,
            spool_radius_m=1.0,
            current_limit_a=self._constant("current_limit_a"),
            heartbeat_period_s=config.heartbeat_period_s,
            encoder_period_s=config.encoder_period_s,
            watchdog_timeout_s=config.watchdog_timeout_s,
            encoder_resolution_m=2.0 * math.pi / ENCODER_COUNTS,
        )
        self.board = EmulatedODrive(config.node, board, self._sender())
        self._step_ns = round(self.model.opt.timestep * 1e9)
        self._frames: list[Any] = []
        self.reset()

    def _constant(self, name: str) -> float:
        return float(self.model.numeric(name).data[0])

    def _sender(self):  # type: ignore[no-untyped-def]
        fast = getattr(self.bus, "send_frame", None)
        if fast is not None:
            return fast

        def send(arb_id: int, data: bytes) -> None:
            self.bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False, check=False))

        return send

    def reset(self) -> None:
        """Hanging (or at the configured start angle) and still, the board powered on and idle, time zero."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[0] = self.config.start_angle_rad
        mujoco.mj_forward(self.model, self.data)
        self.sim_ns = 0
        self._rng = np.random.default_rng(self.config.seed)
        self.board.faults.clear()
        self.board.power_on(0)
        self._measure()

    @property
    def angle_rad(self) -> float:
        return float(self.data.qpos[0])

    def motor_torque_nm(self) -> float:
        """What the motor puts on the hinge: the commanded torque in closed-loop torque control, clamped."""
        b = self.board
        if (
            b.axis_state != cs.AxisState.CLOSED_LOOP_CONTROL
            or b.control_mode != cs.ControlMode.TORQUE_CONTROL
        ):
            return 0.0
        cap = b.config.torque_constant_nm_per_a * b.current_limit_a
        return min(max(b.input_torque_nm, -cap), cap)

    def _drain(self) -> None:
        frames = self._frames
        frames.clear()
        fast = getattr(self.bus, "drain_frames", None)
        if fast is not None:
            fast(frames)
        else:
            while (msg := self.bus.recv(0.0)) is not None:
                frames.append(from_message(msg))
        for item in frames:
            for arb_id, data, flags in item.frames() if type(item) is Batch else (item,):
                if not flags & EXTENDED and arb_id >> 5 == self.board.node_id:
                    self.board.on_frame(arb_id, data, bool(flags & REMOTE), self.sim_ns)

    def _measure(self) -> None:
        noise = (
            float(self._rng.normal(0.0, self.config.encoder_noise_rad))
            if self.config.encoder_noise_rad
            else 0.0
        )
        torque = self.motor_torque_nm()
        measure_all((self.board,), (self.angle_rad + noise,), (float(self.data.qvel[0]),), (torque,))

    def advance_to(self, t_ns: int) -> None:
        """Bring the bench to `t_ns`: apply what arrived, integrate, then publish what is due."""
        self._drain()
        n = (t_ns - self.sim_ns) // self._step_ns
        if n > 0:
            self.data.ctrl[0] = self.motor_torque_nm()
            mujoco.mj_step(self.model, self.data, nstep=int(n))
            self.sim_ns += int(n) * self._step_ns
        self._measure()
        tick_due((self.board,), self.sim_ns)

    def fault(self, request: dict[str, Any]) -> str:
        """A fault on the board: `{"board": "joint", "fault": "drop" | "silent" | "freeze" | "error" ...}`."""
        if request.get("board") not in ("joint", "all"):
            raise FaultError(f"unknown board {request.get('board')!r}; boards are joint, all")
        action = apply_fault(self.board.faults, request)
        if action == "error":
            self.board.raise_error(int(request.get("bits", 0x20)))
        elif action == "reboot":
            self.board.reboot(self.sim_ns)
        return "joint"

    def close(self) -> None:
        self.bus.shutdown()


def build_emulator(spec: PendulumSpec, endpoints: Any, seed: int | None = None) -> PendulumBench:
    """The bench a pendulum config describes."""
    a, emu = spec.axis, spec.emulator
    config = BenchConfig(
        node=int(a["node"]),
        heartbeat_period_s=1.0 / a["heartbeat_hz"],
        encoder_period_s=1.0 / a["encoder_hz"],
        watchdog_timeout_s=a["watchdog_timeout_s"],
        encoder_noise_rad=emu["encoder_noise_rad"],
        start_angle_rad=emu["start_angle_rad"],
        seed=emu["seed"] if seed is None else seed,
    )
    return PendulumBench(endpoints.can(a["bus"]), config)
