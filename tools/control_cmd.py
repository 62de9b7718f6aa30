"""`spinal control OP`: one control-channel request from the command line (arm, disarm, estop,
rollback, activate, shadow, list), printing the daemon's reply or its reason for refusing.

estop, disarm and list need no token (a stop is never refused); the others read it from --token-file
or from the daemon's config (--config), so they work from any folder. A stop the stream socket does not
take (turned away, unreachable, no answer within STOP_STREAM_TIMEOUT_S) is sent again as a datagram to
the daemon's stop socket, which needs no connection. A policy goes to the rig of its
kind; --rig names the rig where a daemon with several cannot tell (rollback, shadow off) or where only
one is meant (arm, disarm).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from spinal.firmware_host.control.protocol import (
    STOP_OPS,
    TOKEN_OPS,
    Address,
    ControlClient,
    ProtocolError,
    RequestFailed,
    send_stop_datagram,
    stop_datagram_target,
)
from spinal.rt import strict_json
from spinal.tools.control_target import add_target_arguments, target_address, target_token

OPS = ("list", "arm", "disarm", "estop", "rollback", "activate", "shadow")
RIG_OPS = ("arm", "disarm", "rollback", "shadow")
STOP_STREAM_TIMEOUT_S = 2.0  # a stop waits no longer for the stream socket before the datagram goes


def add_control_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "control",
        help="send one request to a running daemon (arm, disarm, estop, rollback, activate, shadow, list)",
        description="activate and shadow take a stored policy's SHA-256 or any unambiguous prefix of at "
        "least 8 hex digits (see `list`); `shadow off` stops the shadow. estop and disarm need no token. "
        "estop stops every rig; arm and disarm act on every rig unless --rig names one.",
    )
    p.add_argument("op", choices=OPS)
    p.add_argument(
        "arg",
        nargs="?",
        help="SHA-256 (or prefix) for activate/shadow ('off' stops the shadow); cause for estop",
    )
    p.add_argument(
        "--rig",
        metavar="NAME",
        help="the rig, by name or kind: for arm, disarm, rollback and shadow off (needed for rollback and "
        "shadow off when the daemon drives several)",
    )
    add_target_arguments(p, token=False)
    p.add_argument("--token-file", metavar="PATH", help="file whose first line is the control token")
    p.set_defaults(func=cmd_control)


def cmd_control(args: argparse.Namespace) -> int:
    """Exit 0 when done, 1 when the daemon refuses, 2 when it cannot be reached or asked."""
    try:
        address = target_address(args)
        token = target_token(args) if args.op in TOKEN_OPS else None
    except (OSError, ValueError) as exc:
        print(f"spinal control: {exc}", file=sys.stderr)
        return 2
    request: dict[str, Any] = {}
    if args.rig is not None:
        if args.op not in RIG_OPS:
            print(f"spinal control: --rig is for {', '.join(RIG_OPS)}, not {args.op}", file=sys.stderr)
            return 2
        request["rig"] = args.rig
    if args.op in ("activate", "shadow"):
        if not args.arg:
            print(f"spinal control: {args.op} needs a SHA-256 (see `spinal control list`)", file=sys.stderr)
            return 2
        request["sha256"] = None if args.op == "shadow" and args.arg == "off" else args.arg
    elif args.op == "estop" and args.arg:
        request["cause"] = args.arg
    if args.op in STOP_OPS:
        return _stop(address, args.op, request)
    try:
        with ControlClient(address, token=token) as client:
            reply = client.call(args.op, **request)
    except RequestFailed as exc:
        print(f"spinal control: refused by the daemon: {exc}", file=sys.stderr)
        return 1
    except (OSError, ProtocolError) as exc:
        print(f"spinal control: cannot reach {address}: {exc}", file=sys.stderr)
        return 2
    _print_reply(reply)
    return 0


def send_stop(address: Address, op: str, request: dict[str, Any]) -> tuple[dict[str, Any], str | None]:
    """A stop over the stream socket, or where that does not take it, as a datagram to the stop socket:
    the reply, and why the stream did not take it (None if it did). RequestFailed if the daemon refused
    it, OSError or ProtocolError if neither way reached it."""
    try:
        with ControlClient(address, timeout=STOP_STREAM_TIMEOUT_S) as client:
            return client.call(op, **request), None
    except (OSError, ProtocolError) as exc:  # ServerRefused among them: "too many connections ..."
        why = str(exc) or type(exc).__name__
    reply = send_stop_datagram(address, {"op": op, "id": 1, **request})
    if not reply.get("ok"):
        raise RequestFailed(str(reply.get("error") or "refused"))
    return reply, why


def _stop(address: Address, op: str, request: dict[str, Any]) -> int:
    try:
        reply, why = send_stop(address, op, request)
    except RequestFailed as exc:
        print(f"spinal control: refused by the daemon: {exc}", file=sys.stderr)
        return 1
    except (OSError, ProtocolError) as exc:
        print(f"spinal control: cannot reach {address} nor its stop socket: {exc}", file=sys.stderr)
        return 2
    if why is not None:
        _, target = stop_datagram_target(address)
        print(f"spinal control: the stream socket at {address} did not take the {op} ({why}): sent it as a "
              f"datagram to {target}", file=sys.stderr)  # fmt: skip
        reply = {**reply, "via": "datagram"}
    _print_reply(reply)
    return 0


def _print_reply(reply: dict[str, Any]) -> None:
    reply.pop("id", None)
    reply.pop("ok", None)
    print(strict_json.dumps(reply, indent=2))
