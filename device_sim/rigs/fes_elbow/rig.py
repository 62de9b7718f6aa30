"""The emulated FES elbow rig: the MuJoCo arm, the ScienceMode 4 stimulator on a serial endpoint, and
the CANopen exoskeleton board on a CAN bus.

The daemon cannot tell it from the bench: it only sees ScienceMode 4 bytes and CANopen frames. Every
pulse the stimulator accepts reaches the subject's muscle; the board's brake states lock the elbow;
the goniometer is sampled into the board's TPDO at each SYNC the host sends. The same `advance_to`
drives it in lockstep (a SimClock listener) and in real time (`spinal sim serve`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can

from spinal.device_sim.faults import FaultError
from spinal.device_sim.rigs.fes_elbow.exo_board import EmulatedExoBoard, ExoBoardConfig
from spinal.device_sim.rigs.fes_elbow.plant import FesArmPlant
from spinal.device_sim.rigs.fes_elbow.stimulator import EmulatedStimulator, StimPulse, StimulatorConfig
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex

DEVICES = ("stimulator", "exoskeleton")
FRAME_LATENCY_NS = 1_000_000  # a CAN frame on the wire and through the board's firmware
STIMULATOR_FAULTS = ("no_ack", "drop", "garble", "duplicate", "refuse", "reboot", "silent", "clear")
EXOSKELETON_FAULTS = ("silent", "stuck", "corrupt", "emcy", "clear")


@dataclass(frozen=True)
class FesRigConfig:
    """How the bench is wired (which stimulator channel has which muscle's electrodes, the board's node
    id) and which subject sits in it; the arm, the muscles and the devices' limits are their own."""

    subject: int = 1
    seed: int = 1
    channels: tuple[tuple[int, str], ...] = ((0, "biceps"), (1, "triceps"))
    connector: int = 0
    node_id: int = ex.DEFAULT_NODE_ID
    board: ExoBoardConfig = field(default_factory=ExoBoardConfig)
    stimulator: StimulatorConfig = field(default_factory=StimulatorConfig)


class FesRig:
    """Plant + stimulator + board; `advance_to(t)` takes what arrived, steps physics, publishes."""

    def __init__(self, serial_end: Any, bus: can.BusABC, config: FesRigConfig | None = None) -> None:
        self.config = config or FesRigConfig()
        self.serial = serial_end
        self.bus = bus
        cfg = self.config
        self._muscles = {(cfg.connector, channel): muscle for channel, muscle in cfg.channels}
        self.board = EmulatedExoBoard(cfg.node_id, cfg.board, self._send, self._measure)
        self.reset()

    def reset(self) -> None:
        """The subject relaxed at rest, the stimulator and the board powered on, time at zero."""
        cfg = self.config
        self.plant = FesArmPlant(cfg.subject, seed=cfg.seed)
        self.stimulator = EmulatedStimulator(self.serial.write, self._on_pulse, cfg.stimulator)
        self.board.faults.clear()
        self.board.power_on(0)
        self.sim_ns = 0
        self.pulses: dict[str, int] = {muscle: 0 for _, muscle in cfg.channels}
        self.unwired_pulses = 0
        self._brakes = self.board.brakes_engaged()
        self.plant.set_brakes(*self._brakes)
        self._triggers: list[tuple[int, dict[str, Any]]] = []
        self._armed_since = -1
        self._measure()

    def _send(self, arb_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False, check=False))

    def _on_pulse(self, pulse: StimPulse) -> None:
        muscle = self._muscles.get((pulse.connector, pulse.channel))
        if muscle is None:  # a channel with no electrodes: the device stimulates nothing
            self.unwired_pulses += 1
            return
        self.pulses[muscle] += 1
        self.plant.pulse(muscle, pulse.current_ma, pulse.width_us)

    def _measure(self) -> None:
        """The goniometer into the board; its velocity is the board's estimate, here the arm's own."""
        self.board.measure(self.plant.goniometer_deg(), self.plant.velocity_deg_s())

    def _apply_brakes(self) -> None:
        brakes = self.board.brakes_engaged()
        if brakes != self._brakes:
            self._brakes = brakes
            self.plant.set_brakes(*brakes)

    def _run_to(self, t_ns: int) -> None:
        """Integrate to `t_ns`, stopping wherever the board is due (a TPDO samples the arm at its own
        time, a heartbeat or the host's timeout acts at its own time)."""
        board = self.board
        while True:
            due = board.next_due_ns()
            target = due if due < t_ns else t_ns
            if target > self.sim_ns:
                self.plant.advance_to(target)
                self.sim_ns = target
            if due > t_ns:
                return
            self._measure()
            board.tick(target)
            self._apply_brakes()

    def advance_to(self, t_ns: int) -> None:
        """Bring the rig to `t_ns`. The bytes the host wrote since the last step reach the stimulator at
        the step's start (its pulses are integrated over the whole step); CAN frames reach the board
        FRAME_LATENCY_NS later (bus and firmware), as on a bench, so the TPDO that answers the host's
        SYNC samples the arm just after the host's tick and every reading the host gets is one period
        old, whatever the harness's step; then the arm and the board run to `t_ns`."""
        if t_ns < self.sim_ns:
            return
        data = self.serial.read()
        if data:
            self.stimulator.receive(data, self.sim_ns)
        self._run_to(min(self.sim_ns + FRAME_LATENCY_NS, t_ns))
        hear = self.sim_ns
        recv = self.bus.recv
        board = self.board
        while (msg := recv(0.0)) is not None:
            if not msg.is_extended_id:
                board.on_frame(msg.arbitration_id, msg.data, msg.is_remote_frame, hear)
        self._apply_brakes()
        self._run_to(t_ns)
        if self._triggers:
            self._fire_triggers(t_ns)
        self.stimulator.poll(t_ns)

    # -- faults ---------------------------------------------------------------------------------

    def fault(self, request: dict[str, Any]) -> str:
        """One fault request: `{"board": "stimulator", "fault": "no_ack" | "drop" (n) | "garble" (n) |
        "duplicate" (n) | "refuse" (n, result: a ScienceMode result name or code, default ELECTRODE_ERROR) |
        "reboot" | "silent" | "clear"}` or `{"board": "exoskeleton", "fault": "silent" | "stuck" |
        "corrupt" (mode) | "emcy" (code, register) | "clear"}`. With `"after_armed_s": S` it waits until
        the board has been operational and the stimulator in its low level for S seconds (so a test does
        not race start-up)."""
        delay = request.get("after_armed_s")
        if delay is not None:
            if isinstance(delay, bool) or not isinstance(delay, int | float) or not 0 <= delay <= 3600:
                raise FaultError(f"after_armed_s = {delay!r}: must be seconds in [0, 3600]")
            probe = {k: v for k, v in request.items() if k != "after_armed_s"}
            self._validate(probe)
            self._triggers.append((round(delay * 1e9), probe))
            return f"{request.get('board')} (armed + {delay:g} s)"
        target = request.get("board")
        if target == "stimulator":
            self._stimulator_fault(request)
        elif target == "exoskeleton":
            self.board.apply_fault(request)
        else:
            raise FaultError(f"unknown board {target!r}; boards are {list(DEVICES)}")
        return str(target)

    def _stimulator_fault(self, request: dict[str, Any]) -> None:
        kind = request.get("fault")
        n = request.get("n", 1)
        bad_n = isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 10_000
        if kind in ("drop", "garble", "duplicate", "refuse") and bad_n:
            raise FaultError(f"n = {n!r}: must be a whole number of replies in [1, 10000]")
        stim = self.stimulator
        if kind == "no_ack":
            stim.drop_acks()
        elif kind == "drop":
            stim.drop_acks(n)
        elif kind == "garble":
            stim.garble_replies(n)
        elif kind == "duplicate":
            stim.duplicate_replies(n)
        elif kind == "refuse":
            stim.refuse_pulses(n, _refusal(request.get("result", "ELECTRODE_ERROR")))
        elif kind == "reboot":
            stim.reboot()
        elif kind == "silent":
            stim.set_silent()
        elif kind == "clear":
            stim.clear_faults()
        else:
            raise FaultError(f"unknown stimulator fault {kind!r}; known: {', '.join(STIMULATOR_FAULTS)}")

    def _validate(self, request: dict[str, Any]) -> None:
        """Refuse a bad request now rather than when its trigger fires."""
        target = request.get("board")
        if target == "stimulator":
            if request.get("fault") not in STIMULATOR_FAULTS:
                raise FaultError(f"unknown stimulator fault {request.get('fault')!r}")
            if request.get("fault") == "refuse":
                _refusal(request.get("result", "ELECTRODE_ERROR"))
        elif target == "exoskeleton":
            if request.get("fault") not in EXOSKELETON_FAULTS:
                raise FaultError(f"unknown exoskeleton fault {request.get('fault')!r}")
        else:
            raise FaultError(f"unknown board {target!r}; boards are {list(DEVICES)}")

    def _fire_triggers(self, now_ns: int) -> None:
        armed = self.board.state == co.NmtState.OPERATIONAL and self.stimulator.ll_initialized
        if not armed:
            self._armed_since = -1
            return
        if self._armed_since < 0:
            self._armed_since = now_ns
        due = [t for t in self._triggers if now_ns - self._armed_since >= t[0]]
        for t in due:
            self._triggers.remove(t)
            self.fault(t[1])

    def close(self) -> None:
        self.serial.close()
        self.bus.shutdown()


def _refusal(result: Any) -> int:
    """A refusal's result code from its ScienceMode 4 name (any case) or number; success is none."""
    code = None
    if isinstance(result, str) and result.upper() in sm.Result.__members__:
        code = sm.Result[result.upper()]
    elif isinstance(result, int) and not isinstance(result, bool) and result in set(sm.Result):
        code = sm.Result(result)
    if code is None or code == sm.Result.SUCCESSFUL:
        names = ", ".join(r.name for r in sm.Result if r != sm.Result.SUCCESSFUL)
        raise FaultError(
            f"refuse result = {result!r}: must be a ScienceMode 4 result other than success ({names})"
        )
    return int(code)
