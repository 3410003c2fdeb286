"""Per-family successes of CALVIN evaluations: where in the 34 subtasks a policy's chains break.

    python -m analysis.families results/markov_expert/eval_sft_markov_abc_D_1000.json \\
        results/markov_expert/eval_markov_clamped_D_1000.json --markdown

One column per evaluation (``evaluate.py --json``), one row per family: the subtasks of that family the chains
reached, and the share of them completed (successes / attempts). A chain stops at its first failure, so a family
that comes late in chains is attempted less by a weak policy; attempts say how much each share rests on.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from analysis.compare import load_summary
from envs.tasks import TASKS

# The families in which the README's tables report subtasks; every one of the 34 tasks is in exactly one.
FAMILIES: dict[str, tuple[str, ...]] = {
    "push": tuple(t for t in TASKS if t.startswith("push_") and t.endswith(("_left", "_right"))),
    "rotate": tuple(t for t in TASKS if t.startswith("rotate_")),
    "lift": tuple(t for t in TASKS if t.startswith("lift_")),
    "place": ("place_in_slider", "place_in_drawer", "push_into_drawer"),
    "stack": ("stack_block", "unstack_block"),
    "articulated": ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right"),
    "lights": ("turn_on_lightbulb", "turn_off_lightbulb", "turn_on_led", "turn_off_led"),
}


def family_counts(summary: dict, path) -> dict[str, tuple[int, int]]:
    """{family: (successes, attempts)} from an evaluation's ``per_task``."""
    per_task = summary.get("per_task")
    if not isinstance(per_task, dict):
        raise ValueError(f"{path} holds no per_task table (evaluate.py --json writes one)")
    counts = {}
    for family, tasks in FAMILIES.items():
        attempts = sum(int(per_task[t]["count"]) for t in tasks if t in per_task)
        successes = sum(round(per_task[t]["success_rate"] * per_task[t]["count"]) for t in tasks if t in per_task)
        counts[family] = (successes, attempts)
    return counts


def _cell(successes: int, attempts: int) -> str:
    return f"{successes}/{attempts} ({100 * successes / attempts:.0f} %)" if attempts else "—"


def family_table(paths: list) -> tuple[list[str], list[list[str]]]:
    """Headers and rows: one row per family, one column per evaluation, and Avg. Len. last."""
    summaries = [(Path(p), load_summary(p)) for p in paths]
    counts = [family_counts(s, p) for p, s in summaries]
    headers = ["family", *[p.name for p, _ in summaries]]
    rows = [[family, *[_cell(*c[family]) for c in counts]] for family in FAMILIES]
    rows.append(["Avg. Len.", *[f"{s['avg_len']:.3f}" for _, s in summaries]])
    return headers, rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("evaluations", nargs="+", help="evaluate.py --json files")
    parser.add_argument("--markdown", action="store_true", help="print a markdown table instead")
    args = parser.parse_args(argv)
    try:
        headers, rows = family_table(args.evaluations)
    except ValueError as error:
        parser.error(str(error))
    if args.markdown:
        print("| " + " | ".join(headers) + " |")
        print("|" + "---|" * len(headers))
        for row in rows:
            print("| " + " | ".join(row) + " |")
        return
    table = Table(*headers)
    for row in rows:
        table.add_row(*row)
    Console(file=sys.stdout).print(table)


if __name__ == "__main__":
    main()
