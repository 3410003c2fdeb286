"""The recorder's command line: ``python -m envs.demos ...``, and ``python record.py ...``, which passes ``main`` a
policy loader so that ``--perturb-policy`` can be used."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable

PROG = "python -m envs.demos"


def _description() -> str:
    """The package's docstring and those of its parts: the whole of what a recording is, for ``--help``."""
    import envs.demos
    from envs.demos import format as shard_format
    from envs.demos import perturbation, recorder

    return "\n".join(module.__doc__ for module in (envs.demos, recorder, perturbation, shard_format))


def parse_args(argv=None, load_policy: Callable | None = None, prog: str = PROG) -> argparse.Namespace:
    """The parsed command line; ``load_policy`` (path -> policy) is what makes ``--perturb-policy`` usable."""
    from envs.demos.format import check_out_dir
    from envs.demos.recorder import validate
    from envs.experts.motion import REFERENCES
    from envs.experts.policy import RECORDING_REFERENCE

    parser = argparse.ArgumentParser(prog=prog, description=_description(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", nargs="+", default=["D"], metavar="SCENE", help="scenes among A B C D")
    parser.add_argument("--episodes", type=int, default=None, help="play episodes to record (play mode)")
    parser.add_argument("--task", nargs="+", default=None, metavar="TASK",
                        help="per-task mode: --demos demonstrations of each TASK ('all': each task with a skill)")
    parser.add_argument("--demos", type=int, default=None, help="per-task mode: demonstrations per task")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created; rerun to resume)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--static-resolution", type=int, default=64, help="static camera size (CALVIN: 200)")
    parser.add_argument("--gripper-resolution", type=int, default=64, help="gripper camera size (CALVIN: 84)")
    parser.add_argument("--subtasks-per-episode", type=int, default=8, help="play mode: subtasks chained per episode")
    parser.add_argument("--noise", type=float, default=0.3, help="probability that a segment is perturbed")
    parser.add_argument("--expert-reference", choices=REFERENCES, default=RECORDING_REFERENCE,
                        help="what the expert computes its actions from: the TCP in robot_obs (default) or the "
                             "commanded target pose (CALVIN's use_target_pose, hidden from robot_obs; what the "
                             "recorder used before the TCP became its default)")
    parser.add_argument("--expert", choices=("scripted", "markov"), default="scripted",
                        help="the scripted expert (every task) or the Markov expert (each action a function of the "
                             "observation; the tasks it has skills for; it also labels every frame)")
    parser.add_argument("--action-reference", choices=("target", "tcp", "clamped"), default="target",
                        help="the env's option: what a relative action is added to (envs/robot.py)")
    parser.add_argument("--layout-obs", action="store_true",
                        help="the env's option: record where the table's parts stand (layout_obs) too")
    parser.add_argument("--dagger", action="store_true",
                        help="with --expert markov and --perturb-policy: true DAgger, the policy drives its segments "
                             "whole and the expert labels every frame it visits")
    parser.add_argument("--perturb-policy", type=Path, default=None,
                        help="a saved VLAPolicy (policy.pt) that drives the first 10-60 steps of some segments; the "
                             "expert then takes over from where it left the scene (its steps are flagged perturbed)"
                             + ("" if load_policy is not None else
                                " (python record.py only: python -m envs.demos has no policy loader)"))
    parser.add_argument("--perturb-probability", type=float, default=0.5,
                        help="with --perturb-policy: the share of segments it drives")
    parser.add_argument("--perturb-no-prelude", action="store_true",
                        help="with --perturb-policy: the expert takes over mid-skill, without first opening the hand "
                             "and rising to a safe height")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.task is None and args.episodes is None:
        parser.error("give --episodes (play data) or --task with --demos (per-task demonstrations)")
    if args.task is not None and args.demos is None:
        parser.error("--task needs --demos (demonstrations per task)")
    if args.perturb_policy is None and (args.perturb_no_prelude or args.perturb_probability != 0.5):
        parser.error("--perturb-probability and --perturb-no-prelude go with --perturb-policy")
    if args.dagger and (args.expert != "markov" or args.perturb_policy is None):
        parser.error("--dagger needs --expert markov and --perturb-policy (the policy that drives)")
    if args.perturb_policy is not None and load_policy is None:
        parser.error(f"--perturb-policy needs a policy loader, which {prog} does not have: run `python record.py` "
                     f"with the same arguments instead")
    try:
        from envs.experts import SKILLS
        from envs.experts.markov import SKILLS as MARKOV_SKILLS

        validate(args.scenes, args.episodes, args.seed, args.static_resolution, args.gripper_resolution,
                 args.subtasks_per_episode, args.noise, args.task, args.demos,
                 frozenset(MARKOV_SKILLS if args.expert == "markov" else SKILLS))
        check_out_dir(args.out)
    except ValueError as error:
        parser.error(str(error))
    return args


def main(argv=None, load_policy: Callable | None = None, prog: str = PROG) -> int:
    """Record as the command line says; 0 on success, 1 with one line on stderr on a recording error (a folder
    holding another config, a task never succeeding). ``load_policy``: see ``parse_args``."""
    from envs.demos.recorder import record

    args = parse_args(argv, load_policy, prog)
    try:
        manifest = record(args.out, args.scenes, args.episodes, args.seed, args.static_resolution,
                          args.gripper_resolution, args.subtasks_per_episode, args.noise, args.task, args.demos,
                          progress=not args.no_progress, expert_reference=args.expert_reference,
                          perturb_policy=args.perturb_policy, perturb_probability=args.perturb_probability,
                          perturb_prelude=not args.perturb_no_prelude, load_policy=load_policy, expert=args.expert,
                          action_reference=args.action_reference, layout_obs=args.layout_obs, dagger=args.dagger)
    except (ValueError, RuntimeError) as error:  # e.g. a folder holding another config; a task never succeeding
        print(f"error: {error}", file=sys.stderr)
        return 1
    totals = manifest["totals"]
    print(f"{args.out}: {totals['shards']} shards, {totals['frames']} frames, {totals['segments']} segments "
          f"({totals['successful_segments']} successful), {totals['bytes'] / 2**20:.1f} MiB")
    return 0
