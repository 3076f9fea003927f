"""The terminal side of the CLI: the stderr console, the progress bar and its rate/ETA columns, Ctrl-C."""

from __future__ import annotations

import signal

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

# soft_wrap: a message is never broken inside a word, so a long path in it stays one copyable string
console = Console(stderr=True, soft_wrap=True)


def work_rate(task) -> float | None:
    """Samples per second. `opacify run` sets the task fields `worked` (samples rendered or failed in
    this run; resumed ones cost nothing and would inflate the rate) and `work_start`; other commands
    use rich's own estimate."""
    if "worked" not in task.fields:
        return task.finished_speed or task.speed
    seconds = task.get_time() - task.fields["work_start"]
    return task.fields["worked"] / seconds if task.fields["worked"] and seconds > 0 else None


class RateColumn(ProgressColumn):
    """Samples per minute (work_rate)."""

    def render(self, task) -> Text:
        speed = work_rate(task)
        return Text(f"{speed * 60:.1f} samples/min" if speed else "-- samples/min", style="cyan")


class RemainingColumn(TimeRemainingColumn):
    """The ETA at work_rate: resumed samples do not make the end look closer."""

    def render(self, task) -> Text:
        if "worked" not in task.fields or task.total is None or task.finished:
            return super().render(task)
        rate = work_rate(task)
        if not rate:
            return Text("-:--:--", style="progress.remaining")
        minutes, seconds = divmod(int((task.total - task.completed) / rate), 60)
        hours, minutes = divmod(minutes, 60)
        return Text(f"{hours:d}:{minutes:02d}:{seconds:02d}", style="progress.remaining")


class StopOnSigint:
    """Ctrl-C stops after the current sample; a second Ctrl-C stops at once.

    Blender runs Python callbacks during a render and swallows exceptions raised in them, so a
    KeyboardInterrupt raised there would be lost: the first SIGINT only sets a flag, checked between
    samples (in the progress callback, our own code)."""

    def __init__(self, out: Console):
        self.out, self.requested, self.previous = out, False, None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.out.print("[yellow]stopping after the current sample (Ctrl-C again to stop now)[/yellow]")

    def install(self) -> None:
        self.previous = signal.signal(signal.SIGINT, self._handler)

    def uninstall(self) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)

    def check(self) -> None:
        if self.requested:
            # the pipeline loads when a run is stopped, not with every command; workers of a pool finish
            # their current sample too
            from generator.run.pipeline import StopRequested  # noqa: PLC0415 - see above

            raise StopRequested


def progress_bar(description: str):
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        RateColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        RemainingColumn(),
    )
    return Progress(*columns, console=console, transient=False)


def training_bar():
    """Steps of a training run, with the loss in the description."""
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("steps"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    return Progress(*columns, console=console, transient=False)
