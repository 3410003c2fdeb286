#!/usr/bin/env python
"""How far a few Adam steps move a pretrained flow expert's chunks, and what that does to its success.

    python experiments/adam_step_sensitivity.py --model checkpoints/sft_state_blockslide/policy.pt \\
        --demos data/blockslide --env BlockSlide-v0 --lr 3e-6 3e-5 --steps 75 --trials 20

Each run copies the SFT policy and takes ``--steps`` Adam steps on the expert along one steady direction (lower the
TCP: the loss is the mean z entry of the deterministic chunk), as an actor update does when the critic's gradient
points the same way batch after batch. It prints the mean absolute change of each of the 7 chunk entries over
observations of the recording, and the success over trials 0 .. ``--trials`` - 1 (``envs.trials``).
Adam's step is about ``lr`` per parameter whatever the gradient's size, so a steady direction moves every
parameter together; the question is how much that moves the output of a relative-action policy.
"""

from __future__ import annotations

import argparse
import copy
import sys

import gymnasium as gym
import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table

import envs  # noqa: F401  (registers the ids)
from envs.evaluation import ChunkPolicy
from tempo_sb3.policies import load_model
from tempo_sb3.sft import DemoDataset
from envs.trials import run_trials, summarize_trials


def nudged(policy, obs: dict, lr: float, steps: int):
    """A copy of ``policy`` after ``steps`` Adam steps on its expert that lower the chunk's z entry."""
    policy = copy.deepcopy(policy)
    optimizer = th.optim.Adam(policy.expert.parameters(), lr=lr)
    with th.no_grad():
        z = policy.projection(policy.backbone(obs))
    for _ in range(steps):
        loss = policy.expert.act(z, deterministic=True)[..., 2].mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return policy


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="a saved SFT VLAPolicy (state backbone)")
    parser.add_argument("--demos", required=True, help="a recording of the same env, for the observations")
    parser.add_argument("--env", required=True, choices=envs.REALWORLD_ENV_IDS)
    parser.add_argument("--lr", type=float, nargs="+", default=[3e-6, 3e-5])
    parser.add_argument("--steps", type=int, default=75)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    th.manual_seed(args.seed)
    data = DemoDataset([args.demos], "state", 10)
    rng = np.random.default_rng(args.seed)
    obs = {k: th.as_tensor(v) for k, v in data.batch(rng.integers(len(data), size=256), rng)[0].items()}
    base = load_model(args.model)
    with th.no_grad():
        reference = base(obs)
    env = gym.make(args.env, obs_mode="state", action_chunk=10)
    table = Table(title=f"{args.steps} Adam steps on the expert toward a lower TCP, {args.env}")
    for column in ("lr", "mean |change| of the 7 chunk entries", f"success of {args.trials}"):
        table.add_column(column)
    runner = ChunkPolicy(base, env)
    base_success = summarize_trials(run_trials(env, runner, range(args.trials), progress=False))["summed_reward"]
    table.add_row("0 (the SFT policy)", "0", str(base_success))
    for lr in args.lr:
        runner.policy = nudged(base, obs, lr, args.steps)
        with th.no_grad():
            change = (runner.policy(obs) - reference).abs().mean((0, 1)).numpy()
        success = summarize_trials(run_trials(env, runner, range(args.trials), progress=False))["summed_reward"]
        table.add_row(f"{lr:g}", " ".join(f"{c:.3f}" for c in change), str(success))
    env.close()
    Console(width=120).print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
