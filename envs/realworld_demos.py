"""Demonstrations for the real-world replicas (envs/realworld.py), in the recorder's shard format (envs/demos/).

    python -m envs.realworld_demos --env BlockSlide-v0 --demos 60 --out data/blockslide --seed 0
    python -m envs.realworld_demos --env CarRetrieval-v0 --demos 60 --out data/carretrieval --seed 0

The paper collects 60 human demonstrations per real-world task; these are the scripted expert's
(``envs.experts.realworld.RealWorldExpert``, privileged state), one episode each from a random start opening, so
the set mixes episodes that open the drawer first with episodes that go straight for the object, in the
proportion the start distribution gives.

Noise injection is the recorder's (``envs.demos.perturbation.Perturbation``): with probability ``--noise`` per
demonstration, at a random step in [0, 60) the expert is perturbed for 5-15 steps, by Gaussian noise (std 0.5) on
its 6 arm dimensions or by a random push (the expert paused); the gripper command is never perturbed. The expert
re-reads the state every step, so it corrects. A failed attempt is discarded and the demonstration retried from
another start: attempt a of demonstration j resets the env with a seed drawn from (seed, j, a), and the noise from
the same key, so a resumed recording equals an uninterrupted one.

Storage is the recorder's, through its writer (``envs.demos.format``: ``Episode``, ``Segment``, ``write_shard``, the
manifest): one shard per demonstration (``shard_000007.npz``) holding one successful segment, and ``manifest.json``;
rerunning the same command resumes, a larger ``--demos`` extends, another config is refused. The learner reads them
with its reader of the format (its ``recordings.iter_segments(out, success=True)``). Per shard: ``scene`` = the env
id, ``seg_task`` = the task (``block_slide`` / ``car_retrieval``), ``seg_instruction`` = its instruction,
``robot_obs`` (T, 14) and ``scene_obs`` (T, 7) in the env's layouts, ``rel_actions`` (T, 7), ``perturbed``,
``rgb_static`` / ``rgb_gripper``; ``start_stream`` = the reset seed, ``start_index`` = the attempt; ``end_reason``
says whether the expert opened the drawer first.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym

from envs.checks import non_negative_int, positive_int
from envs.demos import (Episode, Perturbation, Segment, check_out_dir, drive_expert, keyed_rng, record_episodes,
                        stream_seed)
from envs.sim import check_resolution

FORMAT = 1
MAX_ATTEMPTS = 20  # start states tried per demonstration before giving up
KEY = 7  # first element of every random key here, apart from the recorder's streams (0: play, 1: per-task)


def _env_ids() -> tuple[str, ...]:
    from envs import REALWORLD_ENV_IDS

    return REALWORLD_ENV_IDS


def validate(env_id, demos, seed, static_resolution, gripper_resolution, noise) -> None:
    """ValueError naming the first bad argument."""
    if env_id not in _env_ids():
        raise ValueError(f"env={env_id!r}: expected one of {list(_env_ids())}")
    positive_int("demos", demos)
    non_negative_int("seed", seed)
    check_resolution("static_resolution", static_resolution)
    check_resolution("gripper_resolution", gripper_resolution)
    if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0.0 <= noise <= 1.0:
        raise ValueError(f"noise={noise!r}: expected a probability in [0, 1]")


def record_demo(env, expert, env_id: str, index: int, seed: int, noise: float,
                resolutions: tuple[int, int]) -> Episode:
    """Demonstration ``index``: the first successful attempt of the (perturbed) expert. ``env`` is unwrapped."""
    for attempt in range(MAX_ATTEMPTS):
        rng, reset_seed = keyed_rng(KEY, seed, index, attempt), stream_seed(KEY, seed, index, attempt)
        obs, info = env.reset(seed=reset_seed)
        expert.reset()
        episode = Episode(env_id, index, (reset_seed, attempt),
                          {"drawer_opening": round(info["start_opening"], 6), "opens_drawer": expert.opens_drawer},
                          *resolutions)
        success, perturbed_any = drive_expert(env, expert, obs, Perturbation(rng, noise), rng, episode)
        if success:
            episode.segments.append(Segment(0, len(episode), env.task, env.instruction, True, perturbed_any, []))
            episode.end_reason = "drawer opened first" if expert.opens_drawer else "drawer already open enough"
            return episode
    raise RuntimeError(f"no successful demonstration {index} of {env_id} in {MAX_ATTEMPTS} attempts (seed {seed})")


def record(out, env_id: str, demos: int, seed: int = 0, static_resolution: int = 64, gripper_resolution: int = 64,
           noise: float = 0.3, progress: bool = True) -> dict:
    """Record (or resume, or extend) demonstrations 0 .. ``demos`` - 1 of ``env_id`` in ``out``; returns the manifest.

    The config (what decides a shard's content) leaves ``demos`` out: demonstration i depends on (seed, i) alone."""
    from envs.experts.realworld import RealWorldExpert

    validate(env_id, demos, seed, static_resolution, gripper_resolution, noise)
    out = check_out_dir(out)
    config = dict(format=FORMAT, mode="realworld", env=env_id, seed=int(seed), static_resolution=int(static_resolution),
                  gripper_resolution=int(gripper_resolution), noise=float(noise))
    resolutions = (int(static_resolution), int(gripper_resolution))
    env = gym.make(env_id, obs_mode="rgb", static_resolution=resolutions[0],
                   gripper_resolution=resolutions[1]).unwrapped
    expert = RealWorldExpert(env)
    try:
        return record_episodes(out, config, demos,
                               lambda i: (env_id, record_demo(env, expert, env_id, i, seed, noise, resolutions)),
                               progress)
    finally:
        env.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs.realworld_demos", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, help=f"one of {list(_env_ids())}")
    parser.add_argument("--demos", type=int, default=60, help="demonstrations to record (60 in the paper)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created; rerun to resume)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--static-resolution", type=int, default=64)
    parser.add_argument("--gripper-resolution", type=int, default=64)
    parser.add_argument("--noise", type=float, default=0.3, help="probability that a demonstration is perturbed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        validate(args.env, args.demos, args.seed, args.static_resolution, args.gripper_resolution, args.noise)
        check_out_dir(args.out)
    except ValueError as error:
        parser.error(str(error))
    started, started_cpu = time.perf_counter(), time.process_time()
    try:
        manifest = record(args.out, args.env, args.demos, args.seed, args.static_resolution, args.gripper_resolution,
                          args.noise, progress=not args.no_progress)
    except (ValueError, RuntimeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    seconds, cpu = time.perf_counter() - started, time.process_time() - started_cpu
    totals = manifest["totals"]
    opened = sum(e["start"]["state"]["opens_drawer"] for e in manifest["shards"])
    print(f"{args.out}: {totals['shards']} demonstrations ({opened} open the drawer first), {totals['frames']} "
          f"frames, {totals['bytes'] / 2**20:.1f} MiB; this run {seconds:.1f} s ({cpu:.1f} s of CPU)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
