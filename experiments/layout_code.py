#!/usr/bin/env python
"""Does a policy read the training scene off the whole layout, and act on that instead of on the parts its task uses?

    python experiments/layout_code.py --model runs/sft/candidate/policy.pt --scene D --n-chains 200 --workers 2 \
        --json results/markov_expert/layout_code_candidate.json

The same validation chains (the training generator under ``--validation-seed``, never CALVIN's), twice: as the env
shows them, and with each layout part that the current subtask does not depend on (envs/task_parts.py) shown where the
training scene nearest in the parts it does depend on has that part (so for an LED task in D the policy sees scene C's
layout, whose button stands where D's does). The subtask's own parts, and everything else, are as they are. A policy
that acts on its task's parts alone scores the same both ways; one that recognises a training scene from the other
parts and acts on the scene does better when shown one. Prints both tables and their chain-by-chain difference.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np
from rich.console import Console

import envs  # noqa: F401
from envs.evaluation import comparison_table, env_settings, per_task_table, run_chains_parallel, summarize
from envs.files import atomic_write_json
from envs.scene import LAYOUT_PARTS
from envs.task_parts import task_layout_parts
from tempo_cli.evaluate import make_env, make_policy


def resting_layout(scene: str) -> np.ndarray:
    """(parts, 3): where scene's parts stand with every joint at 0 (the drawer shut, the door left, nothing pressed)."""
    env = make_env(scene, "state", None, layout_obs=True)
    try:
        env.reset(seed=0)
        table = env.unwrapped.table
        state = table.observation().copy()
        state[:4] = 0.0
        table.reset(state)
        return table.layout_observation().reshape(len(LAYOUT_PARTS), 3)
    finally:
        env.close()


def stand_ins(scene: str, training_scenes) -> dict[str, np.ndarray]:
    """For each task, the (parts, 3) shift that moves the parts it does not depend on from ``scene``'s places to the
    nearest training scene's (nearest: the smallest summed distance over the parts it does depend on); 0 elsewhere."""
    here = resting_layout(scene)
    there = {s: resting_layout(s) for s in training_scenes}
    shifts = {}
    for task in envs.CALVIN_TASKS:
        used = [LAYOUT_PARTS.index(p) for p in task_layout_parts(task)]
        nearest = min(training_scenes, key=lambda s: np.linalg.norm(there[s][used] - here[used], axis=1).sum())
        shift = there[nearest] - here
        shift[used] = 0.0
        shifts[task] = shift
    return shifts


class ShownElsewhere:
    """The policy, seeing the layout parts its current subtask does not depend on moved by ``shifts[task]``."""

    def __init__(self, policy, env, shifts: dict):
        self.policy, self.env, self.shifts = policy, env.unwrapped, shifts

    def begin_chain(self, chain_id: int) -> None:
        self.policy.begin_chain(chain_id)

    def __call__(self, obs):
        shift = self.shifts[self.env.task].reshape(-1).astype(np.float32)
        return self.policy({**obs, "layout_obs": obs["layout_obs"] + shift})


def make_shown_policy(env, model, shifts=None):
    policy = make_policy("model", 0, env, model=model)
    return policy if shifts is None else ShownElsewhere(policy, env, shifts)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--model", type=Path, required=True, help="a saved VLAPolicy that sees layout_obs")
    parser.add_argument("--scene", default="D", choices=list("ABCD"), help="where the chains run")
    parser.add_argument("--training-scenes", nargs="+", default=list("ABC"), choices=list("ABCD"),
                        help="the scenes the policy was trained in (the stand-in layouts come from them)")
    parser.add_argument("--n-chains", type=int, default=200)
    parser.add_argument("--validation-seed", type=int, default=0, help="the training generator's chains, seed S")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None, help="write both summaries and the per-chain successes")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.n_chains < 1 or args.workers < 1 or args.validation_seed < 0:
        parser.error(f"--n-chains and --workers must be >= 1 and --validation-seed >= 0, got {args.n_chains}, "
                     f"{args.workers}, {args.validation_seed}")
    if not args.model.is_file():
        parser.error(f"--model {args.model} is not a file")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from tempo_sb3.policies import load_model

    model = load_model(args.model)
    settings = env_settings(model)
    if not settings.get("layout_obs"):
        raise SystemExit(f"error: {args.model} does not see layout_obs; there is no layout to move")
    make = functools.partial(make_env, args.scene, settings["obs_mode"], settings["action_chunk"],
                             action_history=settings.get("action_history", 0),
                             action_reference=settings.get("action_reference", "target"), layout_obs=True,
                             validation_seed=args.validation_seed)
    shifts = stand_ins(args.scene, args.training_scenes)
    runs, summaries = {}, {}
    for name, shift in (("as shown", None), ("others as a training scene", shifts)):
        runs[name] = run_chains_parallel(make, functools.partial(make_shown_policy, model=model, shifts=shift),
                                         range(args.n_chains), workers=args.workers, progress=not args.no_progress)
        summaries[name] = summarize(runs[name])
    console = Console()
    console.print(comparison_table(summaries, title=f"{args.model} in scene {args.scene}, validation chains "
                                                     f"(seed {args.validation_seed})"))
    for name, summary in summaries.items():
        console.print(f"[bold]{name}[/bold]")
        console.print(per_task_table(summary))
    shown, moved = (np.array([r.successes for r in runs[n]], float) for n in runs)
    diff = moved - shown
    console.print(f"moved - shown: {diff.mean():+.3f} ± {diff.std(ddof=1) / np.sqrt(len(diff)):.3f} (paired, "
                  f"{int((diff > 0).sum())} chains better, {int((diff < 0).sum())} worse)")
    if args.json is not None:
        atomic_write_json(args.json, dict(model=str(args.model), scene=args.scene,
                                          training_scenes=args.training_scenes, validation_seed=args.validation_seed,
                                          summaries=summaries,
                                          successes={n: [r.successes for r in runs[n]] for n in runs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
