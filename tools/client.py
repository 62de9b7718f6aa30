"""`spinal.Client`: a running daemon's control channel from Python, for scripting experiments.

A thin layer over the client the `spinal status`, `upload` and `control` commands use
(`firmware_host/control/protocol.py` for the requests, `tools/upload.py` for resumable uploads,
`tools/control_cmd.py` for stops that fall back to the stop datagram), so a script and the command
line speak the same protocol. Every method returns the daemon's reply as a dict (less `id` and `ok`);
a refusal raises `RequestFailed` with the daemon's reason, word for word (docs/control.md lists them).

The examples below run in the tests against a real daemon; they use ADDRESS (its `[control] listen`,
e.g. "127.0.0.1:7400"), TOKEN (its control token) and POLICY and OTHER (two policy files for its rig).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from spinal.firmware_host.control.protocol import (
    Address,
    ControlClient,
    ProtocolError,
    RequestFailed,
    ServerRefused,
)

__all__ = ["Client", "ProtocolError", "RequestFailed", "ServerRefused"]

DEFAULT_TIMEOUT_S = 30.0  # above the channel's own 30 s request deadline, so its answer arrives first


def _result(reply: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in reply.items() if k not in ("id", "ok")}


class Client:
    """A connection to a daemon's control channel; reads and stops need no token, the rest need it.

    >>> with Client(ADDRESS, token=TOKEN) as client:
    ...     client.status()["mode"]
    'realtime'
    """

    def __init__(
        self,
        addr: str | Address = "127.0.0.1:7400",
        token: str | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        self.address = Address.parse(addr) if isinstance(addr, str) else addr
        self.token = token
        self.timeout = timeout
        self._conn = ControlClient(self.address, token=token, timeout=timeout)
        self._used = False

    @classmethod
    def from_config(cls, config: str | Path, timeout: float = DEFAULT_TIMEOUT_S) -> Client:
        """The daemon a config file describes: its `[control]` address and token (file), found from any
        folder, as `spinal control --config` finds them.

        >>> client = Client.from_config(CONFIG)
        >>> client.status()["mode"]
        'realtime'
        >>> client.close()
        """
        from spinal.tools.control_target import target_address, target_token

        args = argparse.Namespace(to=None, config=str(config), token=None, token_file=None)
        return cls(target_address(args), target_token(args), timeout)

    # -- the connection ---------------------------------------------------------------------------

    def close(self) -> None:
        """Close the connection (a later call opens a new one); `with Client(...)` closes it on exit.

        >>> client = Client(ADDRESS)
        >>> client.status()["mode"]
        'realtime'
        >>> client.close()
        """
        self._conn.close()
        self._used = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def call(self, op: str, **args: Any) -> dict[str, Any]:
        """Any op of docs/control.md by name (the token is added where the op needs it).

        >>> with Client(ADDRESS) as client:
        ...     sorted(client.call("list"))
        ['active', 'policies', 'previous', 'rigs', 'shadow']
        """
        try:
            reply = self._conn.call(op, **args)
        except ServerRefused:
            self.close()
            raise
        except (ConnectionResetError, BrokenPipeError, ProtocolError) as exc:
            # The daemon closes a connection idle for 120 s: a reused one is reopened once. A first
            # request that finds no daemon, or a frame cut mid-way, is the caller's to handle.
            reused = self._used
            self.close()
            if not reused or "mid-frame" in str(exc):
                raise
            reply = self._conn.call(op, **args)
        self._used = True
        return _result(reply)

    # -- reads ------------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The daemon's status: `state`, `mode`, `tick`, `loop` figures, the `active` policy, the
        `shadow`'s divergence, the last `transitions`, and each rig under `rigs` (docs/control.md).

        >>> with Client(ADDRESS) as client:
        ...     status = client.status()
        >>> status["rigs"]["finger"]["kind"], status["active"]["rig"]
        ('finger', 'finger')
        """
        return self.call("status")

    def policies(self) -> dict[str, Any]:
        """The stored policies (`policies`: name, version, kind, SHA-256 of each) and each rig's
        `active`, `previous` (the rollback target) and `shadow` SHA-256s under `rigs`.

        >>> with Client(ADDRESS) as client:
        ...     listed = client.policies()
        >>> listed["rigs"]["finger"]["active"] == listed["active"]
        True
        """
        return self.call("list")

    def subscribe(self, interval_s: float = 0.1, rig: str | None = None) -> Iterator[dict[str, Any]]:
        """The rig's telemetry rows as they are recorded, one every `interval_s` (0.01–10 s), on a
        connection of their own, until the run ends or the iterator is closed. A slow reader misses rows.

        >>> with Client(ADDRESS) as client:
        ...     rows = client.subscribe(interval_s=0.05)
        ...     first, second = next(rows), next(rows)
        ...     rows.close()
        >>> first["event"], second["tick"] > first["tick"], len(first["command"])
        ('telemetry', True, 6)
        """
        args: dict[str, Any] = {"interval_s": interval_s}
        if rig is not None:
            args["rig"] = rig
        if self.token is not None:
            args["token"] = self.token  # a token holder's events are not held to the tokenless budget
        return self._events(args)

    def _events(self, args: dict[str, Any]) -> Iterator[dict[str, Any]]:
        with ControlClient(self.address, timeout=self.timeout) as stream:
            stream.call("subscribe", **args)
            while True:
                event = stream.receive()
                if event.get("event") == "end" or event.get("ok") is False:
                    if event.get("ok") is False:
                        raise RequestFailed(str(event.get("error", "subscription ended")))
                    return
                yield _result(event)

    # -- policies (token) -------------------------------------------------------------------------

    def upload(
        self,
        path: str | Path,
        *,
        activate: bool = False,
        shadow: bool = False,
        progress: Callable[[int, int], None] | None = None,
    ) -> dict[str, Any]:
        """Send a policy file (resumed where a dropped connection left it); the daemon verifies and
        stores it, and with `activate` (or `shadow`) swaps it in at a tick boundary.

        >>> with Client(ADDRESS, token=TOKEN) as client:
        ...     reply = client.upload(OTHER, activate=True)
        >>> reply["activated"], reply["name"], isinstance(reply["tick"], int)
        (True, 'gain-150', True)
        """
        from spinal.tools.upload import upload_file

        reply = upload_file(
            path,
            lambda: ControlClient(self.address, token=self.token, timeout=self.timeout),
            activate=activate,
            shadow=shadow,
            progress=progress,
        )
        return _result(reply)

    def activate(self, sha256: str) -> dict[str, Any]:
        """Make a stored policy active (a full SHA-256 or a prefix of 8 or more hex digits); the reply
        names it and the `tick` it runs from.

        >>> with Client(ADDRESS, token=TOKEN) as client:
        ...     sha = client.upload(POLICY)["sha256"]
        ...     reply = client.activate(sha[:8])
        >>> reply["sha256"] == sha
        True
        """
        return self.call("activate", sha256=sha256)

    def shadow(self, sha256: str | None, rig: str | None = None) -> dict[str, Any]:
        """Run a stored policy in shadow beside the active one (its requests compared, never sent), or
        with None stop the shadow (`rig` names which where the daemon drives several).

        >>> with Client(ADDRESS, token=TOKEN) as client:
        ...     sha = client.upload(OTHER)["sha256"]
        ...     started = client.shadow(sha)
        ...     stopped = client.shadow(None)
        >>> started["sha256"] == sha, stopped["shadow"]
        (True, None)
        """
        return self.call("shadow", sha256=sha256, **({"rig": rig} if rig is not None else {}))

    def rollback(self, rig: str | None = None) -> dict[str, Any]:
        """Activate the policy that was active before (off the rig's history); the reply names it.

        >>> with Client(ADDRESS, token=TOKEN) as client:
        ...     first = client.upload(POLICY, activate=True)["sha256"]
        ...     _ = client.upload(OTHER, activate=True)
        ...     back = client.rollback()
        >>> back["sha256"] == first
        True
        """
        return self.call("rollback", **({"rig": rig} if rig is not None else {}))

    def arm(self, rig: str | None = None) -> dict[str, Any]:
        """Arm every rig (or `rig`) that is IDLE or SAFE: `state` is ARMING, then RUNNING once every
        actuator is ready and every sensor fresh. After an e-stop, `disarm` first.

        >>> with Client(ADDRESS, token=TOKEN) as client:
        ...     _ = client.estop("example")
        ...     _ = client.disarm()
        ...     client.arm()["state"]
        'ARMING'
        """
        return self.call("arm", **({"rig": rig} if rig is not None else {}))

    # -- stops (no token, never refused) ----------------------------------------------------------

    def estop(self, cause: str = "e-stop from spinal.Client") -> dict[str, Any]:
        """E-stop every rig (latched until `disarm`). Needs no token; if the stream socket does not take
        it (turned away, no answer within 2 s), it goes as a datagram to the stop socket (`via`).

        >>> with Client(ADDRESS) as client:
        ...     client.estop("hand in the rig")["state"]
        'ESTOP'
        """
        return self._stop("estop", {"cause": cause})

    def disarm(self, rig: str | None = None) -> dict[str, Any]:
        """Disarm every rig (or `rig`): its safe command, then IDLE; also acknowledges a latched e-stop.
        Needs no token, and falls back to the stop datagram as `estop` does.

        >>> with Client(ADDRESS) as client:
        ...     client.disarm()["state"]
        'IDLE'
        """
        return self._stop("disarm", {"rig": rig} if rig is not None else {})

    def _stop(self, op: str, request: dict[str, Any]) -> dict[str, Any]:
        from spinal.tools.control_cmd import send_stop

        reply, why = send_stop(self.address, op, request)
        return {**_result(reply), **({"via": "datagram"} if why is not None else {})}
