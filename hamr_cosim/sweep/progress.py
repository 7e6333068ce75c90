"""The sweep's progress bar (rich): trials done of those to run, ok / failed, elapsed and ETA."""

from __future__ import annotations

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from hamr_cosim.sweep.runner import SweepProgress


class SweepBar:
    """`progress` callback of `run_sweep` drawing a bar on stderr; a context manager."""

    def __init__(self, label: str, disable: bool = False):
        self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[counts]}"), TimeElapsedColumn(), TextColumn("ETA"),
                            TimeRemainingColumn(), console=Console(stderr=True), disable=disable)
        self.label = label
        self.task = None

    def __call__(self, p: SweepProgress) -> None:
        counts = f"[green]{p.ok} ok[/] [red]{p.failed} failed[/]" + (f" ({p.skipped} done before)" if p.skipped else "")
        if self.task is None:
            if not p.to_run:
                return  # nothing to run: no bar
            self.task = self.bar.add_task(self.label, total=p.to_run, counts=counts)
            self.bar.start()
        self.bar.update(self.task, completed=p.done, counts=counts)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.task is not None:  # a bar never started would still print a blank line
            self.bar.stop()
