#!/usr/bin/env python
"""The Markov expert on training-generator chains (never CALVIN's 1000 evaluation chains): where chains break.

    python experiments/markov_expert_chains.py --scene D --chains 200 --action-reference clamped --tasks close_drawer

Runs ``--chains`` training chains (the env's ``chains="train"`` stream under ``--seed``) under CALVIN's protocol
with the Markov expert and prints, per task, its successes over its attempts, and for each failed subtask the chain's
position in the stream, the subtask's index and the tasks before it (``--tasks``: list only the failures of these).
Chain k of a run is reproduced by the same ``--seed`` and ``--skip k`` with ``--chains 1``.
"""

from __future__ import annotations

import argparse
import collections
import sys

import gymnasium as gym

import envs
from envs.experts.markov import MarkovExpert
from envs.robot import ACTION_REFERENCES


def run(scene: str, n: int, seed: int, reference: str, skip: int = 0):
    env = gym.make(f"CalvinReplica-{scene}-v0", obs_mode="state", chains="train", action_reference=reference)
    expert = MarkovExpert(env)
    attempts, failures = collections.Counter(), []
    obs, _ = env.reset(seed=seed)
    for k in range(skip + n):
        if k > 0:  # after a failure, a skipped chain or a chain's fifth success, reset() starts the next chain
            obs, _ = env.reset()
        if k < skip:
            continue
        tasks = tuple(env.unwrapped.chain.tasks)
        for i, task in enumerate(tasks):
            if i > 0:
                obs, _ = env.reset()
            attempts[task] += 1
            terminated = truncated = False
            while not (terminated or truncated):
                obs, _, terminated, truncated, _ = env.step(expert(obs))
            if not terminated:
                failures.append((k, i, task, tasks[:i]))
                break
    env.close()
    return attempts, failures


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", choices=envs.SCENE_NAMES, default="D")
    parser.add_argument("--chains", type=int, default=100)
    parser.add_argument("--skip", type=int, default=0, help="start at this chain of the stream")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--action-reference", choices=ACTION_REFERENCES, default="clamped")
    parser.add_argument("--tasks", nargs="*", default=None, help="list only the failures of these tasks")
    args = parser.parse_args(argv)
    if args.chains < 1 or args.skip < 0:
        parser.error(f"--chains must be >= 1 and --skip >= 0, got {args.chains} and {args.skip}")
    attempts, failures = run(args.scene, args.chains, args.seed, args.action_reference, args.skip)
    failed = collections.Counter(task for _, _, task, _ in failures)
    for task in sorted(attempts, key=lambda t: (attempts[t] - failed[t]) / attempts[t]):
        print(f"{task:28s} {attempts[task] - failed[task]:4d}/{attempts[task]:<4d}")
    for k, i, task, before in failures:
        if args.tasks is None or task in args.tasks:
            print(f"chain {k} subtask {i}: {task} failed after {list(before)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
