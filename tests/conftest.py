"""Shared fixtures: the shipped finger config on a private in-process bus per test, and real-time
daemons with their control process for the control-channel tests."""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config

ROOT = Path(__file__).resolve().parents[1]
FINGER_CONFIG = ROOT / "configs" / "finger.toml"
TOKEN = "test-token-not-secret"
COME_UP_S = 120.0  # a bound on waiting, not a timing claim: a loaded machine only makes it slower
_channels = itertools.count()

# CI (and `make mutation`) runs every property test on the same derandomized examples and replays nothing
# from .hypothesis/: a failure there is the code's, reproducible, and pinned with @example once found.
# Nor may the machine's load fail one: no per-example deadline, no too-slow health check.
settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    print_blob=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI") else "default"))


@pytest.fixture
def finger_config() -> DaemonConfig:
    """configs/finger.toml on a bus channel no other test uses, without its store and control channel
    (tests that need them give them a directory of their own)."""
    cfg = replace(load_config(FINGER_CONFIG), store_dir=None, control=ControlConfig(enabled=False))
    return cfg.with_bus_addresses({"can0": f"inproc:test-{next(_channels)}"})


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float = COME_UP_S) -> None:
    """Poll `condition` until it holds; the bound only stops a broken test from hanging."""
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"{what}: not within {timeout_s:g} s")
        time.sleep(0.01)


def live_config(
    tmp: Path,
    channel: str,
    *,
    store: Path | None = None,
    config_path: Path = FINGER_CONFIG,
    **control: Any,
) -> DaemonConfig:
    """A shipped config (the finger's by default) with a control channel on a free loopback port and a
    Unix socket, on in-process buses of its own, for a real-time daemon inside pytest. The finger's
    timing limits are relaxed so a loaded machine cannot latch SAFE under the control tests (the
    supervisor's timing faults have tests of their own), except that an arming that fails still ends in
    SAFE soon, to be re-armed; mlockall is off (it would lock and fault in every page pytest maps)."""
    base = load_config(config_path)
    base = base.with_bus_addresses(
        {
            b.name: f"inproc://{channel}-{b.name}" if b.kind == "serial" else f"inproc:{channel}-{b.name}"
            for b in base.buses
        }
    )
    ctl = ControlConfig(
        **{"listen": "127.0.0.1:0", "unix_socket": tmp / "spinal.sock", "token": TOKEN, **control}  # type: ignore[arg-type]
    )
    cfg = replace(
        base,
        store_dir=store or tmp / "store",
        control=ctl,
        process=replace(base.process, mlockall=False),
        loop=replace(base.loop, max_consecutive_misses=1 << 30),
    )
    for spec in cfg.rigs:
        if spec.kind == "finger":
            relaxed = {
                "encoder_max_age_periods": 4000.0,
                "heartbeat_timeout_s": 3600.0,
                "arming_timeout_s": 5.0,
            }
            cfg = cfg.with_rig(replace(spec, safety={**spec.safety, **relaxed}))  # type: ignore[call-arg]
    return cfg


@dataclass
class LiveDaemon:
    """A real-time Daemon on its own thread, the emulator on another, its control process, and where to
    reach it."""

    daemon: Any
    control: Any
    emulator: Any
    thread: threading.Thread
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def address(self) -> str:
        host, port = self.control.tcp_address
        return f"{host}:{port}"

    @property
    def unix(self) -> Path:
        return self.control.unix_path

    @property
    def token(self) -> str:
        """The daemon's own control token (a test may have given it another than TOKEN)."""
        from spinal.firmware_host.control.process import control_token

        return control_token(self.daemon.config)

    def client(self, token: str | None = TOKEN, timeout: float = 30.0) -> Any:
        from spinal.firmware_host.control.protocol import ControlClient

        return ControlClient(self.address, token=token, timeout=timeout)

    @property
    def rig(self) -> Any:
        """The first rig's run (all of a one-rig daemon): its supervisor, ring and active policy."""
        return self.daemon.rigs[0]

    def state(self) -> str:
        """The first rig's state."""
        return str(self.rig.supervisor.state.name)

    def states(self) -> list[str]:
        return [r.supervisor.state.name for r in self.daemon.rigs]

    def ensure_running(
        self, until: Callable[[], bool] = lambda: True, what: str = "RUNNING", *, arm_idle: bool = True
    ) -> None:
        """Every rig RUNNING (arming, after acknowledging an e-stop, as often as needed), then `until`
        holds while RUNNING. Re-arming is allowed because an emulated board's watchdog can still fire
        when a loaded machine stalls the whole process; that SAFE is the supervisor working, not under
        test."""

        def running_and() -> bool:
            states = self.states()
            if all(s == "RUNNING" for s in states):
                return until()
            for run, state in zip(self.daemon.rigs, states, strict=True):
                if state == "SAFE" or state == "ESTOP" or (state == "IDLE" and arm_idle):
                    with self.client(self.token) as c:
                        if state == "ESTOP":
                            c.call("disarm", rig=run.name)
                        c.call("arm", rig=run.name)
            return False

        wait_until(running_and, what)

    def stop(self) -> dict[str, Any]:
        self.daemon.request_stop()
        self.thread.join(timeout=COME_UP_S)
        self.control.stop()
        self.emulator.close()
        return self.summary


def start_live(cfg: DaemonConfig, tmp: Path, limits: Any = None) -> LiveDaemon:
    """Start the control process, the daemon on a thread with its store, attach them, start the
    emulator, and wait for RUNNING: the order `spinal run` uses. `limits` (ServerLimits) replaces the
    test budgets below, e.g. with the shipped ones."""
    from spinal.device_sim.inprocess import EmulatorThread
    from spinal.firmware_host.control.process import ControlProcess
    from spinal.firmware_host.control.server import ServerLimits
    from spinal.firmware_host.daemon import Daemon, RunOptions
    from spinal.firmware_host.policy_store import PolicyStore

    # A work budget no test reaches: uploads of tiny chunks would otherwise wait for it, and refusals
    # of wrong tokens for the guess rate (both have tests of their own, in test_control_server.py and
    # test_control_stops.py).
    limits = limits or ServerLimits(
        work_per_s=1e6, work_burst=1e6, open_work_per_s=1e6, open_work_burst=1e6, token_checks_per_s=1e6
    )
    control = ControlProcess.start(cfg, limits=limits)
    try:
        assert cfg.store_dir is not None
        options = RunOptions(duration_s=0, telemetry_path=tmp / "live.tlm")
        daemon = Daemon(cfg, options, store=PolicyStore(cfg.store_dir))
        control.attach(daemon)
        emulator = EmulatorThread(cfg)
    except BaseException:
        control.stop()
        raise
    live = LiveDaemon(daemon, control, emulator, threading.Thread())

    def run() -> None:
        live.summary.update(daemon.run())

    live.thread = threading.Thread(target=run, name="live-daemon", daemon=True)
    live.thread.start()
    emulator.start()
    try:
        live.ensure_running(what="daemon RUNNING after start", arm_idle=False)  # it arms after warm-up
    except BaseException:
        live.stop()
        raise
    return live


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Any:
    """One real-time daemon with its control channel for a whole test module."""
    tmp = tmp_path_factory.mktemp("live")
    daemon = start_live(live_config(tmp, f"live-{request.module.__name__}"), tmp)
    yield daemon
    daemon.stop()
