"""The one progress display of every command: a rich bar on stderr, so stdout stays the result.

    with progress_bar() as progress:
        task = progress.add_task("network+prior seq_0", total=len(sequence))
        progress.update(task, advance=1, status="12 nodes")

``status`` is an optional free-text field shown after the count. ``progress_bar(disable=True)``
(``--quiet``) keeps the same calls and shows nothing.
"""

from __future__ import annotations

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text


class _StatusColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(str(task.fields.get("status", "")))


def progress_bar(disable: bool = False, console: Console | None = None) -> Progress:
    """A bar per task: description, bar, done/total, status, elapsed and remaining time."""
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), _StatusColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=console or Console(stderr=True),
                    transient=False, disable=disable)
