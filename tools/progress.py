"""Progress of the long host tools (identification, training, evaluation): each stage's points done, rate
and time left, as a bar on a terminal, as a plain line every few seconds where stderr is not one (a log,
a pipe, a job scheduler), and as lines in a log file beside the results.

The tools call it as they called rich's Progress (`add_task`, `update`, `advance`), so a tool's loop
does not change; stdout stays for what a script reads."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, TextIO

LINE_EVERY_S = 10.0  # a plain line (stderr without a terminal, the log file) at most this often per stage


@dataclass
class _Stage:
    description: str
    total: float | None
    unit: str
    started: float = field(default_factory=time.monotonic)
    completed: float = 0.0
    last_line: float = 0.0
    note: str = ""  # the latest figures the work reports, e.g. a trainer's cost


def describe(stage: _Stage, now: float) -> str:
    """`stage: done/total unit, rate unit/s, time left`: what a person reading a log wants to know."""
    elapsed = max(now - stage.started, 1e-9)
    rate = stage.completed / elapsed
    done = f"{stage.completed:g}" + (f"/{stage.total:g}" if stage.total is not None else "")
    unit = f" {stage.unit}" if stage.unit else ""
    text = f"{stage.description}: {done}{unit}, {rate:.3g}{unit}/s, {_duration(elapsed)} so far"
    if stage.total is not None and stage.completed >= stage.total:
        text += ", done"
    elif stage.total is not None and rate > 0:
        text += f", {_duration((stage.total - stage.completed) / rate)} left"
    return f"{text}; {stage.note}" if stage.note else text


def _duration(seconds: float) -> str:
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"


class Progress:
    """A bar on a terminal, plain lines elsewhere, and lines in `log` (appended) either way."""

    def __init__(
        self, log: Path | None = None, quiet: bool = False, stream: TextIO | None = None, unit: str = "points"
    ) -> None:
        self._stream = stream or sys.stderr
        self._log_path = log
        self._log: TextIO | None = None
        self._quiet = quiet
        self._unit = unit
        self._stages: dict[int, _Stage] = {}
        self._bar: Any = None
        self._bar_ids: dict[int, Any] = {}

    def __enter__(self) -> Progress:
        return self.start()

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop(stopped=kind is not None)

    def start(self) -> Progress:
        if self._log_path is not None:
            self._log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self._log_path, "a")  # noqa: SIM115 -- closed by stop()
        if not self._quiet and self._stream.isatty():
            self._bar = _rich_bar(self._stream)
            self._bar.start()
        return self

    def stop(self, stopped: bool = False) -> None:
        """Each stage's last line (`stopped` when an exception ends the work), and the bar and log closed."""
        now = time.monotonic()
        for stage in self._stages.values():
            self._line(stage, now, force=True, stopped=stopped)
        if self._bar is not None:
            self._bar.stop()
        if self._log is not None:
            self._log.close()

    def add_task(self, description: str, total: float | None = None, unit: str | None = None) -> int:
        key = len(self._stages)
        self._stages[key] = _Stage(description, total, unit or self._unit)
        if self._bar is not None:
            self._bar_ids[key] = self._bar.add_task(description, total=total, note="")
        return key

    def update(
        self,
        task: int,
        *,
        description: str | None = None,
        completed: float | None = None,
        advance: float | None = None,
        total: float | None = None,
        note: str | None = None,
    ) -> None:
        stage = self._stages[task]
        if note is not None:
            stage.note = note
        now = time.monotonic()
        if description is not None and description != stage.description:
            self._line(stage, now, force=True)  # where the last stage under this name ended
            stage.description = description
        if total is not None:
            stage.total = total
        if completed is not None:
            stage.completed = completed
        if advance is not None:
            stage.completed += advance
        if self._bar is not None:
            bar_task = self._bar_ids[task]
            self._bar.update(
                bar_task,
                description=stage.description,
                completed=stage.completed,
                total=stage.total,
                note=stage.note,
            )
        self._line(stage, now)

    def advance(self, task: int, n: float = 1) -> None:
        self.update(task, advance=n)

    def _line(self, stage: _Stage, now: float, force: bool = False, stopped: bool = False) -> None:
        finished = stage.total is not None and stage.completed >= stage.total
        if not force and not finished and now - stage.last_line < LINE_EVERY_S:
            return
        if finished and stage.last_line < 0:
            return  # its final line is out already
        text = describe(stage, now) + (" (stopped)" if stopped and not finished else "")
        stage.last_line = -1.0 if finished else now
        if self._log is not None:
            self._log.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {text}\n")
            self._log.flush()
        if self._bar is None and not self._quiet:
            print(text, file=self._stream, flush=True)


def _rich_bar(stream: TextIO) -> Any:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.progress import Progress as RichProgress
    from rich.text import Text

    class Rate(ProgressColumn):
        """Items per second (rich's own speed column counts bytes)."""

        def render(self, task: Any) -> Text:
            speed = task.finished_speed or task.speed
            return Text(f"{speed:.3g}/s" if speed else "–/s")

    return RichProgress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        Rate(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[note]}"),
        console=Console(file=stream),
        transient=False,
    )
