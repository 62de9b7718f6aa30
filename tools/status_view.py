"""`spinal status`: a live view of a running daemon's safety state, loop timing and policies.

The renderer takes the daemon's `status` reply as it comes and tolerates missing or null fields,
so an older or newer daemon still shows what it can instead of crashing the operator's terminal.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from spinal.firmware_host.control.protocol import Address, ControlClient, ProtocolError, RequestFailed
from spinal.rt import strict_json
from spinal.tools.control_target import add_target_arguments, target_address

STATE_COLOURS = {"IDLE": "white", "ARMING": "cyan", "RUNNING": "green", "SAFE": "yellow", "ESTOP": "red"}
TRANSITIONS_SHOWN = 5
STATUS_TIMEOUT_S = 3.0
MISSING = "—"


def field_of(data: Any, *keys: str) -> Any:
    """`data[k1][k2]...`, or None where a level is missing or not a map."""
    for key in keys:
        if not isinstance(data, dict):
            return None
        data = data.get(key)
    return data


def number(value: Any, spec: str = ".1f") -> str:
    """A number formatted with `spec`, or a dash for anything that is not one."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return MISSING
    return format(value, spec)


def _text(value: Any) -> str:
    """A field as text, with a dash (not "None") where the daemon left it out."""
    return MISSING if value is None else str(value)


def _sha(value: Any) -> str:
    """The first 12 hex digits: enough to tell policies apart at a glance."""
    if isinstance(value, bytes):
        value = value.hex()
    return value[:12] if isinstance(value, str) and value else MISSING


def _duration(seconds: Any) -> str:
    """Uptime as [h:]mm:ss, which reads faster than a float of seconds."""
    if isinstance(seconds, bool) or not isinstance(seconds, int | float):
        return MISSING
    whole = int(seconds)
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def _colour(state: Any) -> str:
    """A state's colour; magenta for a state this tool does not know, so it stands out."""
    return STATE_COLOURS.get(state, "magenta") if isinstance(state, str) else "magenta"


def _header(status: dict[str, Any]) -> Text:
    """The safety state first, in its colour: the one thing an operator must see."""
    state = _text(status.get("state"))
    return Text.assemble(
        (state, f"bold {_colour(status.get('state'))}"),
        ("  mode ", "dim"),
        _text(status.get("mode")),
        ("  tick ", "dim"),
        number(status.get("tick"), "d"),
        ("  uptime ", "dim"),
        _duration(status.get("uptime_s")),
    )


def _loop_table(loop: Any) -> Table:
    """Deadline misses and the timing percentiles that predict them."""
    missed = field_of(loop, "missed_deadlines")
    table = Table(
        title=Text.assemble(
            "loop: ",
            number(field_of(loop, "ticks"), "d"),
            " ticks, ",
            (number(missed, "d"), "bold red" if isinstance(missed, int) and missed > 0 else ""),
            " missed deadlines",
        ),
        title_justify="left",
        box=None,
        pad_edge=False,
    )
    table.add_column("µs", style="dim")
    for column in ("p50", "p99", "p99.9", "max"):
        table.add_column(column, justify="right")
    for label, key in (("wake lateness", "lateness_us"), ("tick cost", "exec_us")):
        h = field_of(loop, key)
        table.add_row(label, *(number(field_of(h, q)) for q in ("p50", "p99", "p999", "max")))
    return table


def _policy_table(status: dict[str, Any]) -> Table:
    """What is commanding the rig, what is being compared against it, and what a rollback restores."""
    table = Table(box=None, pad_edge=False, title="policies", title_justify="left")
    for column in ("", "name", "version", "kind", "sha256", ""):
        table.add_column(column)
    active = status.get("active")
    if isinstance(active, dict):
        table.add_row(
            "active",
            Text(_text(active.get("name")), style="bold"),
            _text(active.get("version")),
            _text(active.get("kind")),
            _sha(active.get("sha256")),
            f"since tick {number(active.get('since_tick'), 'd')}",
        )
    else:
        table.add_row("active", Text("none", style="dim"))
    shadow = status.get("shadow")
    if isinstance(shadow, dict):
        table.add_row(
            "shadow",
            _text(shadow.get("name")),
            _text(shadow.get("version")),
            _text(shadow.get("kind")),
            _sha(shadow.get("sha256")),
            f"{number(shadow.get('ticks_compared'), 'd')} ticks compared",
        )
    if status.get("previous"):
        table.add_row(
            "previous", "", "", "", _sha(status.get("previous")), Text("rollback target", style="dim")
        )
    return table


def _divergence(shadow: dict[str, Any]) -> Group:
    """How far the shadow's outputs are from the active policy's (each action in its own unit): the
    figure that decides promotion."""
    if shadow.get("ticks_compared") == 0:
        return Group(
            Text.assemble(
                ("shadow divergence ", "dim"),
                "nothing compared yet (a shadow is compared only while the rig is RUNNING)",
            )
        )
    per_action = shadow.get("per_action_max_abs_diff")
    names = [str(name) for name in per_action] if isinstance(per_action, dict) else []
    # Actions are named `FDP.current_mA` and so on: show the shared signal once, not on every column.
    signal = names[0].rpartition(".")[2] if names else ""
    shared = bool(names) and signal != names[0] and all(n.endswith(f".{signal}") for n in names)
    unit = f" {signal.rpartition('_')[2]}" if shared and "_" in signal else ""
    line = Text.assemble(
        ("shadow divergence ", "dim"),
        "mean ",
        number(shadow.get("mean_abs_diff")),
        f"{unit}, max ",
        number(shadow.get("max_abs_diff")),
        unit,
    )
    if not isinstance(per_action, dict) or not per_action:
        return Group(line)
    numeric = {k: v for k, v in per_action.items() if isinstance(v, int | float) and not isinstance(v, bool)}
    worst = max(numeric, key=lambda k: numeric[k]) if numeric else None
    table = Table(box=None, pad_edge=False)
    table.add_column(f"  max |Δ| {signal}" if shared else "  max |Δ|", style="dim")
    for name in names:
        table.add_column(name.removesuffix(f".{signal}") if shared else name, justify="right")
    table.add_row(
        "", *(Text(number(v), style="bold yellow" if k == worst else "") for k, v in per_action.items())
    )
    return Group(line, table)


def _transitions(transitions: list[Any]) -> Table:
    """The last few safety transitions, newest last, so the cause of a SAFE or ESTOP is on screen."""
    table = Table(box=None, pad_edge=False, title="safety transitions", title_justify="left")
    table.add_column("t (s)", justify="right", style="dim")
    table.add_column("from → to")
    table.add_column("cause")
    recent = [t for t in transitions if isinstance(t, dict)][-TRANSITIONS_SHOWN:]
    for t in recent:
        to = _text(t.get("to"))
        table.add_row(
            number(t.get("t_s"), ".3f"),
            Text.assemble(_text(t.get("from")), " → ", (to, _colour(t.get("to")))),
            _text(t.get("cause")),
        )
    return table


def _task(view: dict[str, Any]) -> RenderableType:
    """The rig's task outcome, as the rig's plug-in shows it (the finger's switch travel); a rig kind
    this install does not have, or one without a panel, gets its task fields as they come."""
    kind = view.get("kind")
    panel = None
    if isinstance(kind, str):
        from spinal.firmware_host.rig import ConfigError
        from spinal.firmware_host.rigs import plugin

        try:
            panel = plugin(kind).status_panel
        except ConfigError:  # a daemon's rig this machine has not installed
            panel = None
    if panel is not None:
        return panel.load()(view)  # type: ignore[no-any-return]
    task = view.get("task")
    items = task.items() if isinstance(task, dict) else []
    shown = ", ".join(f"{k} {number(v, 'g') if not isinstance(v, list) else v}" for k, v in items)
    return Text.assemble(("task ", "dim"), shown or MISSING)


def _rig_parts(view: dict[str, Any]) -> list[RenderableType]:
    """One rig's policies, shadow divergence, recent transitions and task."""
    parts: list[RenderableType] = [_policy_table(view)]
    shadow = view.get("shadow")
    if isinstance(shadow, dict):
        parts.append(_divergence(shadow))
    transitions = view.get("transitions")
    if isinstance(transitions, list) and transitions:
        parts.append(_transitions(transitions))
    parts.append(_task(view))
    return parts


def _rig_panel(name: str, view: dict[str, Any]) -> Panel:
    title = Text.assemble(f"{name} ", (_text(view.get("state")), f"bold {_colour(view.get('state'))}"))
    title.append(f"  {_text(view.get('kind'))}, tick {number(view.get('tick'), 'd')}", style="dim")
    return Panel(
        Group(*_rig_parts(view)),
        title=title,
        title_align="left",
        border_style=_colour(view.get("state")),
        expand=False,
    )


def render(status: dict[str, Any]) -> RenderableType:
    """One screen of the daemon's `status` reply; every field is optional. A daemon with several rigs
    gets a panel per rig; with one, its rig's view is the daemon's (the top-level fields)."""
    parts: list[RenderableType] = [_header(status), _loop_table(status.get("loop"))]
    rigs = status.get("rigs")
    if isinstance(rigs, dict) and len(rigs) > 1:
        parts += [_rig_panel(str(n), v) for n, v in rigs.items() if isinstance(v, dict)]
    else:
        only = next(iter(rigs.values()), None) if isinstance(rigs, dict) else None
        kind = only.get("kind") if isinstance(only, dict) else None
        parts += _rig_parts({**status, "kind": kind} if kind else status)
    return Panel(
        Group(*parts),
        title="spinal status",
        title_align="left",
        border_style=_colour(status.get("state")),
        expand=False,
    )


def _reason(exc: BaseException) -> str:
    """An exception's message, or its type where it has none (a bare TimeoutError says nothing)."""
    return str(exc) or type(exc).__name__


def _unreachable(address: Address, error: BaseException, last: dict[str, Any] | None, age_s: float) -> Group:
    """The view while the daemon is down: say so, and keep its last known status visible below."""
    note = Panel(
        Text(f"daemon at {address} not reachable: {_reason(error)}; retrying", style="bold red"),
        border_style="red",
    )
    if last is None:
        return Group(note)
    return Group(note, Text(f"last status, {age_s:.0f} s ago:", style="dim"), render(last))


def _reply_fields(reply: dict[str, Any]) -> dict[str, Any]:
    """The status itself, without the request/reply envelope."""
    return {k: v for k, v in reply.items() if k not in ("id", "ok")}




def _print_once(client: ControlClient, address: Address, as_json: bool) -> int:
    """One snapshot for scripts and logs; the exit code says whether the daemon answered."""
    try:
        status = _reply_fields(client.call("status"))
    except RequestFailed as exc:
        print(f"spinal status: refused by the daemon: {exc}", file=sys.stderr)
        return 1
    except (ProtocolError, OSError) as exc:
        print(f"spinal status: cannot reach {address}: {_reason(exc)}", file=sys.stderr)
        return 2
    if as_json:
        print(strict_json.dumps(status))
    else:
        Console().print(render(status))
    return 0


def _watch(client: ControlClient, address: Address, interval_s: float) -> None:
    """Refresh until Ctrl-C, reconnecting on the next poll whenever the daemon goes away."""
    footer = Text(f"{address} · every {interval_s:g} s · Ctrl-C to quit", style="dim")
    last: dict[str, Any] | None = None
    last_at = 0.0
    with Live(console=Console(), auto_refresh=False) as live:
        while True:
            started = time.monotonic()
            try:
                last = _reply_fields(client.call("status"))
                last_at = started
                view: RenderableType = render(last)
            except RequestFailed as exc:
                view = Panel(Text(f"refused by the daemon: {exc}", style="bold red"))
            except (ProtocolError, OSError) as exc:
                client.close()
                view = _unreachable(address, exc, last, started - last_at)
            live.update(Group(view, footer), refresh=True)
            time.sleep(max(0.0, interval_s - (time.monotonic() - started)))


def cmd_status(args: argparse.Namespace) -> int:
    """`spinal status`: exit 0 after Ctrl-C or a snapshot, 1 if refused, 2 if unreachable."""
    try:
        address = target_address(args)
    except ValueError as exc:
        print(f"spinal status: {exc}", file=sys.stderr)
        return 2
    if args.json and not args.once:
        print("spinal status: --json needs --once", file=sys.stderr)
        return 2
    client = ControlClient(address, timeout=STATUS_TIMEOUT_S)
    try:
        if args.once:
            return _print_once(client, address, args.json)
        _watch(client, address, args.interval)
    except KeyboardInterrupt:
        pass
    finally:
        client.close()
    return 0


def _interval(text: str) -> float:
    """argparse type for --interval: a positive number of seconds."""
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return value


def add_status_parser(subparsers: Any) -> None:
    """Register `spinal status` on the top-level subparsers (tools/cli.py wires it in)."""
    p = subparsers.add_parser(
        "status",
        help="watch a running daemon",
        description="Show the daemon's safety state, loop timing, active and shadow policies and recent "
        "safety transitions, refreshed until Ctrl-C. Needs no token: status changes nothing.",
    )
    add_target_arguments(p, token=False)
    p.add_argument(
        "--interval", type=_interval, default=0.5, metavar="S", help="refresh period (default 0.5 s)"
    )
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument(
        "--json", action="store_true", help="with --once: print the status reply as one JSON object"
    )
    p.set_defaults(func=cmd_status)
