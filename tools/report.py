"""Turn a run summary into the few lines a person reads after `spinal run`, and measure what the
buses actually carried beside what the config planned."""

from __future__ import annotations

from typing import Any

from spinal.firmware_host.transports.bus_load import SERIAL_BITS_PER_BYTE


def add_measured_load(summary: dict[str, Any], config: Any) -> None:
    """Put each bus's measured traffic beside its planned load: frames (or bytes) the port counted over
    the run, per second, and the share of the bus they took. A CAN frame is costed at the planned
    flows' mean length with worst-case stuffing, so the two shares compare like with like."""
    seconds = (summary.get("ticks", 0) + summary.get("skipped", 0)) / config.loop.base_hz
    ports = summary["frames"]["ports"]
    for b in config.buses:
        load = summary["bus_load"].get(b.name)
        counts = ports.get(b.name)
        if load is None or counts is None or seconds <= 0:
            continue
        if b.kind == "can":
            frames = counts.get("rx_frames", 0) + counts.get("tx_frames", 0)
            bits_per_frame = load["share"] * b.bitrate / load["frames_per_s"] if load["frames_per_s"] else 0.0
            load["measured_frames"] = frames
            load["measured_frames_per_s"] = round(frames / seconds, 1)
            load["measured_share"] = round(frames * bits_per_frame / seconds / b.bitrate, 4)
        else:
            n = counts.get("rx_bytes", 0) + counts.get("tx_bytes", 0)
            load["measured_bytes"] = n
            load["measured_share"] = round(n * SERIAL_BITS_PER_BYTE / seconds / b.baud, 4)
        load["measured_over_s"] = round(seconds, 3)


def _pcts(h: dict[str, Any]) -> str:
    return f"p50 {h['p50']:.1f}  p99 {h['p99']:.1f}  p99.9 {h['p999']:.1f}  max {h['max']:.1f} µs"


def _rig_lines(name: str, r: dict[str, Any]) -> list[str]:
    pol = r["policy"]
    lines = [
        f"  rig {name} ({r['kind']}, {r['rate_hz']:g} Hz)",
        f"    policy       {pol['name']} v{pol['version']} ({pol['kind']}, sha256 {pol['sha256'][:12]}…)",
    ]
    if r.get("started_on"):
        lines.append(f"    started on   {r['started_on']}")
    acts = r.get("activations") or []
    if len(acts) > 1:  # the policy line is the last one; a swap's earlier policies go unnamed without these
        lines.append(f"    activations  {len(acts)}:")
        for a in acts:
            lines.append(
                f"      t={a['tick'] / r['rate_hz']:8.3f} s  {a['name']} v{a['version']} ({a['kind']}, "
                f"sha256 {a['sha256'][:12]}…)"
            )
    task = r["task"]
    if task.get("headline"):
        lines.append(f"    task         {task['headline']}")
    lines.append(f"    safety       final state {r['final_state']}; transitions:")
    for t in r["safety_transitions"]:
        lines.append(f"      t={t['t_s']:8.3f} s  {t['from']:>7} -> {t['to']:<7} {t['cause']}")
    for f in r.get("faults_after_shutdown") or []:
        lines.append(f"      t={f['t_s']:8.3f} s  after shutdown, not latched: {f['cause']}")
    f = r["frames"]
    faults = {k: v for k, v in f.items() if k not in ("decoded", "total_errors") and not isinstance(v, dict)}
    why = _counts(faults)
    lines.append(
        f"    frames       decoded {f.get('decoded', 0)}, dropped malformed {f.get('total_errors', 0)}"
        + (f" ({why})" if why else "")
    )
    for device, counts in f.items():  # a rig with several devices (FES: stimulator, exoskeleton)
        if isinstance(counts, dict):
            lines.append(f"      {device:<12} {_counts(counts) or 'nothing counted'}")
    tele = r["telemetry"]
    where = f", written to {tele['path']}" if tele["path"] else ", kept in memory (no --telemetry file)"
    sha = r.get("telemetry_sha256") or ""
    lines.append(
        f"    telemetry    {tele['rows']} rows ({tele['dropped']} dropped){where}, sha256 {sha[:16]}…"
    )
    return lines


def _failure_line(f: dict[str, Any]) -> str:
    lost = ""
    if "rows_not_written" in f:
        lost = f"{f['rows_not_written']} rows not written, "
    elif "frames_not_written" in f:
        lost = f"{f['frames_not_written']} frames not written, "
    return f"  NOT WRITTEN    {f['record']} {f['file']}: {lost}{f['error']}"


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"spinal run ({s['mode']}): {s['ticks']} ticks, {s['missed_deadlines']} missed deadlines "
        f"({s.get('skipped', 0)} skipped), longest miss streak {s.get('max_consecutive_misses', 0)}",
        f"  wake lateness  {_pcts(s['lateness_us'])}",
        f"  tick cost      {_pcts(s['exec_us'])}",
    ]
    for name, h in s.get("exec_us_by_phase", {}).items():
        lines.append(f"    {name:<18} {_pcts(h)}")
    for name, r in s["rigs"].items():
        lines += _rig_lines(name, r)
    for bus, load in s["bus_load"].items():
        line = f"  bus {bus:<10} planned {load['share']:.1%} ({load['frames_per_s']:.0f} per s, worst case)"
        if "measured_frames_per_s" in load:
            line += (
                f"; measured {load['measured_share']:.1%} ({load['measured_frames_per_s']:.0f} frames per s "
                f"over {load['measured_over_s']:g} s)"
            )
        elif "measured_share" in load:
            line += f"; measured {load['measured_share']:.1%} ({load['measured_bytes']} bytes)"
        lines.append(line)
    frames = s["frames"]
    for name, p in frames["ports"].items():
        parts = []
        for k, v in p.items():
            if k == "lost":
                parts.append("BUS LOST" if v else "not lost")
            elif not isinstance(v, dict):
                parts.append(f"{k.replace('_', ' ')} {v}")
        lines.append(f"  port {name:<9} " + ", ".join(parts))
    router = frames["router"]
    lines.append("  router         " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in router.items()))
    if s.get("process"):
        lines.append(f"  process        {s['process_described']}")
    died = (s.get("emulator") or {}).get("died")
    if died:
        lines.append(
            f"  EMULATOR DIED  process {died['pid']} {died['how']} {died['after_s']:g} s after it started"
            + (f": {died['last_words'][-1]}" if died["last_words"] else "")
        )
    log = s.get("can_log")
    if log:
        lines.append(f"  CAN log        {log['frames']} frames written to {log['path']}")
    for plot in s.get("plot") or []:
        lines.append(f"  plot           {plot}")
    if s.get("mcap"):
        lines.append(f"  mcap           {s['mcap']} (Foxglove, PlotJuggler: docs/live-view.md)")
    if s.get("view"):
        lines.append(f"  live view      {s['view']} (served while it ran)")
    for f in s.get("write_failures") or []:
        lines.append(_failure_line(f))
    return "\n".join(lines)


def _counts(counts: dict[str, Any]) -> str:
    """`name value, group (name value, ...)` for what is not zero or empty: a readable line, not a dict."""
    parts = []
    for key, value in counts.items():
        name = key.replace("_", " ")
        if isinstance(value, dict):
            inner = _counts(value)
            if inner:
                parts.append(f"{name} ({inner})")
        elif isinstance(value, list):
            if value:
                items = (f"({_counts(v)})" if isinstance(v, dict) else str(v) for v in value)
                parts.append(f"{name} {', '.join(items)}")
        elif value not in (0, None, ""):
            parts.append(f"{name} {value}")
    return ", ".join(parts)
