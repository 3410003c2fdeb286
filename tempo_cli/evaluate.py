#!/usr/bin/env python
"""Evaluate a policy on the CALVIN replica under CALVIN's long-horizon protocol (SR1-SR5, Avg. Len.).

    python evaluate.py --policy random --scene D --n-chains 100 --json results.json
    python evaluate.py --policy expert --scene D --n-chains 1000 --workers 2 --json expert.json

    python evaluate.py --model checkpoints/sft_markov_abc_bottleneck/policy.pt --scene D --n-chains 1000 --workers 2
    python evaluate.py --model runs/sft/candidate/policy.pt --validation-seed 0 --n-chains 200 --workers 2

    python evaluate.py --env BlockSlide-v0 --model runs/sft_state_blockslide/policy.pt --trials 100

The real-robot replicas (``--env BlockSlide-v0`` / ``CarRetrieval-v0``) are single-task: ``--trials N`` episodes
reset with seeds ``--first-seed``, ``--first-seed`` + 1, ..., scored as the success rate (envs/trials.py).

Policies: a saved VLAPolicy (``--model PATH``: its observation space picks the env's cameras and resolutions, its
action space the chunk size; deterministic flow unless ``--stochastic``), ``random`` (uniform actions, seeded per
chain; chunk env with 10-step chunks and cameras by default) and ``expert`` (the privileged scripted expert
``envs.experts.ScriptedExpert`` on the 7-D env with state observations; a subtask it has no skill for is scored as
a failed subtask and listed after the table). ``--workers N`` splits the chains over N processes, each with its own
env; the table is the same for any N. A worker that dies has its unfinished chains run again in new processes (twice
at most). With ``--json OUT`` the finished chains are journalled in ``OUT.partial`` (envs/chain_journal.py): after a
kill, the same command runs only the rest and writes the table an uninterrupted run gives.

``--validation-seed S`` runs the same protocol on 1000 chains of the training generator instead (none of them
CALVIN's): choose between checkpoints and recipes on those, and report CALVIN's chains once.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import sys
from pathlib import Path

import gymnasium as gym
from rich.console import Console

import envs
from envs.checks import positive_int, require
from envs.chain_journal import ChainJournal
from envs.evaluation import RandomPolicy, SubtaskUnsupported, print_summary, run_chains_parallel, summarize
from envs.experts.motion import REFERENCES
from envs.files import atomic_write_json

POLICIES = ("random", "expert", "model")
# the expert reads privileged state, never the cameras
DEFAULT_OBS_MODE = {"random": "rgb", "expert": "state", "model": "state"}
DEFAULT_ACTION_CHUNK = {"random": 10, "expert": 1, "model": 10}  # the expert acts every control step


EXPERTS = ("scripted", "markov")


class ExpertPolicy:
    """``ScriptedExpert`` (or, ``kind="markov"``, ``MarkovExpert``) under the protocol: a subtask without a skill
    raises ``SubtaskUnsupported``."""

    def __init__(self, env, reference: str | None = None, kind: str = "scripted"):
        from envs.experts import SKILLS, ScriptedExpert
        from envs.experts.markov import SKILLS as MARKOV_SKILLS
        from envs.experts.markov import MarkovExpert
        from envs.experts.policy import RECORDING_REFERENCE

        self.env = env.unwrapped
        if kind == "markov":
            self.skills, self.expert = MARKOV_SKILLS, MarkovExpert(env)
        else:
            self.skills, self.expert = SKILLS, ScriptedExpert(env, reference=reference or RECORDING_REFERENCE)

    def reset(self) -> None:
        try:
            self.expert.reset()
        except ValueError as error:  # ScriptedExpert.reset's signal for a task without a skill
            if self.env.task in self.skills:
                raise
            raise SubtaskUnsupported(f"no expert skill for {self.env.task!r}") from error

    def __call__(self, obs):
        return self.expert(obs)


def make_env(scene: str, obs_mode: str, action_chunk: int | None, resolutions: dict | None = None,
             instructions: str = "eval", action_history: int = 0, action_reference: str = "target",
             layout_obs: bool = False, validation_seed: int | None = None) -> gym.Env:
    return gym.make(f"CalvinReplica-{scene}-v0", obs_mode=obs_mode, action_chunk=action_chunk, chains="eval",
                    instructions=instructions, action_history=action_history, action_reference=action_reference,
                    layout_obs=layout_obs, validation_seed=validation_seed, **(resolutions or {}))


def make_policy(name: str, seed: int, env: gym.Env, model=None, deterministic: bool = True,
                expert_reference: str | None = None, expert: str = "scripted"):
    """``model``: a saved VLAPolicy's path, or the policy itself (``tempo_sb3.policies.load_model``)."""
    if name == "model":
        from envs.evaluation import ChunkPolicy
        from tempo_sb3.policies import load_model

        label = str(model) if isinstance(model, (str, Path)) else "the policy"
        return ChunkPolicy(load_model(model), env, seed=seed, deterministic=deterministic, name=label)
    if name == "expert":
        return ExpertPolicy(env, expert_reference, expert)
    return RandomPolicy(env.action_space, seed=seed, per_chain=True)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", choices=POLICIES, default=None,
                        help="which policy to run (default: model when --model is given, else random)")
    parser.add_argument("--model", type=Path, default=None, help="a saved VLAPolicy (policy.pt from train.py)")
    parser.add_argument("--stochastic", action="store_true", help="model: sample the flow's initial noise")
    parser.add_argument("--expert-reference", choices=REFERENCES, default=None,
                        help="expert: compute actions from the TCP in robot_obs (the default) or from the commanded "
                             "target pose (CALVIN's use_target_pose, hidden from robot_obs)")
    parser.add_argument("--expert", choices=EXPERTS, default="scripted",
                        help="expert: the scripted expert, or the Markov expert (each action a function of the "
                             "observation; a subtask it has no skill for fails and is listed)")
    parser.add_argument("--action-reference", choices=("target", "tcp", "clamped"), default=None,
                        help="the env's option: what a relative action is added to, the commanded target (CALVIN's "
                             "default), the measured TCP, or the target clamped to a step around it (envs/robot.py); "
                             "a model brings the one it was trained under")
    parser.add_argument("--scene", choices=envs.SCENE_NAMES, default="D", help="CALVIN scene (evaluation uses D)")
    parser.add_argument("--env", choices=envs.REALWORLD_ENV_IDS, default=None,
                        help="a real-robot replica instead of CALVIN: success over --trials episodes")
    parser.add_argument("--trials", type=int, default=100, help="--env: episodes, seeds --first-seed, ...")
    parser.add_argument("--first-seed", type=int, default=0, help="--env: the first trial's reset seed")
    parser.add_argument("--n-chains", type=int, default=1000, help="evaluation chains, from the first (max 1000)")
    parser.add_argument("--validation-seed", type=int, default=None,
                        help="validation chains instead of CALVIN's: 1000 chains of the training generator under this "
                             "seed, none of them CALVIN's (choose checkpoints and recipes on these; report CALVIN's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the policy's randomness (reseeded per chain)")
    parser.add_argument("--instructions", choices=("eval", "train"), default="eval",
                        help="eval: CALVIN's held-out instructions (its protocol); train: each subtask's first training "
                             "paraphrase, a diagnostic of what unseen wording costs")
    parser.add_argument("--obs-mode", choices=("rgb", "state"), default=None,
                        help="observations (state: no cameras); default rgb for random, state for expert")
    parser.add_argument("--action-chunk", type=int, default=None,
                        help="control steps per policy action (1: 7-D env); default 10 for random, 1 for expert")
    parser.add_argument("--workers", type=int, default=1, help="processes to split the chains over")
    parser.add_argument("--json", type=Path, default=None,
                        help="write avg_len, sr, per_task and each chain's score here; finished chains are kept in "
                             "JSON.partial meanwhile, and a rerun after a kill runs only the rest")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.policy is None:
        args.policy = "model" if args.model is not None else "random"
    if (args.policy == "model") != (args.model is not None):
        parser.error("--model PATH and --policy model go together")
    args.loaded_model = None
    if args.model is not None:
        from envs.evaluation import env_settings
        from tempo_sb3.policies import load_model

        try:
            args.loaded_model = load_model(args.model)  # loaded once: read here, run by an in-process evaluation
        except ValueError as error:
            parser.error(str(error))
        settings = env_settings(args.loaded_model)
        for name, value in settings.items():
            given = getattr(args, name, None)
            if given is not None and given != value:
                parser.error(f"--{name.replace('_', '-')} {given}: the model was built for {value}")
        args.__dict__.update(settings)
    if args.action_reference is None:
        args.action_reference = "target"
    if not 1 <= args.n_chains <= 1000:
        parser.error(f"--n-chains must be in [1, 1000], got {args.n_chains}")
    require(parser, positive_int, args, "--trials", "--workers")
    if args.validation_seed is not None and args.validation_seed < 0:
        parser.error(f"--validation-seed must be a non-negative int, got {args.validation_seed}")
    if args.env is not None and args.validation_seed is not None:
        parser.error("--validation-seed is for CALVIN's chains; the real-robot replicas use --first-seed")
    if args.env is not None and args.instructions != "eval":
        parser.error("--instructions is for CALVIN's chains; the real-robot replicas have one instruction each")
    if args.env is not None and args.policy == "expert":
        parser.error("the real-robot experts have their own command: python -m envs.experts.realworld")
    if args.expert != "scripted" and args.policy != "expert":
        parser.error(f"--expert {args.expert} is for --policy expert")
    if args.expert_reference is not None and args.expert == "markov":
        parser.error("--expert-reference is the scripted expert's; the Markov expert computes from the observation")
    if args.expert_reference is not None and args.policy != "expert":
        parser.error(f"--expert-reference {args.expert_reference} is for --policy expert")
    if args.policy == "expert" and args.expert == "scripted" and args.expert_reference is None:
        from envs.experts.policy import RECORDING_REFERENCE

        args.expert_reference = RECORDING_REFERENCE
    if args.obs_mode is None:
        args.obs_mode = DEFAULT_OBS_MODE[args.policy]
    if args.action_chunk is None:
        args.action_chunk = DEFAULT_ACTION_CHUNK[args.policy]
    require(parser, positive_int, args, "--action-chunk")
    if args.policy == "expert" and args.action_chunk != 1:
        parser.error(f"--action-chunk {args.action_chunk}: the expert acts on the 7-D env, use 1")
    if args.json is not None and not args.json.parent.exists():
        parser.error(f"--json: folder {args.json.parent} does not exist")
    return args


def evaluate_trials(args, chunk: int | None) -> int:
    """The real-robot replicas: one env, ``--trials`` seeded episodes, a success table."""
    from envs.trials import run_trials, summarize_trials, trials_table

    env = gym.make(args.env, obs_mode=args.obs_mode, action_chunk=chunk, **(getattr(args, "resolutions", None) or {}))
    try:
        policy = make_policy(args.policy, args.seed, env, model=args.loaded_model, deterministic=not args.stochastic)
        seeds = range(args.first_seed, args.first_seed + args.trials)
        summary = summarize_trials(run_trials(env, policy, seeds, progress=not args.no_progress))
    except ValueError as error:  # e.g. a model built for another env's observations
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 2
    finally:
        env.close()
    label = args.policy if args.model is None else str(args.model)
    summary.update(policy=label, env=args.env, seed=args.seed, first_seed=args.first_seed, obs_mode=args.obs_mode,
                   action_chunk=args.action_chunk)
    console = Console()
    console.width = max(console.width, 120)  # the policy's path stays whole (a pipe reports 80 columns)
    console.print(trials_table({label: summary}, f"{args.env}, trials with seeds {seeds.start}..{seeds.stop - 1}"))
    if args.json is not None:
        atomic_write_json(args.json, summary)
        console.print(f"wrote {args.json}")
    return 0


def _run(args, chunk: int | None, journal=None) -> list:
    """CALVIN's chains (or the validation chains) over ``--workers`` processes; with a ``journal``, the chains it
    holds are taken from it and each new one is added to it as it finishes."""
    finished = journal.finished if journal is not None else {}
    todo = [k for k in range(args.n_chains) if k not in finished]
    new = run_chains_parallel(
        functools.partial(make_env, args.scene, args.obs_mode, chunk, getattr(args, "resolutions", None),
                          args.instructions, getattr(args, "action_history", 0), args.action_reference,
                          getattr(args, "layout_obs", False), args.validation_seed),
        # the policy parse_args loaded; worker processes get it pickled (a few MB), never reading the file again
        functools.partial(make_policy, args.policy, args.seed, deterministic=not args.stochastic,
                          model=args.loaded_model, expert_reference=args.expert_reference, expert=args.expert),
        todo, workers=args.workers, progress=not args.no_progress,
        on_result=journal.add if journal is not None else None,
    ) if todo else []
    by_chain = {**finished, **{r.chain_id: r for r in new}}
    return [by_chain[k] for k in range(args.n_chains)]


def journal_settings(args) -> dict:
    """What makes two evaluations the same (for continuing one from its journal): the model file's content and
    every setting that changes a chain's result."""
    model = hashlib.sha256(args.model.read_bytes()).hexdigest() if args.model is not None else None
    return dict(policy=args.policy, model_sha256=model, scene=args.scene, seed=args.seed, obs_mode=args.obs_mode,
                action_chunk=args.action_chunk, instructions=args.instructions, stochastic=args.stochastic,
                action_reference=args.action_reference, validation_seed=args.validation_seed,
                expert=args.expert, expert_reference=args.expert_reference)


def main(argv=None) -> int:
    args = parse_args(argv)
    chunk = None if args.action_chunk == 1 else args.action_chunk
    if args.env is not None:
        return evaluate_trials(args, chunk)
    journal = None
    if args.json is not None:  # finished chains are kept beside --json; a rerun runs only the rest
        try:
            journal = ChainJournal(args.json.with_name(args.json.name + ".partial"), journal_settings(args))
        except ValueError as error:
            Console(stderr=True).print(f"[red]error:[/red] {error}")
            return 2
        if journal.finished:
            Console(stderr=True).print(f"continuing from {journal.path}: {len(journal.finished)} chains finished")
    try:
        results = _run(args, chunk, journal)
    except RuntimeError as error:  # a worker process kept dying: one line; the finished chains stay journalled
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 1
    summary = summarize(results)
    summary.update(policy=args.policy if args.model is None else str(args.model), scene=args.scene, seed=args.seed,
                   obs_mode=args.obs_mode, action_chunk=args.action_chunk, instructions=args.instructions,
                   action_reference=args.action_reference,
                   chains="calvin" if args.validation_seed is None else "validation",
                   **({"validation_seed": args.validation_seed} if args.validation_seed is not None else {}),
                   **({"expert": args.expert} if args.policy == "expert" else {}),
                   **({"expert_reference": args.expert_reference} if args.expert_reference else {}))
    console = Console()
    print_summary(summary, console)
    if args.instructions == "train":
        console.print("[yellow]instructions: training paraphrases, not CALVIN's held-out ones (a diagnostic, not the "
                      "protocol)")
    if args.validation_seed is not None:
        console.print(f"[yellow]chains: validation chains of the training generator (seed {args.validation_seed}), "
                      "not CALVIN's 1000")
    if args.json is not None:
        atomic_write_json(args.json, summary)
        journal.remove()
        console.print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
