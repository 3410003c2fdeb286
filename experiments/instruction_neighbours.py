#!/usr/bin/env python
"""Where CALVIN's held-out instructions land among the training ones, in the frozen sentence encoder's space.

    python experiments/instruction_neighbours.py
    python experiments/instruction_neighbours.py --leave-one-out   # + how well the training wording predicts itself

A policy trained on the training paraphrases is evaluated on CALVIN's held-out instruction of each task. If that
instruction's nearest training paraphrase belongs to another task, a policy that interpolates between the
paraphrases it saw is pointed at the wrong task before it moves. The table lists every such task, with the cosine
to its nearest own paraphrase and to the paraphrase it lands on; the last line counts them. ``--leave-one-out``
adds how often each training paraphrase, left out, is nearest its own task: by the nearest remaining paraphrase and
by the nearest task mean (what snapping an instruction onto the training wording at inference would rest on).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from rich.console import Console
from rich.table import Table

from envs.language import EVAL_INSTRUCTIONS, TRAIN_INSTRUCTIONS, embed_instruction


def nearest_training_tasks() -> list[dict]:
    """For each task: the task of the training paraphrase nearest its held-out instruction, and both cosines."""
    tasks = sorted(TRAIN_INSTRUCTIONS)
    labels = [task for task in tasks for _ in TRAIN_INSTRUCTIONS[task]]
    paraphrases = np.stack([embed_instruction(s) for task in tasks for s in TRAIN_INSTRUCTIONS[task]])
    paraphrases /= np.linalg.norm(paraphrases, axis=1, keepdims=True)
    rows = []
    for task in tasks:
        held_out = embed_instruction(EVAL_INSTRUCTIONS[task])
        cosine = paraphrases @ (held_out / np.linalg.norm(held_out))
        own = max(c for c, label in zip(cosine, labels) if label == task)
        nearest = int(np.argmax(cosine))
        rows.append(dict(task=task, instruction=EVAL_INSTRUCTIONS[task], nearest_task=labels[nearest],
                         nearest_cosine=float(cosine[nearest]), own_cosine=float(own)))
    return rows


def leave_one_out() -> dict[str, int]:
    """How many training paraphrases, each left out of the rest, are nearest their own task: by the nearest
    remaining paraphrase, and by the nearest task mean (normalised) of the remaining paraphrases."""
    tasks = sorted(TRAIN_INSTRUCTIONS)
    bank = {t: np.stack([embed_instruction(s) for s in TRAIN_INSTRUCTIONS[t]]) for t in tasks}
    bank = {t: vectors / np.linalg.norm(vectors, axis=1, keepdims=True) for t, vectors in bank.items()}
    hits = {"nearest paraphrase": 0, "nearest task mean": 0, "paraphrases": 0}
    for task in tasks:
        for i, query in enumerate(bank[task]):
            rest = {t: np.delete(v, i, axis=0) if t == task else v for t, v in bank.items()}
            nearest = max(tasks, key=lambda t: float((rest[t] @ query).max()))
            means = {t: v.mean(axis=0) / np.linalg.norm(v.mean(axis=0)) for t, v in rest.items()}
            by_mean = max(tasks, key=lambda t: float(means[t] @ query))
            hits["nearest paraphrase"] += nearest == task
            hits["nearest task mean"] += by_mean == task
            hits["paraphrases"] += 1
    return hits


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--leave-one-out", action="store_true", help="also classify each training paraphrase "
                        "left out of the rest")
    args = parser.parse_args(argv)
    rows = nearest_training_tasks()
    wrong = [r for r in rows if r["nearest_task"] != r["task"]]
    table = Table(title="held-out instructions nearest another task's training paraphrase")
    for column in ("task", "held-out instruction", "lands on", "cosine to it", "cosine to own"):
        table.add_column(column)
    for r in wrong:
        table.add_row(r["task"], r["instruction"], r["nearest_task"], f"{r['nearest_cosine']:.3f}",
                      f"{r['own_cosine']:.3f}")
    console = Console()
    console.width = max(console.width, 140)
    console.print(table)
    own = np.array([r["own_cosine"] for r in rows])
    console.print(f"{len(wrong)} of {len(rows)} tasks; cosine of a held-out instruction to its own nearest "
                  f"paraphrase: mean {own.mean():.3f}, min {own.min():.3f}")
    if args.leave_one_out:
        hits = leave_one_out()
        console.print(f"leave-one-out over the {hits['paraphrases']} training paraphrases: own task by the nearest "
                      f"paraphrase {hits['nearest paraphrase']}, by the nearest task mean {hits['nearest task mean']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
