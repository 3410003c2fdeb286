#!/usr/bin/env python
"""How well each way of training the task bottleneck's classifier recognises wordings it was not trained on,
measured on the training paraphrases alone (leave-two-out), so that a choice between them never looks at CALVIN's
held-out instructions.

    python experiments/instruction_classifier_cv.py [--methods sft_ce ...] [--json results/.../FILE.json]
    python experiments/instruction_classifier_cv.py --methods sft_ce logreg_c10 --held-out   # once, after choosing

The classifier is the linear layer of ``tempo_sb3/vla/instruction.py`` on the frozen MiniLM embedding. Each task
has twelve training paraphrases; fold k (of six) trains on ten of each task's and scores the two it left out
(paraphrases 2k and 2k + 1), so every paraphrase is scored once, by a classifier that never saw it (408 in all).
``--held-out`` also trains each method on all twelve and scores CALVIN's one held-out instruction per task (34):
the number that the policy's wording gap depends on, to be read once for the method the folds chose.

Methods (``METHODS``): ``nearest_mean`` (the bottleneck's start: cosine to each task's mean paraphrase, no
training); ``sft_ce`` (from that start, the cross-entropy SFT's ``--task-loss`` adds, with SFT's optimiser and
batches, 10k steps); ``sft_ce_noise`` and ``sft_ce_shift`` (the same on embeddings moved by isotropic noise of norm
0.4 or by a rewording shift of 0.65, tempo_sb3/demo_dataset.py); ``logreg_cC`` (L2-regularised logistic
regression, scikit-learn, inverse strength C). SFT also trains the classifier through the imitation loss, which
this study leaves out: it compares the recognition objective alone.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table
from sklearn.linear_model import LogisticRegression

from envs.language import EVAL_INSTRUCTIONS, TASK_NAMES, TRAIN_INSTRUCTIONS, embed_instruction
from tempo_sb3.demo_dataset import embedding_noise, rewording_shift
from tempo_sb3.model_files import atomic_write_json
from tempo_sb3.sft import SFTConfig
from tempo_sb3.vla.instruction import InstructionBottleneck

FOLDS = 6  # twelve paraphrases per task, two left out per fold


def nearest_mean(train: np.ndarray, seed: int) -> InstructionBottleneck:
    """train: (tasks, paraphrases, dim). The bottleneck as SFT starts it."""
    bottleneck = InstructionBottleneck(train.shape[-1], TASK_NAMES)
    bottleneck.set_prototypes({t: train[i] for i, t in enumerate(TASK_NAMES)})
    return bottleneck


def sft_ce(train: np.ndarray, seed: int, augment=None, steps: int = 10_000) -> InstructionBottleneck:
    """From the nearest-mean start, SFT's cross-entropy with SFT's default optimiser settings (AdamW, its rate and
    weight decay) on batches of SFT's size of random (task, paraphrase) pairs; ``augment(rng, lang, train)`` moves
    each batch's embeddings."""
    bottleneck = nearest_mean(train, seed)
    optimiser = th.optim.AdamW(bottleneck.classifier.parameters(), lr=SFTConfig.lr,
                               weight_decay=SFTConfig.weight_decay)
    rng = np.random.default_rng(seed)
    n_tasks, n_paraphrases = train.shape[:2]
    for _ in range(steps):
        tasks = rng.integers(n_tasks, size=SFTConfig.batch_size)
        lang = train[tasks, rng.integers(n_paraphrases, size=SFTConfig.batch_size)]
        if augment is not None:
            lang = augment(rng, lang, train)
        loss = th.nn.functional.cross_entropy(bottleneck.logits(th.as_tensor(lang)), th.as_tensor(tasks))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return bottleneck


def logistic_regression(train: np.ndarray, seed: int, c: float) -> InstructionBottleneck:
    """scikit-learn's multinomial logistic regression (L2, inverse strength ``c``), copied into a bottleneck."""
    n_tasks, n_paraphrases, dim = train.shape
    model = LogisticRegression(C=c, max_iter=5000, random_state=seed)
    model.fit(train.reshape(-1, dim), np.repeat(np.arange(n_tasks), n_paraphrases))
    bottleneck = nearest_mean(train, seed)
    with th.no_grad():
        bottleneck.classifier.weight.copy_(th.as_tensor(model.coef_, dtype=th.float32))
        bottleneck.classifier.bias.copy_(th.as_tensor(model.intercept_, dtype=th.float32))
    return bottleneck


METHODS = {
    "nearest_mean": nearest_mean,
    "sft_ce": sft_ce,
    "sft_ce_noise": lambda train, seed: sft_ce(
        train, seed, augment=lambda rng, lang, _: lang + embedding_noise(rng, lang.shape, 0.4)),
    "sft_ce_shift": lambda train, seed: sft_ce(
        train, seed, augment=lambda rng, lang, table: rewording_shift(rng, lang, table, 0.65)),
    **{f"logreg_c{c:g}": (lambda c: lambda train, seed: logistic_regression(train, seed, c))(c) for c in (1, 10, 100)},
}


def probabilities(bottleneck: InstructionBottleneck, lang: np.ndarray) -> np.ndarray:
    with th.no_grad():
        return th.softmax(bottleneck.logits(th.as_tensor(lang)), dim=-1).numpy()


def score(p: np.ndarray, truth: np.ndarray) -> dict:
    return dict(recognised=int((p.argmax(1) == truth).sum()), total=len(truth),
                mean_p_own=float(p[np.arange(len(truth)), truth].mean()),
                confused=sorted({(TASK_NAMES[t], TASK_NAMES[g]) for t, g in zip(truth, p.argmax(1)) if t != g}))


def cross_validate(method, table: np.ndarray, seed: int) -> dict:
    """table: (tasks, 12, dim). Every paraphrase scored by the fold that left it out."""
    n_tasks, n_paraphrases = table.shape[:2]
    probs, truth = [], []
    for fold in range(FOLDS):
        left_out = [2 * fold, 2 * fold + 1]
        kept = [i for i in range(n_paraphrases) if i not in left_out]
        bottleneck = method(table[:, kept], seed + fold)
        probs.append(probabilities(bottleneck, table[:, left_out].reshape(-1, table.shape[-1])))
        truth.append(np.repeat(np.arange(n_tasks), len(left_out)))
    return score(np.concatenate(probs), np.concatenate(truth))


def held_out(method, table: np.ndarray, seed: int) -> dict:
    """Trained on all twelve paraphrases, scored on CALVIN's held-out instruction of each task."""
    lang = np.stack([embed_instruction(EVAL_INSTRUCTIONS[t]) for t in TASK_NAMES])
    return score(probabilities(method(table, seed), lang), np.arange(len(TASK_NAMES)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS), metavar="METHOD",
                        help=f"which methods (default: all): {', '.join(METHODS)}")
    parser.add_argument("--held-out", action="store_true",
                        help="also score CALVIN's held-out instructions (read once, for the method the folds chose)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the result here (atomically)")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    th.manual_seed(args.seed)
    table = np.stack([np.stack([embed_instruction(s) for s in TRAIN_INSTRUCTIONS[t]]) for t in TASK_NAMES])
    result = {}
    for name in args.methods:
        result[name] = {"folds": cross_validate(METHODS[name], table, args.seed)}
        if args.held_out:
            result[name]["held_out"] = held_out(METHODS[name], table, args.seed)
    report = Table(title="training paraphrases recognised by a classifier that never saw them (six folds)")
    for column in ("method", "recognised", "mean p(own)", "tasks confused") + (
            ("held-out recognised", "held-out mean p(own)") if args.held_out else ()):
        report.add_column(column)
    for name, row in result.items():
        folds = row["folds"]
        cells = [name, f"{folds['recognised']} / {folds['total']}", f"{folds['mean_p_own']:.2f}",
                 str(len(folds["confused"]))]
        if args.held_out:
            cells += [f"{row['held_out']['recognised']} / {row['held_out']['total']}",
                      f"{row['held_out']['mean_p_own']:.2f}"]
        report.add_row(*cells)
    Console().print(report)
    if args.json:
        atomic_write_json(args.json, {"seed": args.seed, "methods": result})
    return 0


if __name__ == "__main__":
    sys.exit(main())
