#!/usr/bin/env python
"""Which task a policy's instruction bottleneck recognises in CALVIN's held-out instruction of each task.

    python experiments/instruction_recognition.py --model runs/sft/NAME/policy.pt [--json results/.../FILE.json]

A policy trained with ``--task-bottleneck`` reads the instruction through a classifier over its training tasks
(tempo_sb3/vla/instruction.py). The table lists every task whose held-out instruction the classifier assigns to
another task, with the probability it gives each; the last lines count the held-out instructions it recognises and
the training paraphrases it classifies as their own task. A task the policy was not trained on is left out.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table

from envs.language import EVAL_INSTRUCTIONS, TRAIN_INSTRUCTIONS, embed_instruction
from tempo_sb3.model_files import atomic_write_json
from tempo_sb3.policies import load_model


def recognition(policy) -> dict:
    """The classifier's verdict on each held-out instruction and its accuracy on the training paraphrases."""
    bottleneck = getattr(policy.backbone, "instruction_bottleneck", None)
    if bottleneck is None:
        raise ValueError("the policy reads the instruction without a task bottleneck (train it with "
                         "--task-bottleneck)")
    classes = list(bottleneck.classes)
    tasks = [t for t in classes if t in EVAL_INSTRUCTIONS]

    def probabilities(sentences):
        with th.no_grad():
            lang = th.as_tensor(np.stack([embed_instruction(s) for s in sentences]), dtype=th.float32)
            return th.softmax(bottleneck.logits(lang), dim=-1).numpy()

    held_out = probabilities([EVAL_INSTRUCTIONS[t] for t in tasks])
    rows = [dict(task=t, instruction=EVAL_INSTRUCTIONS[t], recognised_as=classes[int(p.argmax())],
                 p_own=float(p[classes.index(t)]), p_recognised=float(p.max())) for t, p in zip(tasks, held_out)]
    training = [(t, s) for t in tasks for s in TRAIN_INSTRUCTIONS[t]]
    train_probs = probabilities([s for _, s in training])
    train_correct = sum(classes[int(p.argmax())] == t for (t, _), p in zip(training, train_probs))
    return dict(tasks=rows, held_out_recognised=sum(r["recognised_as"] == r["task"] for r in rows),
                held_out_total=len(rows), training_recognised=int(train_correct), training_total=len(training),
                mean_p_own_held_out=float(np.mean([r["p_own"] for r in rows])))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="a saved policy (policy.pt or a TEMPO/FlowerRL .zip)")
    parser.add_argument("--json", default=None, help="also write the result here (atomically)")
    args = parser.parse_args(argv)
    try:
        result = recognition(load_model(args.model))
    except ValueError as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 2
    table = Table(title="held-out instructions recognised as another task")
    for column in ("task", "held-out instruction", "recognised as", "p(own)", "p(recognised)"):
        table.add_column(column)
    for row in result["tasks"]:
        if row["recognised_as"] != row["task"]:
            table.add_row(row["task"], row["instruction"], row["recognised_as"], f"{row['p_own']:.2f}",
                          f"{row['p_recognised']:.2f}")
    console = Console()
    console.print(table)
    console.print(f"held out: {result['held_out_recognised']} of {result['held_out_total']} recognised "
                  f"(mean p(own) {result['mean_p_own_held_out']:.2f}); training paraphrases: "
                  f"{result['training_recognised']} of {result['training_total']}")
    if args.json:
        atomic_write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
