#!/usr/bin/env python
"""How well saved policies reproduce the chunks of a recording: open-loop fit, no simulation.

    python experiments/chunk_fit.py --demos data/play_d --frames 256 \\
        --model runs/sft_rgb_d/policy.pt runs/sft_rgb_abc/policy_8243steps_60min.pt

For ``--frames`` usable frames drawn with ``--seed`` (the same frames for every model), each model predicts its
deterministic chunk and the table gives the mean squared error against the recorded chunk, next to the recorded
chunks' variance (what predicting their mean would score), the error of the chunk's first and last action, and how
often the gripper command has the recorded sign. An expert whose action is a function of the observation can be
fitted best on the first action (the state is seen, the later ones depend on what follows); equal errors say the
recorded actions depend on something the observation does not hold.
A policy that fits its own training frames and still fails in closed loop is compounding its errors, not
underfitting. The models must share one observation mode (state or rgb) and chunk size: the frames are loaded once.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table

from tempo_sb3.policies import load_model
from analysis.scoring_frames import frame_parser, parse_frame_args, scoring_frames

BATCH = 32


def predicted_chunks(policy, obs: dict) -> np.ndarray:
    """The deterministic chunk for every frame of ``obs``, in batches of ``BATCH``."""
    n = len(next(iter(obs.values())))
    with th.no_grad():
        parts = [policy.predict({k: v[i:i + BATCH] for k, v in obs.items()}, deterministic=True)[0]
                 for i in range(0, n, BATCH)]
    return np.concatenate(parts)


def fit_row(policy, obs: dict, target: np.ndarray) -> dict:
    pred = predicted_chunks(policy, obs).reshape(target.shape)
    error = (pred - target) ** 2
    return dict(mse=float(error.mean()), first_mse=float(error[:, 0].mean()), last_mse=float(error[:, -1].mean()),
                gripper_agree=float((np.sign(pred[..., 6]) == np.sign(target[..., 6])).mean()))


def parse_args(argv=None) -> argparse.Namespace:
    return parse_frame_args(frame_parser(__doc__, "saved policies (policy.pt or an RL .zip)", 256), argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    th.set_num_threads(1)
    try:
        policies = {path: load_model(path) for path in args.model}
        obs, target = scoring_frames(list(policies.values()), args.demos, args.frames, args.seed)
    except ValueError as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 2
    table = Table(title=f"open-loop chunk fit on {args.frames} frames of {' '.join(args.demos)} "
                        f"(recorded chunks' variance {target.var(axis=0).mean():.3f})")
    for column in ("model", "MSE", "first action's MSE", "last action's MSE", "gripper sign agrees"):
        table.add_column(column)
    for path, policy in policies.items():
        policy.set_training_mode(False)
        row = fit_row(policy, obs, target)
        table.add_row(path, f"{row['mse']:.3f}", f"{row['first_mse']:.3f}", f"{row['last_mse']:.3f}",
                      f"{row['gripper_agree']:.1%}")
    console = Console()
    console.width = max(console.width, 120)  # the models' paths stay whole
    console.print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
