#!/usr/bin/env python
"""How much of the expert's next action one observation explains, with and without the hidden commanded target.

    python experiments/markov_fit.py --train data/play_d data/play_d_s2 data/play_d_s3 --test data/play_d_holdout

The expert computes each action from the commanded target pose (``experiments/target_lag.py``), which
``robot_obs`` does not hold. A recording does not store it either, but it can be rebuilt: each episode starts from a
reset, where the target is put on the TCP, and every recorded action then moves it (``Robot.apply_relative_action``:
position clipped to the workspace, orientation wrapped). Three MLPs of the same size regress the next action (7-D)
on the same frames (successful segments: every frame with the expert's own label where the recordings hold it,
``expert_actions``, else the unperturbed frames and their executed actions): one on ``robot_obs``, ``scene_obs`` (and
``layout_obs`` where the recordings hold it: all of them must, or none) and the task's one-hot; one on the same plus target - TCP (position and orientation); one on the same plus the ``HISTORY``
actions sent before the frame (zeros before the episode's first), which a policy could be given, as it sent them.
Language is left out on purpose (the task is given exactly), so that what the first cannot fit is what the
observation does not determine. The table gives the held-out mean squared error and R^2 of each, overall and for
translation, rotation and gripper; ``--training-scores`` adds each model's scores on (up to 20,000 of) its own training
frames, which tell a function the MLP cannot represent (both low) from one it fits but does not generalise from the
recordings' episodes (high on its own frames, low held out). The target - TCP row is left out for recordings made under another action
reference than CALVIN's integrating target.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table
from torch import nn

from envs.checks import positive_int
from envs.language import TRAIN_INSTRUCTIONS
from envs.robot import MAX_REL_ORN, MAX_REL_POS, WORKSPACE_HIGH, WORKSPACE_LOW, wrap_angle
from tempo_sb3.recordings import actions_before, load_shard, read_manifest

TASKS = sorted(TRAIN_INSTRUCTIONS)
GROUPS = {"all": slice(0, 7), "translation": slice(0, 3), "rotation": slice(3, 6), "gripper": slice(6, 7)}
HISTORY = 10  # actions: one chunk
TRAINING_SCORED = 20_000  # training frames --training-scores scores a model on (a fixed random subset)


def commanded_targets(robot_obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The target position and orientation before each action of an episode that starts from a reset."""
    position, euler = robot_obs[0, :3].astype(np.float64), robot_obs[0, 3:6].astype(np.float64)
    positions, eulers = np.empty((len(actions), 3)), np.empty((len(actions), 3))
    for t, action in enumerate(actions):
        positions[t], eulers[t] = position, euler
        position = np.clip(position + action[:3] * MAX_REL_POS, WORKSPACE_LOW, WORKSPACE_HIGH)
        euler = wrap_angle(euler + action[3:6] * MAX_REL_ORN)
    return positions, eulers


def frames(directories) -> dict[str, np.ndarray]:
    """``observed`` (robot_obs, scene_obs, task one-hot), ``lag`` (target - TCP, 6), ``history`` (the HISTORY actions
    before, oldest first, 7 * HISTORY) and ``action`` of every usable frame."""
    parts = {"observed": [], "lag": [], "history": [], "action": []}
    for directory in map(Path, directories):
        for entry in read_manifest(directory)["shards"]:
            shard = load_shard(directory / entry["file"])
            robot, actions = shard["robot_obs"], shard["rel_actions"]
            positions, eulers = commanded_targets(robot, actions)
            lag = np.concatenate([positions - robot[:, :3], wrap_angle(eulers - robot[:, 3:6])], axis=1)
            history = actions_before(actions, HISTORY).reshape(len(actions), -1)
            # the expert's own label of every frame where the recording holds it (a perturbed frame's state is
            # then as good an example as any), else the executed action of the unperturbed frames
            labels = shard.get("expert_actions")
            for seg in shard["segments"]:
                if not seg["success"]:
                    continue
                span = np.arange(seg["start"], seg["end"])
                if labels is None:
                    span = span[~shard["perturbed"][span]]
                task = np.zeros((len(span), len(TASKS)), np.float32)
                task[:, TASKS.index(seg["task"])] = 1
                layout = [shard["layout_obs"][span]] if "layout_obs" in shard else []  # where the parts stand
                parts["observed"].append(np.concatenate([robot[span], shard["scene_obs"][span], *layout, task], axis=1))
                parts["lag"].append(lag[span])
                parts["history"].append(history[span])
                parts["action"].append((actions if labels is None else labels)[span])
    if not parts["action"]:
        raise ValueError(f"no usable frames in {list(map(str, directories))}")
    return {k: np.concatenate(v).astype(np.float32) for k, v in parts.items()}


def fit(inputs: np.ndarray, targets: np.ndarray, steps: int, seed: int) -> nn.Module:
    """An MLP (3 x 256, inputs standardised; constant ones left as they are) trained by Adam on the squared error."""
    th.manual_seed(seed)
    # A feature constant over the training frames (a block that never left its slot) keeps its scale: dividing
    # by its ~0 spread would blow up any held-out frame where it differs.
    mean, std = inputs.mean(0), inputs.std(0)
    std = np.where(std < 1e-3, 1.0, std).astype(np.float32)
    model = nn.Sequential(Standardize(mean, std), nn.Linear(inputs.shape[1], 256), nn.ReLU(), nn.Linear(256, 256),
                          nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, targets.shape[1]))
    optimizer = th.optim.Adam(model.parameters(), lr=1e-3)
    x, y, rng = th.as_tensor(inputs), th.as_tensor(targets), np.random.default_rng(seed)
    for _ in range(steps):
        index = th.as_tensor(rng.integers(len(x), size=256))
        loss = ((model(x[index]) - y[index]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return model.eval()


class Standardize(nn.Module):
    def __init__(self, mean: np.ndarray, std: np.ndarray):
        super().__init__()
        self.register_buffer("mean", th.as_tensor(mean))
        self.register_buffer("std", th.as_tensor(std))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return (x - self.mean) / self.std


def scores(model: nn.Module, inputs: np.ndarray, targets: np.ndarray) -> dict[str, tuple[float, float]]:
    """(MSE, R^2) per action group."""
    with th.no_grad():
        error = (model(th.as_tensor(inputs)).numpy() - targets) ** 2
    return {name: (float(error[:, dims].mean()), float(1 - error[:, dims].mean() / targets[:, dims].var(0).mean()))
            for name, dims in GROUPS.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", nargs="+", required=True, help="recordings to fit on")
    parser.add_argument("--test", nargs="+", required=True, help="held-out recordings to score on")
    parser.add_argument("--steps", type=int, default=8000, help="Adam steps of batch 256 per model")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--training-scores", action="store_true",
                        help="also score each model on (up to 20,000 of) its own training frames")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    try:
        positive_int("--steps", args.steps)
        train, test = frames(args.train), frames(args.test)
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    table = Table(title=f"next action from one frame: {len(train['action'])} training frames, "
                        f"{len(test['action'])} held-out frames, MSE (R^2)")
    table.add_column("inputs")
    for name in GROUPS:
        table.add_column(name)
    rows = [("robot_obs, scene_obs, task", None), ("the same + target - TCP", "lag"),
            (f"the same + the {HISTORY} actions before", "history")]
    if any(read_manifest(d)["config"].get("action_reference", "target") != "target" for d in args.train + args.test):
        rows.pop(1)  # the rebuilt target integrates the actions: only CALVIN's reference does that
    for label, extra in rows:
        def inputs(data):
            return data["observed"] if extra is None else np.concatenate([data["observed"], data[extra]], axis=1)

        model = fit(inputs(train), train["action"], args.steps, args.seed)
        row = scores(model, inputs(test), test["action"])
        table.add_row(label, *(f"{mse:.3f} ({r2:.2f})" for mse, r2 in row.values()))
        if args.training_scores:
            own = np.random.default_rng(args.seed).permutation(len(train["action"]))[:TRAINING_SCORED]
            row = scores(model, inputs(train)[own], train["action"][own])
            table.add_row("  (its own training frames)", *(f"{mse:.3f} ({r2:.2f})" for mse, r2 in row.values()))
    console = Console()
    console.width = max(console.width, 120)
    console.print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
