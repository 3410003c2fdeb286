#!/usr/bin/env python
"""Evaluate a policy on the CALVIN replica under CALVIN's long-horizon protocol (SR1-SR5, Avg. Len.).

    python evaluate.py --policy random --scene D --n-chains 100 --json results.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
from rich.console import Console

import envs
from tempo_sb3.evaluation import RandomPolicy, print_summary, run_chains, summarize

POLICIES = ("random",)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", choices=POLICIES, default="random", help="which policy to run")
    parser.add_argument("--scene", choices=envs.SCENE_NAMES, default="D", help="CALVIN scene (evaluation uses D)")
    parser.add_argument("--n-chains", type=int, default=1000, help="evaluation chains, from the first (max 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the policy's randomness")
    parser.add_argument("--obs-mode", choices=("rgb", "state"), default="rgb", help="observations (state: no cameras)")
    parser.add_argument("--action-chunk", type=int, default=10, help="control steps per policy action (1: 7-D env)")
    parser.add_argument("--json", type=Path, default=None, help="write avg_len, sr and per_task here")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if not 1 <= args.n_chains <= 1000:
        parser.error(f"--n-chains must be in [1, 1000], got {args.n_chains}")
    if args.json is not None and not args.json.parent.exists():
        parser.error(f"--json: folder {args.json.parent} does not exist")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    chunk = None if args.action_chunk == 1 else args.action_chunk
    env = gym.make(f"CalvinReplica-{args.scene}-v0", obs_mode=args.obs_mode, action_chunk=chunk, chains="eval")
    policy = RandomPolicy(env.action_space, seed=args.seed)
    results = run_chains(env, policy, range(args.n_chains), progress=not args.no_progress)
    env.close()
    summary = summarize(results)
    summary.update(policy=args.policy, scene=args.scene, seed=args.seed)
    console = Console()
    print_summary(summary, console)
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2))
        console.print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
