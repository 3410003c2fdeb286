#!/usr/bin/env python
"""Single-task success of the Markov expert from chain-like starts, task by task.

    python experiments/markov_expert_trials.py --scene D --trials 20 --action-reference clamped

For each task, the first ``--trials`` training chains (``envs.make_chains`` under ``--seed``, never the evaluation
chains) whose first subtask is that task give the start states: the scene is put in the chain's start state and the
task started there; the expert acts every control step until the oracle fires or 360 steps pass. The table gives
successes and mean steps per task; ``--json`` writes the rows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.table import Table

import envs
from envs.chains import make_chains
from envs.experts.markov import SKILLS, MarkovExpert
from envs.files import atomic_write_json
from envs.robot import ACTION_REFERENCES


SEARCH_BLOCKS = 5  # blocks of 1920 training chains searched for starts; tasks that need a held block never open one


def starts_for(task: str, n: int, seed: int) -> list:
    """The start states of the first ``n`` training chains that begin with ``task`` (fewer, or none, for a task
    that rarely or never opens a chain: place_in_*, stack_block, unstack_block, lift_*_block_drawer)."""
    found, block = [], 0
    while len(found) < n and block < SEARCH_BLOCKS:
        found += [c.initial_state for c in make_chains(1920, seed=seed + block) if c.tasks[0] == task]
        block += 1
    return found[:n]


def run_task(env, expert, task: str, state) -> tuple[bool, int]:
    base = env.unwrapped
    base._set_physical_state(state)
    obs, _ = base.start_task(task)
    for step in range(base.ep_len):
        obs, _, terminated, _, _ = env.step(expert(obs))
        if terminated:
            return True, step + 1
    return False, base.ep_len


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", choices=envs.SCENE_NAMES, default="D")
    parser.add_argument("--tasks", nargs="+", default=sorted(SKILLS), choices=sorted(SKILLS), metavar="TASK")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="training-chain seed")
    parser.add_argument("--action-reference", choices=ACTION_REFERENCES, default="target")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error(f"--trials must be >= 1, got {args.trials}")
    env = gym.make(f"CalvinReplica-{args.scene}-v0", obs_mode="state", action_reference=args.action_reference)
    env.reset(seed=args.seed)
    expert = MarkovExpert(env)
    rows = {}
    table = Table(title=f"Markov expert, scene {args.scene}, action reference {args.action_reference}")
    for column in ("task", "success", "mean steps"):
        table.add_column(column, justify="left" if column == "task" else "right")
    for task in args.tasks:
        outcomes = [run_task(env, expert, task, s) for s in starts_for(task, args.trials, args.seed)]
        wins = [steps for ok, steps in outcomes if ok]
        rows[task] = dict(trials=len(outcomes), successes=len(wins), mean_steps=float(np.mean(wins)) if wins else None)
        table.add_row(task, f"{len(wins)}/{len(outcomes)}" if outcomes else "no chain opens with it",
                      f"{np.mean(wins):.0f}" if wins else "-")
    Console().print(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(args.json, dict(vars(args), json=str(args.json), rows=rows), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
