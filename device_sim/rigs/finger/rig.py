"""The emulated finger rig on a CAN bus: the MuJoCo plant, one ODrive per tendon, and the switch.

The daemon cannot tell it from the bench: it only sees CANSimple and task-board frames. The same
`advance_to` drives it in lockstep (a SimClock listener) and in real time (`spinal sim serve`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import can
import numpy as np

from spinal.device_sim.boards.odrive_board import (
    BoardConfig,
    EmulatedODrive,
    Send,
    measure_all,
    set_torques,
    take_encoders,
    tick_due,
)
from spinal.device_sim.boards.odrive_faults import BoardFaults, apply_fault
from spinal.device_sim.faults import FaultError
from spinal.device_sim.rigs.finger.hand_plant import HandPlant
from spinal.device_sim.rigs.finger.plant import TENDONS, FingerPlant, FingerPlantConfig
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rigs.finger.task_board import encode_knob_angle, encode_switch_position
from spinal.firmware_host.transports.frames import EXTENDED, REMOTE, Batch, from_message

DEFAULT_NODES: tuple[tuple[str, int], ...] = tuple((name, i + 1) for i, name in enumerate(TENDONS))
DEFAULT_BUS = "can0"


@dataclass(frozen=True)
class FingerRigConfig:
    """How the bench is wired (which node drives which tendon, on which bus), the firmware settings the
    lab applied to its boards, and how noisy and springy the bench is. The boards' motor constants are
    not here: they come from the model file."""

    nodes: tuple[tuple[str, int], ...] = DEFAULT_NODES
    node_buses: tuple[str, ...] = ()  # the bus of each node; empty: all on DEFAULT_BUS
    board: BoardConfig = field(default_factory=BoardConfig)
    task_board_bus: str = DEFAULT_BUS
    spring_k_n_per_m: float = 0.0
    encoder_noise_m: float = 1.0e-6
    potentiometer_noise_m: float = 2.0e-5
    switch_period_s: float = 0.005
    task_board: bool = True
    seed: int = 1
    model: str = "finger"  # "hand": index finger and thumb at the rotary dimmer (hand_plant)
    knob_noise_rad: float = 1.0e-3


Encode = Callable[[float, int], tuple[int, bytes]]


class EmulatedTaskBoard:
    """The task's potentiometer board: broadcasts the switch position (or the knob angle) at 200 Hz."""

    def __init__(self, send: Send, period_s: float, encode: Encode = encode_switch_position) -> None:
        self.faults = BoardFaults()
        self._send = send
        self._encode = encode
        self._period_ns = round(period_s * 1e9)
        self.next_ns = 0
        self.counter = 0
        self.position_m = 0.0

    def tick(self, now_ns: int) -> None:
        if now_ns < self.next_ns:
            return
        self.next_ns += self._period_ns * (1 + (now_ns - self.next_ns) // self._period_ns)
        self.counter = (self.counter + 1) & 0xFFFFFFFF
        f = self.faults
        if f.silent or f.drop_tx or f.drop_rx:
            return
        arb_id, data = self._encode(self.position_m, self.counter)
        self._send(arb_id, data)


class FingerRig:
    """Plant + boards; `advance_to(t)` consumes received frames, steps physics, broadcasts."""

    def __init__(
        self, bus: can.BusABC | Mapping[str, can.BusABC], config: FingerRigConfig | None = None
    ) -> None:
        self.config = config or FingerRigConfig()
        cfg = self.config
        names = [name for name, _ in cfg.nodes]
        tendons = HandPlant.TENDONS if cfg.model == "hand" else TENDONS
        if sorted(names) != sorted(tendons):
            raise ValueError(f"the emulated {cfg.model} has exactly the tendons {list(tendons)}, got {names}")
        self.buses: dict[str, can.BusABC] = dict(bus) if isinstance(bus, Mapping) else {DEFAULT_BUS: bus}
        node_buses = cfg.node_buses or (DEFAULT_BUS,) * len(cfg.nodes)
        unknown = sorted(set(node_buses) - set(self.buses))
        if unknown:
            raise ValueError(f"boards on buses {unknown}, but the emulator was given {sorted(self.buses)}")
        if cfg.model == "hand":
            hand = HandPlant()
            self.plant: FingerPlant | HandPlant = hand
            self._task_reading = hand.knob_angle
        else:
            finger = FingerPlant(FingerPlantConfig(spring_k_n_per_m=cfg.spring_k_n_per_m))
            self.plant = finger
            self._task_reading = finger.switch_position
        board_cfg = replace(
            cfg.board,
            torque_constant_nm_per_a=self.plant.constant("motor_torque_constant_nm_per_a"),
            spool_radius_m=self.plant.constant("spool_radius_m"),
        )
        self.boards: dict[str, EmulatedODrive] = {}
        self._by_bus_node: dict[str, dict[int, EmulatedODrive]] = {b: {} for b in self.buses}
        for (name, node), bus_name in zip(cfg.nodes, node_buses, strict=True):
            board = EmulatedODrive(node, board_cfg, self._sender(bus_name))
            self.boards[name] = board
            self._by_bus_node[bus_name][node] = board
        self._board_list = list(self.boards.values())
        self._by_tendon = [self.boards[name] for name in tendons]  # the plant's order
        self._drains = [(b, self._by_bus_node[name]) for name, b in self.buses.items()]
        # Per bus, the boards in wiring order: their torque commands arrive as one batch and their
        # encoder estimates leave as one, decoded and encoded with one struct call each.
        self._torque_unpackers: dict[tuple[int, ...], tuple[list[EmulatedODrive], struct.Struct]] = {}
        self._encoder_groups: list[tuple[list[EmulatedODrive], tuple[int, ...], cs.EncoderBatch, Any]] = []
        for bus_name, bus in self.buses.items():
            members = [b for name, b in zip(node_buses, self._board_list, strict=True) if name == bus_name]
            torque_ids = tuple(cs.arbitration_id(b.node_id, cs.Cmd.SET_INPUT_TORQUE) for b in members)
            enc_ids = tuple(cs.arbitration_id(b.node_id, cs.Cmd.GET_ENCODER_ESTIMATES) for b in members)
            self._torque_unpackers[torque_ids] = (members, struct.Struct("<" + "f4x" * len(members)))
            send_batch = getattr(bus, "send_batch", None)
            if send_batch is not None:
                self._encoder_groups.append((members, enc_ids, cs.EncoderBatch(len(members)), send_batch))
        encode = encode_knob_angle if cfg.model == "hand" else encode_switch_position
        self.task_board = (
            EmulatedTaskBoard(self._sender(cfg.task_board_bus), cfg.switch_period_s, encode)
            if cfg.task_board
            else None
        )
        self._frames: list[tuple[int, bytes, int]] = []
        self._triggers: list[tuple[int, dict]] = []  # type: ignore[type-arg]
        self._armed_since = -1
        self._step_ns = round(self.plant.timestep_s * 1e9)
        self.reset()

    def reset(self) -> None:
        """Home pose, boards powered on and idle, simulated time at zero."""
        self._triggers = []
        self.plant.reset()
        self.home_lengths = self.plant.tendon_lengths().copy()
        self._home_list = self.home_lengths.tolist()
        self.sim_ns = 0
        self._rng = np.random.default_rng(self.config.seed)
        self._noise_block: list[list[float]] = []
        self._noise_i = 0
        enc = self.config.encoder_noise_m
        pot = self.config.knob_noise_rad if self.config.model == "hand" else self.config.potentiometer_noise_m
        self._pot_over_enc = pot / enc if enc > 0 else 0.0
        for b in self._board_list:
            b.faults.clear()
            b.power_on(0)
        if self.task_board is not None:
            self.task_board.faults.clear()
            self.task_board.next_ns = 0
        self._measure()

    def _sender(self, bus_name: str):  # type: ignore[no-untyped-def]
        """Boards put frames straight on their bus (as plain tuples where the bus takes them)."""
        bus = self.buses[bus_name]
        fast = getattr(bus, "send_frame", None)
        if fast is not None:
            return fast  # type: ignore[no-any-return]  # its flags default to a standard data frame

        def send(arb_id: int, data: bytes) -> None:
            bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False, check=False))

        return send

    def fault(self, request: dict) -> str:  # type: ignore[type-arg]
        """Apply one fault request to the named board (`"switch"` is the task board, `"all"` every axis).

        With `"after_armed_s": S` the bench holds the fault until every axis has been in closed loop
        for S seconds (a trigger, so a test does not race the daemon's start-up)."""
        delay = request.get("after_armed_s")
        if delay is not None:
            if isinstance(delay, bool) or not isinstance(delay, int | float) or not 0 <= delay <= 3600:
                raise FaultError(f"after_armed_s = {delay!r}: must be seconds in [0, 3600]")
            probe = {k: v for k, v in request.items() if k != "after_armed_s"}
            self._validate(probe)
            self._triggers.append((round(delay * 1e9), probe))
            return f"{request.get('board')} (armed + {delay:g} s)"
        target = request.get("board")
        if target == "switch":
            if self.task_board is None:
                raise FaultError("this rig has no task board")
            apply_fault(self.task_board.faults, request)
            return "switch"
        if target == "all":
            boards = list(self.boards.values())
        elif isinstance(target, str) and target in self.boards:
            boards = [self.boards[target]]
        else:
            raise FaultError(f"unknown board {target!r}; boards are {sorted(self.boards)}, switch, all")
        for board in boards:
            action = apply_fault(board.faults, request)
            if action == "error":
                board.raise_error(int(request.get("bits", 0x20)))
            elif action == "reboot":
                board.reboot(self.sim_ns)
        return str(target)

    def _validate(self, request: dict) -> None:  # type: ignore[type-arg]
        """Refuse a bad request now rather than when its trigger fires."""
        target = request.get("board")
        if target not in (*self.boards, "switch", "all"):
            raise FaultError(f"unknown board {target!r}; boards are {sorted(self.boards)}, switch, all")
        apply_fault(BoardFaults(), request)

    def _fire_triggers(self, now_ns: int) -> None:
        armed = all(b.axis_state == cs.AxisState.CLOSED_LOOP_CONTROL for b in self._board_list)
        if not armed:
            self._armed_since = -1
            return
        if self._armed_since < 0:
            self._armed_since = now_ns
        due = [t for t in self._triggers if now_ns - self._armed_since >= t[0]]
        for t in due:
            self._triggers.remove(t)
            self.fault(t[1])

    def board(self, name: str) -> EmulatedODrive:
        return self.boards[name]

    def _drain(self, now_ns: int) -> None:
        frames = self._frames
        for bus, by_node in self._drains:
            frames.clear()
            fast = getattr(bus, "drain_frames", None)
            if fast is not None:
                fast(frames)
            else:
                while (msg := bus.recv(0.0)) is not None:
                    frames.append(from_message(msg))
            for item in frames:
                if type(item) is Batch:
                    group = self._torque_unpackers.get(item.ids)
                    if group is not None and len(item.payload) == group[1].size:
                        set_torques(group[0], group[1].unpack(item.payload), now_ns)
                        continue
                    items = item.frames()
                else:
                    items = (item,)
                for arb_id, data, flags in items:
                    if flags & EXTENDED:
                        continue
                    board = by_node.get(arb_id >> 5)
                    if board is not None:
                        board.on_frame(arb_id, data, flags & REMOTE, now_ns)

    def _noise(self) -> list[float]:
        """Encoder noise for every axis and the potentiometer (in encoder sigmas), drawn 1024 ticks at a
        time (one draw per tick costs µs)."""
        if self._noise_i == len(self._noise_block):
            sigma = self.config.encoder_noise_m
            self._noise_block = self._rng.normal(0.0, sigma, (1024, len(self._by_tendon) + 1)).tolist()
            self._noise_i = 0
        self._noise_i += 1
        return self._noise_block[self._noise_i - 1]

    def _measure(self) -> None:
        """Every sensor sampled (as Python floats: six-element arrays cost more than they save)."""
        plant = self.plant
        noise = self._noise()
        lengths = plant.tendon_lengths().tolist()
        # zip stops before the last noise sample, the potentiometer's
        travel = [home - length + n for home, length, n in zip(self._home_list, lengths, noise, strict=False)]
        velocity = [-v for v in plant.tendon_velocities().tolist()]
        measure_all(self._by_tendon, travel, velocity, plant.tendon_tensions().tolist())
        if self.task_board is not None and not self.task_board.faults.freeze_sensor:
            self.task_board.position_m = self._task_reading() + noise[-1] * self._pot_over_enc

    def advance_to(self, t_ns: int) -> None:
        """Bring the rig to time `t_ns`: apply what arrived, integrate, then publish due frames."""
        self._drain(self.sim_ns)
        n = (t_ns - self.sim_ns) // self._step_ns
        if n > 0:
            self.plant.set_tensions([b.tension_n() for b in self._by_tendon])
            self.plant.step(int(n))
            self.sim_ns += int(n) * self._step_ns
        self._measure()
        now = self.sim_ns
        if self._triggers:
            self._fire_triggers(now)
        for members, enc_ids, packer, send_batch in self._encoder_groups:
            values = take_encoders(members, now)
            if values is not None:
                send_batch(Batch(enc_ids, packer.pack(values), 8))
        tick_due(self._board_list, now)
        if self.task_board is not None:
            self.task_board.tick(now)

    @property
    def broadcast_hz(self) -> float:
        """The fastest rate a board broadcasts unasked (encoder, heartbeat, Iq, switch): what an idle
        bench must still step at, or a listen-only tool sees the wrong rate."""
        c = self.config.board
        periods = [c.encoder_period_s, c.heartbeat_period_s, c.iq_period_s]
        if self.task_board is not None:
            periods.append(self.config.switch_period_s)
        return max(1.0 / p for p in periods if p > 0)

    def close(self) -> None:
        for bus in self.buses.values():
            bus.shutdown()
