"""LoggedProgress: rich's bar on a terminal, plain rows at each tenth when the output goes to a file."""

import io

from rich.console import Console
from rich.progress import MofNCompleteColumn, TextColumn

from envs.progress import LoggedProgress


def run_bar(console: Console, total: int) -> list[str]:
    with LoggedProgress(TextColumn("chains"), MofNCompleteColumn(), console=console) as bar:
        task = bar.add_task("chains", total=total)
        for _ in range(total):
            bar.update(task, advance=1)
    return console.file.getvalue().splitlines()


def test_off_a_terminal_a_row_at_each_tenth_and_rich_prints_the_last():
    rows = run_bar(Console(file=io.StringIO(), width=80), total=25)
    assert [row.split()[-1] for row in rows] == ["3/25", "5/25", "8/25", "10/25", "13/25", "15/25", "18/25",
                                                 "20/25", "23/25", "25/25"]


def test_a_short_task_prints_each_row_once():
    rows = run_bar(Console(file=io.StringIO(), width=80), total=3)
    assert [row.split()[-1] for row in rows] == ["1/3", "2/3", "3/3"]


def test_on_a_terminal_only_rich_draws():
    console = Console(file=io.StringIO(), width=80, force_terminal=True)
    with LoggedProgress(TextColumn("chains"), MofNCompleteColumn(), console=console, auto_refresh=False) as bar:
        task = bar.add_task("chains", total=25)
        for _ in range(25):
            bar.update(task, advance=1)
    assert "25/25" in console.file.getvalue() and "10/25" not in console.file.getvalue()


def test_a_disabled_bar_prints_nothing():
    console = Console(file=io.StringIO(), width=80)
    with LoggedProgress(TextColumn("chains"), MofNCompleteColumn(), console=console, disable=True) as bar:
        task = bar.add_task("chains", total=25)
        for _ in range(25):
            bar.update(task, advance=1)
    assert console.file.getvalue() == ""
