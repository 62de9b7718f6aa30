"""`spinal`: one command with subcommands for the daemon, the emulator and the policy files.

Imports are deferred to each subcommand so `spinal run` never loads the training stack.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

from spinal.rt import strict_json


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help, except where there is none or the help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default is None or action.default is False or "(default" in text:
            return text
        return super()._get_help_string(action) or text


class _Parser(argparse.ArgumentParser):
    """Every subcommand's parser shows defaults (`spinal X --help`)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]


def _fail(command: str, exc: BaseException | str) -> int:
    """One line on stderr naming what is wrong, and the refusal status."""
    lines = str(exc).splitlines() or [type(exc).__name__]
    print(f"spinal {command}: {lines[0]}", file=sys.stderr)
    return EXIT_REFUSED


def _seed(text: str) -> int:
    """An emulator seed: a whole number that numpy's generators take (0 .. 2**63 - 1)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text}: must be a whole number") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"{text}: must be at least 0 and below 2**63")
    return value


EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_REFUSED = 2
EXIT_SAFE = 3
EXIT_ARMING_TIMEOUT = 4
EXIT_ESTOP = 5
EXIT_BUS_LOST = 6
EXIT_RECORD_LOST = 7  # the run was clean, but a record file (telemetry, CAN log, stats, plot) is incomplete
EXIT_INTERRUPTED = 130  # the shell's 128 + SIGINT, for Ctrl-C before a run has started


def run_exit_code(summary: dict) -> int:
    """What a script should know about a finished run (the codes are documented in `spinal run --help`)."""
    rigs = summary["rigs"].values()
    if any(p.get("lost") for p in summary["frames"]["ports"].values()):
        return EXIT_BUS_LOST
    if any(t["to"] == "ESTOP" for r in rigs for t in r["safety_transitions"]):
        return EXIT_ESTOP
    if any(r.get("arming_timeouts") for r in rigs):
        return EXIT_ARMING_TIMEOUT
    if any(t["to"] == "SAFE" for r in rigs for t in r["safety_transitions"]):
        return EXIT_SAFE
    if summary.get("write_failures"):
        return EXIT_RECORD_LOST
    return EXIT_OK


def _apply_run_overrides(config, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from dataclasses import replace

    from spinal.tools.bus_overrides import bus_overrides

    overrides = bus_overrides(config, args.can or [])
    if overrides:
        config = config.with_bus_addresses(overrides)
    for spec in config.rigs:
        emu = dict(spec.emulator_section())
        if args.no_emulator or overrides:
            emu["enabled"] = False
        if args.seed is not None:
            emu["seed"] = args.seed
        config = config.with_rig(replace(spec, emulator=emu))
    if args.no_control:
        config = replace(config, control=replace(config.control, enabled=False))
    if args.store:
        config = replace(config, store_dir=Path(args.store).resolve())
    return config


def _estop_on_sigusr1(daemon: Any) -> None:
    """SIGUSR1 e-stops every rig: the stop that needs no connection and no control process."""
    signal.signal(signal.SIGUSR1, lambda signum, frame: daemon.request_estop("e-stop by signal SIGUSR1"))


def cmd_run(args: argparse.Namespace) -> int:
    from spinal.firmware_host.config import ConfigError, load_config
    from spinal.firmware_host.daemon import Daemon, DaemonError, RunOptions
    from spinal.tools.report import add_measured_load, format_summary

    if args.duration is not None and not args.duration >= 0:
        print(
            f"spinal run: --duration {args.duration}: must be 0 (until a signal) or more seconds",
            file=sys.stderr,
        )
        return EXIT_REFUSED
    if args.plot and not args.telemetry:
        print(
            "spinal run: --plot needs --telemetry PATH (the plot is drawn from the telemetry log)",
            file=sys.stderr,
        )
        return EXIT_REFUSED
    from spinal.firmware_host.control.process import ControlError, ControlProcess
    from spinal.firmware_host.policy_store import PolicyStore, StoreError

    refused = _check_view_and_mcap(args)
    if refused:
        print(f"spinal run: {refused}", file=sys.stderr)
        return EXIT_REFUSED
    scratch = tempfile.TemporaryDirectory(prefix="spinal-run-") if args.mcap and not args.telemetry else None
    emulator_proc = None
    emulator_thread = None
    control: ControlProcess | None = None
    view = None
    try:
        config = _apply_run_overrides(load_config(args.config, args.set), args)
        emulated = [r for r in config.rigs if r.emulator_section().get("enabled")]
        if args.lockstep and len(emulated) != len(config.rigs):
            raise ConfigError("--lockstep runs the emulator in-process; it cannot drive real boards")
        telemetry = Path(args.telemetry) if args.telemetry else None
        if scratch is not None:  # --mcap without --telemetry: the MCAP is written from a scratch log
            telemetry = Path(scratch.name) / "run.tlm"
        if args.view and (args.lockstep or not config.control.enabled):
            raise ConfigError(
                "--view reads the daemon through its control channel: it needs a real-time run with "
                "[control] enabled (not --lockstep or --no-control)"
            )
        options = RunOptions(
            duration_s=args.duration or None,
            lockstep=args.lockstep,
            telemetry_path=telemetry,
            can_log=Path(args.can_log) if args.can_log else None,
        )
        if config.control.enabled and not args.lockstep:
            # The control channel runs in its own process (nothing it receives may cost the loop a
            # deadline); it binds first, so a port in use is refused before any store, bus or
            # emulator is opened.
            control = ControlProcess.start(config)
        if args.view:
            from spinal.tools.live_view import ViewProcess

            assert control is not None
            view = ViewProcess.start(
                control.address, Path(args.config).resolve(), args.view, config.process.control_cpu_affinity
            )
            print(f"spinal run: live view on {view.url} (Foxglove: Open connection)", file=sys.stderr)
        store = None
        if config.store_dir is not None and not args.lockstep:
            store = PolicyStore(config.store_dir)  # a damaged store is named file by file
        if args.lockstep:
            from spinal.device_sim.lockstep import Lockstep

            runner = Lockstep(config, options, store=store)
            daemon = runner.daemon
            run = runner.run
        else:
            if emulated and args.emulator == "process":
                from spinal.device_sim.process import EmulatorProcess

                emulator_proc = EmulatorProcess(
                    Path(args.config),
                    seed=args.seed,
                    cpus=config.process.emulator_cpu_affinity,
                    overrides=args.set,
                )
                config = config.with_bus_addresses(
                    {b: a for b, a in emulator_proc.addresses.items() if b in {x.name for x in config.buses}}
                )
            elif emulated:
                from spinal.device_sim.inprocess import EmulatorThread

                emulator_thread = EmulatorThread(config)
            daemon = Daemon(config, options, store=store)
            run = daemon.run
            _estop_on_sigusr1(daemon)  # before the channel serves: whoever can reach it can signal too
            if control is not None:
                control.attach(daemon)  # after the daemon recorded its starting policies in the store
            if emulator_thread is not None:
                emulator_thread.start()
    except (ConfigError, DaemonError, ControlError, StoreError, ValueError, OSError, RuntimeError) as exc:
        print(f"spinal run: {exc}", file=sys.stderr)
        if view is not None:
            view.stop()
        if control is not None:
            control.stop()
        for thing in (emulator_thread, emulator_proc):
            if thing is not None:
                thing.close()
        return EXIT_REFUSED

    def on_signal(signum: int, _frame: object) -> None:
        daemon.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    _estop_on_sigusr1(daemon)
    try:
        summary = run()
        add_measured_load(summary, config)
        _add_child_affinity(summary, daemon, emulator_proc, control)
        if emulator_proc is not None:  # an emulator that died under the run says so here, not only in the log
            summary["emulator"] = {"pid": emulator_proc.pid, "died": emulator_proc.death}
    finally:
        if view is not None:
            view.stop()
        if control is not None:
            control.stop()
        for thing in (emulator_thread, emulator_proc):
            if thing is not None:
                thing.close()
    if args.plot:
        from spinal.tools.plot import plot_run

        plots = []
        for name in summary["rigs"]:
            path = summary["rigs"][name]["telemetry"]["path"]
            out = Path(args.plot)
            if len(summary["rigs"]) > 1:
                out = out.with_name(f"{out.stem}.{name}{out.suffix}")
            try:
                plot_run(Path(path), out, summary["rigs"][name].get("activations"))
            except OSError as exc:  # a full disk: said in the summary, like the records it could not hold
                summary["write_failures"].append(
                    {"record": "plot", "file": str(out), "error": exc.strerror or str(exc)}
                )
                continue
            plots.append(str(out))
        summary["plot"] = plots
    if args.mcap:
        refused = _write_run_mcap(summary, Path(args.mcap), scratch)
        if refused:
            print(f"spinal run: {refused}", file=sys.stderr)
    if view is not None:
        summary["view"] = view.url
    if args.json:
        print(strict_json.dumps(summary))
    else:
        print(format_summary(summary))
    return run_exit_code(summary)


def _check_view_and_mcap(args: argparse.Namespace) -> str | None:
    """What refuses --view or --mcap before anything starts (an address off loopback, a missing extra)."""
    if args.view:
        from spinal.tools.live_view import ViewError, check_view

        try:
            check_view(args.view)
        except ViewError as exc:
            return f"--view: {exc}"
    if args.mcap:
        from spinal.tools.mcap_export import check_writer

        try:
            check_writer(Path(args.mcap))
        except ValueError as exc:
            return f"--mcap: {exc}"
    return None


def _write_run_mcap(summary: dict[str, Any], out: Path, scratch: Any) -> str | None:
    """--mcap: the run's telemetry as MCAP, after the run (the loop never pays for it)."""
    from spinal.tools.mcap_export import write_mcap
    from spinal.tools.telemetry import read

    try:
        tlms = [read(r["telemetry"]["path"]) for r in summary["rigs"].values()]
        summary["mcap"] = write_mcap(tlms, out, summary)["path"]
    except (ValueError, OSError) as exc:
        return f"--mcap {out}: {exc}"
    finally:
        if scratch is not None:
            for r in summary["rigs"].values():
                r["telemetry"]["path"] = None  # the scratch log goes with its folder
            scratch.cleanup()
    return None


def _add_child_affinity(summary: dict[str, Any], daemon: Any, *children: Any) -> None:
    """The emulator's and control process's CPUs in the summary's process line, beside the loop's."""
    from dataclasses import replace

    report = daemon.process_report
    if report is None:
        return
    for name, child in zip(("emulator_cpu_affinity", "control_cpu_affinity"), children, strict=True):
        if child is not None:
            report = replace(report, **{name: child.affinity})
    summary["process"], summary["process_described"] = report.as_dict(), report.describe()


def plugin_names(kind: str) -> tuple[str, ...]:
    """A rig kind and its aliases, as its plug-in names them."""
    from spinal.firmware_host.rigs import plugin

    return plugin(kind).names


def cmd_sim_serve(args: argparse.Namespace) -> int:
    from spinal.device_sim.serve import ServeError, ServeOptions, serve
    from spinal.firmware_host.config import ConfigError, load_config

    try:
        if args.config:
            config = load_config(args.config, args.set)
            if args.rig and not any(args.rig in (r.name, *plugin_names(r.kind)) for r in config.rigs):
                raise ConfigError(f"{args.config} has no rig {args.rig!r}")
        elif args.rig:
            from spinal.device_sim.rigs import bench_config

            config = bench_config(args.rig, args.set)
        else:
            raise ServeError("name a rig (e.g. finger) or give --config CONFIG")
        options = ServeOptions(
            can=args.can,
            pty=args.pty,
            rate_hz=args.rate,
            duration_s=args.duration,
            seed=args.seed,
            parent_pid=args.parent,
        )
        options.check()
        return serve(config, options, lambda where: print(strict_json.dumps(where), flush=True))
    except (ConfigError, ServeError, ValueError, OSError) as exc:
        print(f"spinal sim serve: {exc}", file=sys.stderr)
        return EXIT_REFUSED


def cmd_policy_inspect(args: argparse.Namespace) -> int:
    from spinal.policies.bundle import BundleError, read_bundle
    from spinal.policies.kinds import build_policy

    try:
        bundle = read_bundle(args.file)
        build_policy(bundle)
    except BundleError as exc:
        print(f"spinal policy inspect: {exc}", file=sys.stderr)
        return 2
    doc = {"payload_sha256": bundle.payload_sha256, "payload_bytes": len(bundle.payload)}
    doc.update(bundle.manifest.as_dict())
    print(strict_json.dumps(doc, indent=2))
    return 0


def cmd_policy_verify(args: argparse.Namespace) -> int:
    from spinal.firmware_host.config import ConfigError, load_config
    from spinal.firmware_host.policy_loader import (
        PolicyRejected,
        TrustPolicy,
        check_trust,
        load_policy,
        rig_trust,
    )
    from spinal.policies.bundle import BundleError, unpack_bundle
    from spinal.policies.kinds import build_policy
    from spinal.policies.signing import SigningError, load_public_key

    try:
        data = Path(args.file).read_bytes()
        trusted = frozenset(load_public_key(Path(k)) for k in args.trust or [])
        if args.config:
            config = load_config(args.config)
            spec = config.rig_for_kind(unpack_bundle(data).manifest.rig)
            trust = rig_trust(spec) if spec is not None else TrustPolicy()
            if trusted:
                trust = TrustPolicy(True, trust.trusted_keys | trusted)
            loaded = load_policy(data, config, trust)
            bundle = loaded.bundle
            where = (
                f"binds to rig {loaded.rig} of {args.config}, its step {loaded.step_ns / 1e6:.3g} ms at "
                f"worst of its {loaded.budget_ns / 1e6:.3g} ms budget"
            )
        else:
            bundle = unpack_bundle(data)
            check_trust(bundle, TrustPolicy(bool(trusted), trusted))
            build_policy(bundle)
            where = "well formed (give --config to check it against a rig)"
    except (OSError, ConfigError, SigningError, BundleError, PolicyRejected) as exc:
        print(f"spinal policy verify: REFUSED: {exc}", file=sys.stderr)
        return 1
    signer = f"signed by key {bundle.signature.key_id}" if bundle.signature else "unsigned"
    print(f"OK {args.file}: {bundle.manifest.name} v{bundle.manifest.version}, {signer}, {where}")
    return 0


def cmd_policy_sign(args: argparse.Namespace) -> int:
    from spinal.policies.bundle import BundleError, atomic_write, read_bundle
    from spinal.policies.signing import SigningError, load_private_key, sign_bundle

    try:
        key = load_private_key(Path(args.key))
        data = sign_bundle(read_bundle(args.file), key)
    except (SigningError, BundleError) as exc:
        print(f"spinal policy sign: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or args.file)
    atomic_write(out, data)
    print(f"signed {out}")
    return 0


def cmd_policy_keygen(args: argparse.Namespace) -> int:
    from spinal.policies.signing import generate_keypair

    try:
        private, public = generate_keypair(Path(args.out))
    except FileExistsError:
        print(f"spinal policy keygen: {args.out} exists; not overwriting a key", file=sys.stderr)
        return 2
    print(f"private key {private} (keep it secret), public key {public} (list it in trusted_keys)")
    return 0


def _policy_maker(name: str, maker: Any) -> Any:
    """The handler of `spinal policy NAME` for one rig's default-policy maker."""

    def run(args: argparse.Namespace) -> int:
        try:
            line = maker.make(args)
        except (ValueError, OSError) as exc:  # config, bundle and payload errors are ValueErrors
            return _fail(f"policy {name}", exc)
        print(line)
        return EXIT_OK

    return run


def _emulated_rigs() -> list[str]:
    """Every installed rig with an emulated bench, by kind and alias."""
    from spinal.firmware_host.rigs import plugins

    return sorted(name for p in plugins() if p.emulator is not None for name in p.names)


def _add_policy_makers(pol: Any) -> None:
    """`spinal policy NAME` for every installed rig's default-policy makers."""
    from spinal.firmware_host.rigs import plugins

    for p in plugins():
        for name, ref in p.default_policies.items():
            maker = ref.load()
            sub = pol.add_parser(name, help=f"{maker.help} ({p.kind})", formatter_class=_Formatter)
            maker.add_arguments(sub)
            sub.set_defaults(func=_policy_maker(name, maker))


def cmd_plot(args: argparse.Namespace) -> int:
    from spinal.tools.plot import plot_run

    try:
        plot_run(Path(args.telemetry), Path(args.out))
    except (ValueError, OSError) as exc:
        return _fail("plot", exc)
    print(f"wrote {args.out}")
    return 0


def cmd_config_check(args: argparse.Namespace) -> int:
    from spinal.firmware_host.config import ConfigError, load_config
    from spinal.firmware_host.daemon import DaemonError
    from spinal.firmware_host.policy_store import StoreError
    from spinal.tools.config_cmd import check_config

    try:
        report = check_config(Path(args.config), load_config(args.config, args.set) if args.set else None)
    except (ConfigError, DaemonError, StoreError, OSError) as exc:
        print(f"spinal config check: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    print(f"{args.config}: OK")
    for line in report.lines:
        print(f"  {line}")
    return EXIT_OK


def cmd_config_reference(args: argparse.Namespace) -> int:
    from spinal.tools.config_cmd import reference_markdown

    text = reference_markdown()
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return EXIT_OK


def cmd_telemetry_info(args: argparse.Namespace) -> int:
    from spinal.tools.telemetry import format_info, read

    try:
        info = read(args.file).info()
    except ValueError as exc:
        return _fail("telemetry info", exc)
    print(strict_json.dumps(info, indent=1) if args.json else format_info(info))
    return EXIT_OK


def cmd_telemetry_export(args: argparse.Namespace) -> int:
    from spinal.tools.telemetry import export, read

    if args.mcap:
        return _export_mcap(args.file, Path(args.mcap))
    fmt, out = ("csv", args.csv) if args.csv else ("parquet", args.parquet)
    if len(args.file) > 1:
        return _fail(
            "telemetry export", f"--{fmt} takes one .tlm file, got {len(args.file)} (--mcap takes several)"
        )
    try:
        tlm = read(args.file[0])
        export(tlm, Path(out), fmt)
    except (ValueError, OSError) as exc:
        return _fail("telemetry export", exc)
    print(f"wrote {out} ({len(tlm.rows)} rows, {len(tlm.columns())} columns)")
    return EXIT_OK


def _export_mcap(files: list[str], out: Path) -> int:
    """`telemetry export FILE... --mcap OUT`: the events come from the run's `.stats.json` beside them."""
    from spinal.tools.mcap_export import summary_beside, write_mcap
    from spinal.tools.telemetry import read

    try:
        tlms = [read(f) for f in files]
        summary = summary_beside(Path(files[0]))
        written = write_mcap(tlms, out, summary)
    except (ValueError, OSError) as exc:
        return _fail("telemetry export", exc)
    events = "" if summary else " (no .stats.json beside it: no events)"
    print(f"wrote {out} ({written['messages']} messages on {len(written['channels'])} channels){events}")
    return EXIT_OK


def cmd_dbc(args: argparse.Namespace) -> int:
    from spinal.firmware_host.config import ConfigError, load_config
    from spinal.tools.dbc import dbc_text

    try:
        text = dbc_text(load_config(args.config), args.bus)
    except ConfigError as exc:
        return _fail("dbc", exc)
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return EXIT_OK


def cmd_doctor(args: argparse.Namespace) -> int:
    from spinal.tools.doctor import run_doctor

    return run_doctor(args)


def build_parser() -> argparse.ArgumentParser:
    from spinal import __version__

    p = _Parser(
        prog="spinal",
        description="Real-time controller for bio-inspired rigs: daemon, emulator and policy tools.",
    )
    p.add_argument("--version", action="version", version=f"spinal {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv: debug)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    from spinal.tools.config_set import add_set_argument

    run = sub.add_parser(
        "run",
        help="run the daemon on a config",
        description="Load CONFIG, arm every rig, run its policy under its safety supervisor, return "
        "every rig to its safe command and print a summary. In real time an emulated rig runs in its own "
        "process (`spinal sim serve`) behind USB-adapter ptys, as a bench would.",
        epilog="exit status: 0 clean run; 2 refused to start (config, policy, bus, or no room for the "
        "telemetry); 3 a rig latched SAFE; 4 arming timed out; 5 e-stop; 6 a bus was lost; 7 a record "
        "(telemetry, CAN log, stats or plot) could not be written in full, e.g. the disk filled: the run "
        "itself went on untouched and the summary's write_failures names each file and what it lost; "
        "1 an internal error. When several apply, the first in this order wins: bus lost, e-stop, "
        "arming timeout, SAFE, record lost. Signals: SIGINT or SIGTERM finish the run; SIGUSR1 e-stops "
        "every rig (a stop that needs no connection); a control process that dies latches every rig SAFE.",
    )
    run.add_argument("config", help="TOML config, e.g. configs/finger.toml")
    run.add_argument(
        "--duration", type=float, default=10.0, help="seconds to run (0: until Ctrl-C or SIGTERM)"
    )
    run.add_argument(
        "--lockstep",
        action="store_true",
        help="run against the in-process emulator on a simulated clock (fast, bit-reproducible)",
    )
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.add_argument("--telemetry", metavar="PATH", help="write the per-tick telemetry log here")
    run.add_argument("--plot", metavar="PNG", help="plot the run as its rig lays it out (needs --telemetry)")
    run.add_argument("--can-log", metavar="PATH", help="record every CAN frame (candump .log, .asc, .blf...)")
    run.add_argument(
        "--can",
        action="append",
        metavar="[BUS=]ADDRESS",
        help="override a bus address, e.g. --can slcan:/dev/pts/4 (repeatable)",
    )
    run.add_argument("--no-emulator", action="store_true", help="real boards: start no emulator")
    run.add_argument(
        "--emulator",
        choices=["process", "thread"],
        default="process",
        help="real time: the emulator in its own process (as a bench) or on a thread of this one",
    )
    run.add_argument("--seed", type=_seed, help="emulator seed (overrides the config)")
    run.add_argument("--no-control", action="store_true", help="do not open the control channel")
    run.add_argument("--store", metavar="DIR", help="policy store directory (overrides the config)")
    run.add_argument(
        "--mcap",
        metavar="OUT",
        help="after the run, write its telemetry as MCAP for Foxglove and PlotJuggler",
    )
    run.add_argument(
        "--view",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="serve a Foxglove live view on loopback while it runs (default 127.0.0.1:8765; `spinal view`)",
    )
    add_set_argument(run)
    run.set_defaults(func=cmd_run)

    sim = sub.add_parser("sim", help="hardware emulator").add_subparsers(dest="sim_command", required=True)
    serve = sim.add_parser(
        "serve",
        help="serve an emulated bench in real time",
        description="Run a rig's emulated boards as their own process: each CAN bus as a USB SLCAN "
        "adapter on a new pty (or on --can ADDRESS), each serial bus as a pty. Prints one JSON line "
        "naming them, then serves until killed. Requests are JSON lines on stdin: faults, e.g. "
        '{"board": "FDP", "fault": "drop", "cmd": "encoder"}, and {"request": "reset"}.',
    )
    serve.add_argument(
        "rig",
        nargs="?",
        help=f"rig kind or alias to emulate with its bench defaults: {', '.join(_emulated_rigs())}",
    )
    serve.add_argument("--config", help="wire the bench as this daemon config says (every rig in it)")
    serve.add_argument("--can", metavar="ADDRESS", help="python-can address to serve on instead of a pty")
    serve.add_argument("--pty", action="store_true", help="present USB adapters on new ptys")
    serve.add_argument("--seed", type=_seed, default=None, help="emulator seed (default: the config's)")
    serve.add_argument("--rate", type=float, default=1000.0, help="emulator tick rate (Hz)")
    serve.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    serve.add_argument(
        "--parent", type=int, metavar="PID", help="end when process PID ends (the daemon that started it)"
    )
    add_set_argument(serve)
    serve.set_defaults(func=cmd_sim_serve)

    pol = sub.add_parser("policy", help="policy files").add_subparsers(dest="policy_command", required=True)
    inspect = pol.add_parser("inspect", help="print a policy file's manifest after verifying it")
    inspect.add_argument("file")
    inspect.set_defaults(func=cmd_policy_inspect)
    verify = pol.add_parser(
        "verify",
        help="verify a policy file fully: hash, signature, executor, and with --config the rig binding",
        epilog="exit status: 0 the file verifies (and binds); 1 it is refused (the reason on stderr).",
    )
    verify.add_argument("file")
    verify.add_argument(
        "--config", help="daemon config to bind against (names, units, rate, envelope, trust)"
    )
    verify.add_argument("--trust", action="append", metavar="KEY.pub", help="require a signature by this key")
    verify.set_defaults(func=cmd_policy_verify)
    sign = pol.add_parser("sign", help="sign a policy file with an Ed25519 private key")
    sign.add_argument("file")
    sign.add_argument("--key", required=True, help="private key written by `spinal policy keygen`")
    sign.add_argument("--out", help="write the signed file here (default: in place, atomically)")
    sign.set_defaults(func=cmd_policy_sign)
    keygen = pol.add_parser("keygen", help="make an Ed25519 key pair: KEY (private, 0600) and KEY.pub")
    keygen.add_argument("--out", required=True, help="private key path; the public key goes to OUT.pub")
    keygen.set_defaults(func=cmd_policy_keygen)
    _add_policy_makers(pol)

    from spinal.tools.upload import add_upload_parser

    add_upload_parser(sub)
    from spinal.tools.status_view import add_status_parser

    add_status_parser(sub)
    from spinal.tools.live_view import add_view_parser

    add_view_parser(sub)
    from spinal.tools.control_cmd import add_control_parser

    add_control_parser(sub)
    from spinal.firmware_host.rigs import plugins

    for rig in plugins():  # each rig's own verbs (train, identify, evaluate ...), as its plug-in adds them
        if rig.cli is not None:
            rig.cli.load()(sub)

    from spinal.tools.papers import add_report_parser

    add_report_parser(sub)

    plot = sub.add_parser("plot", help="plot a telemetry log in the panels its rig put in its header")
    plot.add_argument("telemetry", help="a .tlm file written by `spinal run --telemetry`")
    plot.add_argument("--out", required=True, help="image to write (.png, .pdf, .svg)")
    plot.set_defaults(func=cmd_plot)

    cfg = sub.add_parser("config", help="check a config, or print the config reference").add_subparsers(
        dest="config_command", required=True
    )
    check = cfg.add_parser(
        "check",
        help="every load-time check `spinal run` makes, without opening a bus",
        description="Types and ranges of every key, the cross-checks between keys, each bus's planned load "
        "against its budget, the policy file's verification and binding to its rig, and the store. "
        "exit status: 0 the config would start; 2 it would be refused (the reason on stderr).",
    )
    check.add_argument("config", help="TOML config, e.g. configs/finger.toml")
    add_set_argument(check)
    check.set_defaults(func=cmd_config_check)
    ref = cfg.add_parser(
        "reference",
        help="print every section and key with its default, range and unit (docs/config.md)",
    )
    ref.add_argument("--out", metavar="FILE", help="write it here instead of to stdout")
    ref.set_defaults(func=cmd_config_reference)

    tel = sub.add_parser("telemetry", help="read a telemetry log").add_subparsers(
        dest="telemetry_command", required=True
    )
    info = tel.add_parser("info", help="the run a telemetry file records: rig, policy, rows, states, columns")
    info.add_argument("file", help="a .tlm file")
    info.add_argument("--json", action="store_true", help="print it as one JSON object")
    info.set_defaults(func=cmd_telemetry_info)
    export = tel.add_parser(
        "export",
        help="write the rows as CSV or Parquet, one named column per signal",
        description="Columns: t_s (seconds from the run's start), tick, state and state_name, every "
        "signal as FIELD.SIGNAL (observed.FDP.length_m, command.FDP.current_mA) and the rig's extras.",
    )
    export.add_argument("file", nargs="+", help="a .tlm file (with --mcap: every rig's of one run)")
    where = export.add_mutually_exclusive_group(required=True)
    where.add_argument("--csv", metavar="OUT", help="write CSV here")
    where.add_argument(
        "--parquet", metavar="OUT", help="write Parquet here (the run's header in its metadata)"
    )
    where.add_argument(
        "--mcap",
        metavar="OUT",
        help="write MCAP here: one channel per signal group of each rig, for Foxglove and PlotJuggler",
    )
    export.set_defaults(func=cmd_telemetry_export)

    dbc = sub.add_parser(
        "dbc",
        help="write the DBC for the boards a config puts on a CAN bus (for cantools, CAN viewers)",
        description="The messages of every board a config puts on the bus, each rig's plug-in writing its "
        "own (ODrive boards: CANSimple at node 0's ids + node << 5, named after the axis, and Get_Version). "
        "Decode a --can-log with it: python -m cantools decode FILE.dbc < finger.log",
    )
    dbc.add_argument("config", help="TOML config, e.g. configs/finger.toml")
    dbc.add_argument("--bus", help="which CAN bus (needed when the config has several)")
    dbc.add_argument("--out", metavar="FILE", help="write it here instead of to stdout")
    dbc.set_defaults(func=cmd_dbc)

    doctor = sub.add_parser(
        "doctor",
        help="which boards answer on each bus: rates, axis states, errors, firmware, bus load",
        description="Open every bus of CONFIG (starting the emulator as `spinal run` does, unless "
        "--no-emulator), ask every configured node for its firmware version and errors, listen, and "
        "report per node: heartbeat and encoder rates measured against the config's, axis state and "
        "errors, firmware; per bus: the load measured. Nothing is armed and no setpoint is sent. "
        "exit status: 0 every board answered as configured; 1 a board is silent, slow or in error; "
        "2 refused (config or bus). With --host: this machine's real-time set-up instead (kernel, "
        "isolated CPUs, governors, SCHED_FIFO and memory-lock limits, the CPUs CONFIG would use), "
        "each ok or warn with its fix; exit status 0 even with warnings.",
    )
    doctor.add_argument("config", nargs="?", help="TOML config, e.g. configs/finger.toml")
    doctor.add_argument(
        "--host", action="store_true", help="check this machine's real-time set-up (CONFIG optional)"
    )
    doctor.add_argument("--listen", type=float, default=1.0, metavar="S", help="seconds to listen per bus")
    doctor.add_argument(
        "--can", action="append", metavar="[BUS=]ADDRESS", help="override a bus address (repeatable)"
    )
    doctor.add_argument("--no-emulator", action="store_true", help="real boards: start no emulator")
    doctor.add_argument("--json", action="store_true", help="print the report as one JSON object")
    add_set_argument(doctor)
    doctor.set_defaults(func=cmd_doctor)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        level = logging.WARNING - 10 * min(args.verbose, 2)
        logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        return int(args.func(args))
    except KeyboardInterrupt:  # Ctrl-C outside a run's loop (a run handles it and prints its summary)
        print("spinal: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `spinal ... | head`: the reader left; say nothing more (Python's recipe)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_INTERNAL
    except ValueError as exc:  # a host tool's config (trainers, evaluations): one line, not a traceback
        from spinal.firmware_host.rig import ConfigError  # here: `spinal --help` stays light

        if not isinstance(exc, ConfigError):
            raise
        words = [w for w in (sys.argv[1:] if argv is None else argv) if not w.startswith("-")][:2]
        print(f"spinal {' '.join(words)}: {exc}", file=sys.stderr)
        return EXIT_REFUSED


if __name__ == "__main__":
    sys.exit(main())
