"""The soft arm's bus driver: the eight devices by name ⇄ Dynamixel Protocol 2.0 on one half-duplex line.

Each rig tick puts exactly one Sync Write (Goal Position, Goal Pressure, and the probe's Goal
Displacement when it pushes, all at 116) and one Sync Read (132, 12 bytes from every device) on the
line; the replies are in by the next tick, matched to their ids, and every device that did not
answer is counted. Nothing else may be sent while replies are due, so each start-up step that
expects replies takes a tick of its own, in place of that tick's pair; broadcast writes, which no
device answers, go out ahead of the pair.

Start-up (the arming sequence, one step per tick): Ping; Reboot every device if one reports a
hardware error (the only way to clear it); read model numbers and Return Delay Time; read Status
Return Level and Hardware Error Status; read the probe's axis; write what differs from the config;
read back what was written; then goals where the winches are, vents shut and torque on.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from spinal.firmware_host.boards.dynamixel import BusDevice, DynamixelMaster
from spinal.firmware_host.protocols import dynamixel as dxl
from spinal.firmware_host.rigs.soft_arm import devices as dv
from spinal.firmware_host.rigs.soft_arm.spec import SoftArmSpec
from spinal.firmware_host.rigs.soft_arm.state import SoftArmState
from spinal.firmware_host.transports.serial_transport import SerialPort

_U16 = struct.Struct("<H")


class SoftArmDriver:
    """The tick's Sync Write and Sync Read and the start-up sequence, on one Dynamixel master."""

    # Disarm's torque-off must go out before the tick's Sync Read, not into its replies.
    disarm_after_write = DynamixelMaster.disarm_after_write

    def __init__(self, spec: SoftArmSpec, state: SoftArmState, port: SerialPort) -> None:
        self.spec = spec
        self.state = state
        self.devices = spec.devices
        d = spec.dynamixel
        self._index = {dev.id: i for i, dev in enumerate(self.devices)}
        self._ids = tuple(dev.id for dev in self.devices)
        self._all = list(range(len(self.devices)))
        self._roles = [dev.role for dev in self.devices]
        servo_models = tuple(d["servo_models"])
        self.bus = DynamixelMaster(
            port,
            [
                BusDevice(
                    dev.id,
                    dev.name,
                    dev.label,
                    dev.role,
                    servo_models if dev.role == dv.SERVO else dv.ROLE_MODELS[dev.role],
                )
                for dev in self.devices
            ],
            state,
            dxl.SyncReadPlan(dv.PRESENT, dv.PRESENT_SIZE, self._ids, layout="iii"),
            self._on_present,
        )
        writes = spec.write_devices
        self._encoder = dxl.SyncWriteEncoder(dv.GOAL, dv.GOAL_SIZE, [w.id for w in writes], signed=True)
        self._plan = self.bus.cyclic
        self._values = [0] * len(writes)
        self._pushes = spec.pushes
        s = spec.safety
        self._deg_range = (float(s["min_deg"]), float(s["max_deg"]))
        self._cap_bar = float(s["valve_cap_bar"])
        self._servos = [i for i, r in enumerate(self._roles) if r == dv.SERVO]
        self._valves = [i for i, r in enumerate(self._roles) if r == dv.VALVE]
        self._driven = [i for i, r in enumerate(self._roles) if r in (dv.SERVO, dv.VALVE)] + (
            [self._index[d["probe_id"]]] if self._pushes else []
        )
        self._torqued = [i for i, r in enumerate(self._roles) if r != dv.TRACKER]
        self._probe = self._index.get(d["probe_id"]) if d["probe"] else None
        self._slot = [(r, self._role_slot(i)) for i, r in enumerate(self._roles)]
        self._steps: list[Callable[[int], None]] = [
            self._ping,
            self._reboot_if_alerted,
            self._read_identity,
            self._read_status,
            self._read_probe_axis,
            self._configure,
            self._verify,
            self._enable,
        ]
        self.arming_steps = len(self._steps)
        self._found: dict[int, dict[str, int]] = {}
        self._problems: list[str] = []
        self._written: set[tuple[int, str]] = set()
        self._rebooted = False

    def _role_slot(self, i: int) -> int:
        """Index of device i among the devices of its role."""
        return sum(1 for r in self._roles[:i] if r == self._roles[i])

    def _goals(self, command: list[float], probe_mm: float) -> bytes:
        """The tick's Sync Write; ValueError for a value the winches or valves must never get."""
        lo, hi = self._deg_range
        v = self._values
        for k in range(3):
            deg = command[k]
            if not lo <= deg <= hi:
                raise ValueError(f"{self.devices[self._servos[k]].name} angle {deg!r}° outside [{lo}, {hi}]°")
            v[k] = dv.deg_to_position(deg)
        for k in range(3):
            bar = command[3 + k]
            if not 0.0 <= bar <= self._cap_bar:
                raise ValueError(
                    f"{self.devices[self._valves[k]].name} pressure {bar!r} bar outside the valve's "
                    f"[0, {self._cap_bar}] bar"
                )
            v[3 + k] = round(bar * 1000.0)
        if self._pushes:
            v[6] = round(probe_mm * 100.0)
        return self._encoder.encode(v)

    # -- receiving --------------------------------------------------------------------------------

    def read(self, now_ns: int) -> None:
        """The master drains the line and matches the replies; the winches' angles are known once each
        has answered a Sync Read."""
        state = self.state
        cyclic = self.bus.read()
        if cyclic and not state.angles_seen and all(state.answered_tick[i] > 0 for i in self._servos):
            state.angles_seen = True

    def _on_present(self, i: int, packet: dxl.StatusPacket) -> bool:
        values = self._plan.unpack(packet)
        if values is None:
            return False
        a, b, c = values
        role, k = self._slot[i]
        s = self.state
        if role == dv.SERVO:
            s.angle_deg[k] = dv.position_to_deg(a)
        elif role == dv.VALVE:
            s.pressure_bar[k] = a / 1000.0
        elif role == dv.TRACKER:
            s.tip_mm[0] = a / 100.0
            s.tip_mm[1] = b / 100.0
            s.tip_mm[2] = c / 100.0
        else:
            s.probe[0] = a / 1000.0
            s.probe[1] = b / 100.0
        return True

    # -- start-up: each step is one tick ---------------------------------------------------------------

    def _label(self, i: int) -> str:
        return self.devices[i].label

    def _no_ping(self, indices: list[int]) -> None:
        self._problems.append("no answer to Ping from " + ", ".join(self._label(i) for i in indices))

    def _unanswered(self, indices: list[int]) -> None:
        """A device at Status Return Level 0 answers only Ping: what it did not say is rewritten."""
        for i in indices:
            self._found.setdefault(i, {}).setdefault("unanswered", 1)

    def _on_model(self, i: int, model: int) -> None:
        self._found.setdefault(i, {})["model"] = model
        self._check_model(i, model)

    def _check_model(self, i: int, model: int) -> None:
        problem = self.bus.model_problem(i, model)
        if problem is not None and problem not in self._problems:
            self._problems.append(problem)

    def _on_identity(self, i: int, packet: dxl.StatusPacket) -> bool:
        p = packet.params
        if len(p) != dv.IDENTITY_BYTES:
            return False
        found = self._found.setdefault(i, {})
        found.pop("unanswered", None)
        found["return_delay"] = p[dv.RETURN_DELAY]
        self._check_model(i, _U16.unpack_from(p)[0])
        return True

    def _on_status(self, i: int, packet: dxl.StatusPacket) -> bool:
        p = packet.params
        if len(p) != dv.STATUS_BYTES:
            return False
        found = self._found.setdefault(i, {})
        found["status_return_level"] = p[0]
        found["hardware_error"] = p[2]
        return True

    def _on_axis(self, i: int, packet: dxl.StatusPacket) -> bool:
        if len(packet.params) != 1:
            return False
        self._found.setdefault(i, {})["axis"] = packet.params[0]
        return True

    def _ping(self, now_ns: int) -> None:
        self._found = {}
        self._problems = []
        self._written = set()
        self._rebooted = False
        self.state.startup_problem = "start-up in progress"
        self.bus.ping(self._on_model, self._no_ping)

    def _reboot_if_alerted(self, now_ns: int) -> None:
        """A hardware error shuts a device down until it reboots; rebooting all is one packet."""
        if self.state.alert.any():
            self.bus.send(dxl.reboot(dxl.BROADCAST_ID))
            self._rebooted = True
            self.state.torque_on = False

    def _read_identity(self, now_ns: int) -> None:
        self.bus.sync_read(
            "model numbers", dv.MODEL_NUMBER, dv.IDENTITY_BYTES, self._on_identity, self._unanswered
        )

    def _read_status(self, now_ns: int) -> None:
        self.bus.sync_read(
            "status return levels", dv.STATUS_RETURN_LEVEL, dv.STATUS_BYTES, self._on_status, self._unanswered
        )

    def _read_probe_axis(self, now_ns: int) -> None:
        if self._pushes and self._probe is not None:
            packet = dxl.read(self._ids[self._probe], dv.PROBE_AXIS, 1)
            self.bus.expect("probe axis", [self._probe], self._on_axis, packet, self._unanswered)

    def _configure(self, now_ns: int) -> None:
        """Write what differs from the config, by broadcast (nothing answers); EEPROM needs torque off."""
        d = self.spec.dynamixel
        for i, found in self._found.items():
            bits = found.get("hardware_error", 0)
            if bits:
                when = " after a reboot" if self._rebooted else ""
                self._problems.append(
                    f"{self._label(i)} hardware error {dv.hardware_error_names(self._roles[i], bits)}{when}"
                )
        if self._problems:
            return
        delay = d["return_delay_us"] // dv.RETURN_DELAY_UNIT_US
        level = d["status_return_level"]
        delays = [(i, delay) for i in self._all if self._found.get(i, {}).get("return_delay") != delay]
        levels = [(i, level) for i in self._all if self._found.get(i, {}).get("status_return_level") != level]
        axes: list[tuple[int, int]] = []
        if self._pushes and self._probe is not None:
            axis = dv.PROBE_AXES.index(self.spec.probe["axis"])
            if self._found.get(self._probe, {}).get("axis") != axis:
                axes = [(self._probe, axis)]
        out = b""
        eeprom = {i for i, _ in delays + axes}
        if eeprom and self.state.torque_on:
            out += self.bus.sync_write(dv.TORQUE_ENABLE, [(i, 0) for i in self._torqued if i in eeprom])
        if delays:
            out += self.bus.sync_write(dv.RETURN_DELAY, delays)
        if levels:
            out += self.bus.sync_write(dv.STATUS_RETURN_LEVEL, levels)
        if axes:
            out += self.bus.sync_write(dv.PROBE_AXIS, axes)
        self._written = {(i, "return_delay") for i, _ in delays} | {(i, "axis") for i, _ in axes}
        if out:
            self.bus.send(out)

    def _verify(self, now_ns: int) -> None:
        """Read back the EEPROM items written (a locked EEPROM refuses a broadcast write silently), and
        hear from every device that did not answer the reads before its Status Return Level was set."""
        unanswered = {i for i, found in self._found.items() if "unanswered" in found}
        targets = sorted({i for i, _ in self._written} | unanswered)
        if self._problems or not targets:
            return
        wanted = {"return_delay": self.spec.dynamixel["return_delay_us"] // dv.RETURN_DELAY_UNIT_US}
        if self._pushes:
            wanted["axis"] = dv.PROBE_AXES.index(self.spec.probe["axis"])

        def what(i: int) -> str:
            return "axis" if (i, "axis") in self._written else "return_delay"

        def check(i: int, packet: dxl.StatusPacket) -> bool:
            if len(packet.params) != 1:
                return False
            self._found[i].pop("unanswered", None)
            if packet.params[0] != wanted[what(i)]:
                self._problems.append(
                    f"{self._label(i)} has {what(i).replace('_', ' ')} {packet.params[0]}, not the "
                    f"{wanted[what(i)]} written (EEPROM is locked while torque is on)"
                )
            return True

        items = [(self._ids[i], dv.PROBE_AXIS if what(i) == "axis" else dv.RETURN_DELAY, 1) for i in targets]
        self.bus.expect("the written items", targets, check, dxl.bulk_read(items), self._unanswered)

    def _enable(self, now_ns: int) -> None:
        """Goals where the winches are and chambers at 0, vents shut, torque on: running can begin."""
        state = self.state
        if self._problems:
            state.startup_problem = self._problems[0]
            return
        missing = [i for i in self._all if "unanswered" in self._found.get(i, {})]
        if missing:
            state.startup_problem = "no answer to the start-up reads from " + ", ".join(
                self._label(i) for i in missing
            )
            return
        lo, hi = self._deg_range
        hold = [min(max(float(x), lo), hi) for x in state.hold_deg]
        out = self._goals([*hold, 0.0, 0.0, 0.0], 0.0)
        out += self.bus.sync_write(dv.VENT, [(i, 0) for i in self._valves])
        out += self.bus.sync_write(dv.TORQUE_ENABLE, [(i, 1) for i in self._driven])
        self.bus.send(out)
        state.torque_on = True
        state.enabled_tick = self.bus.tick
        state.startup_problem = None

    # -- the Driver interface ---------------------------------------------------------------------------

    def arm_step(self, step: int, now_ns: int) -> None:
        self._steps[step](now_ns)

    def write(self, command: np.ndarray, supervised: np.ndarray, now_ns: int) -> None:
        """The tick's Sync Write (once every winch's angle is known) and Sync Read, in one port write."""
        if not self.bus.cycle_free():  # a start-up step's replies own the line this tick
            return
        if self.state.angles_seen:
            probe_mm = float(supervised[3]) if self._pushes else 0.0
            self.bus.cycle(self._goals(command.tolist(), probe_mm))
        else:
            self.bus.cycle()

    def safe(self, now_ns: int) -> None:
        """Open every chamber to air (Vent 1) on top of the Goal Pressure 0 the safe command writes."""
        self.bus.send(self.bus.sync_write(dv.VENT, [(i, 1) for i in self._valves]))

    def _release(self) -> None:
        out = self.bus.sync_write(dv.TORQUE_ENABLE, [(i, 0) for i in self._torqued])
        out += self.bus.sync_write(dv.VENT, [(i, 1) for i in self._valves])
        self.bus.send(out)
        self.state.torque_on = False

    def estop(self, now_ns: int) -> None:
        """Torque off on every winch, valve and the probe (a valve without torque vents), vents open."""
        self._release()

    def disarm(self, now_ns: int) -> None:
        self._release()

    def counters(self) -> dict[str, Any]:
        return self.bus.counters()
