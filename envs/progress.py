"""The benchmark's progress bar (recorder, evaluation, trials): rich's, plus plain lines when nobody watches a terminal.

rich draws nothing until a bar stops when its output is not a terminal (a queued job writing to a log file, CI),
so an hour-long recording or evaluation would be silent until its end. ``LoggedProgress`` then prints one plain
line each time a task passes another tenth of its total.
"""

from __future__ import annotations

from rich.progress import Progress


class LoggedProgress(Progress):
    """``rich.progress.Progress`` that, off a terminal, prints a task's row at each ``1 / lines`` of its total."""

    def __init__(self, *columns, lines: int = 10, **kwargs):
        super().__init__(*columns, **kwargs)
        self.lines = lines
        self._lines_printed: dict = {}

    def update(self, task_id, **kwargs) -> None:
        super().update(task_id, **kwargs)
        if self.disable or self.console.is_terminal:
            return
        task = self._tasks[task_id]
        if not task.total:
            return
        passed = int(self.lines * min(task.completed, task.total) / task.total)
        # the last row is rich's own: it prints the bar once when it stops
        if self._lines_printed.get(task_id, 0) < passed < self.lines:
            self._lines_printed[task_id] = passed
            self.console.print(self.make_tasks_table([task]))
