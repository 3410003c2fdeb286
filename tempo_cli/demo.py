#!/usr/bin/env python
"""The main job, small and end to end: a committed SFT checkpoint, a short TEMPO post-training on scene D, and
SFT against TEMPO under CALVIN's protocol (what ``make demo`` runs).

    python demo.py                                   # defaults below: a few minutes per stage on 2 cores
    python demo.py --timesteps 3000 --n-chains 200 --seed 1 --out runs/demo_long

Stages (each prints its own progress):
1. evaluate the SFT policy (``--sft``, default ``checkpoints/sft_markov_abc_bottleneck/policy.pt``) on the first
   ``--n-chains`` evaluation chains of scene D;
2. post-train it with TEMPO (``zoo_configs/tempo.yml``'s entry for CalvinReplica-D-v0, with the short-run settings
   of ``DEMO_SETTINGS``) for ``--timesteps`` chunks and save ``OUT/tempo.zip`` (TensorBoard in ``OUT/tb``);
3. evaluate the post-trained policy on the same chains and print both rows in one table (``OUT/demo.json``).
A rerun with the same ``--out`` reuses a finished ``tempo.zip`` instead of training again (``--retrain`` to redo).
The numbers of so short a run say that the pipeline works, not how well TEMPO works: see the README for those.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import sys
from pathlib import Path

import gymnasium as gym
import torch as th
from rich.console import Console

import envs  # noqa: F401  (registers the env ids)
from envs.checks import positive_int, require
from tempo_sb3 import TEMPO
from envs.evaluation import comparison_table, run_chains_parallel, summarize
from envs.files import atomic_write_json
from tempo_cli import CHECKPOINTS, ZOO_CONFIGS
from tempo_cli.evaluate import make_env, make_policy
from tempo_cli.train import ZOO_KEYS, check_config

ENV_ID = "CalvinReplica-D-v0"
DEFAULT_SFT = CHECKPOINTS / "sft_markov_abc_bottleneck" / "policy.pt"
# A short run must let the actors move within it: fewer collection steps before learning and a shorter critic
# warm-up than the full recipe's, and a smaller batch (each update runs the flow expert's Euler steps). Measured
# from the first base (docs/results.md, "make demo timings"): with bc_q_floor 1e-6 the 1000-chunk run fell from
# Avg. Len. 0.24 to 0.02 (warm-up 300 or 600); with the default floor 1.0 it ends at 0.23.
DEMO_SETTINGS = dict(learning_starts=200, actor_warmup_steps=600, batch_size=64)


def run_settings(args) -> dict:
    """What a post-trained tempo.zip was made from: reused only by a rerun with the same (the files by content)."""
    def digest(path) -> str:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()

    return {"sft_sha256": digest(args.sft), "conf_sha256": digest(args.conf_file), "timesteps": args.timesteps,
            "seed": args.seed, "demo_settings": DEMO_SETTINGS}


def post_train(sft: Path, out: Path, timesteps: int, seed: int, conf_file: Path) -> Path:
    config = check_config(conf_file, ENV_ID, "tempo")
    kwargs = {k: v for k, v in config.items() if k not in ZOO_KEYS}  # TEMPO's own constructor arguments
    kwargs.update(DEMO_SETTINGS, pretrained=str(sft))
    th.set_num_threads(1)  # MLP-sized updates at batch 64: one thread is fastest (docs/design.md §4)
    env = gym.make(ENV_ID, **config.get("env_kwargs", {}))
    model = TEMPO(config["policy"], env, seed=seed, tensorboard_log=str(out / "tb"), **kwargs)
    model.learn(timesteps, progress_bar=True)
    path = out / "tempo.zip"
    model.save(path)
    env.close()
    return path


def evaluate_model(path: Path, n_chains: int, workers: int, seed: int) -> dict:
    from envs.evaluation import env_settings
    from tempo_sb3.policies import load_model

    policy = load_model(path)
    settings = env_settings(policy)
    env_factory = functools.partial(make_env, "D", settings.pop("obs_mode"), settings.pop("action_chunk"),
                                    settings.pop("resolutions", None), "eval", **settings)
    policy_factory = functools.partial(make_policy, "model", seed, model=policy)  # pickles to workers (~1 MB)
    return summarize(run_chains_parallel(env_factory, policy_factory, range(n_chains), workers=workers))


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sft", type=Path, default=DEFAULT_SFT, help="the SFT policy.pt to start from")
    parser.add_argument("--timesteps", type=int, default=1000, help="TEMPO post-training chunks")
    parser.add_argument("--n-chains", type=int, default=100, help="evaluation chains of scene D, from the first")
    parser.add_argument("--workers", type=int, default=2, help="evaluation processes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--conf-file", type=Path, default=ZOO_CONFIGS / "tempo.yml")
    parser.add_argument("--out", type=Path, default=Path("runs") / "demo")
    parser.add_argument("--retrain", action="store_true", help="post-train again even if OUT/tempo.zip exists")
    args = parser.parse_args(argv)
    if not args.sft.is_file():
        parser.error(f"--sft {args.sft}: no such file")
    if args.timesteps <= DEMO_SETTINGS["learning_starts"]:
        parser.error(f"--timesteps {args.timesteps}: must exceed learning_starts={DEMO_SETTINGS['learning_starts']}")
    if not 1 <= args.n_chains <= 1000:
        parser.error(f"--n-chains must be in [1, 1000], got {args.n_chains}")
    require(parser, positive_int, args, "--workers")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    console = Console()
    args.out.mkdir(parents=True, exist_ok=True)
    console.rule(f"1/3  SFT policy {args.sft}")
    summaries = {"SFT": evaluate_model(args.sft, args.n_chains, args.workers, args.seed)}
    tempo_path = args.out / "tempo.zip"
    console.rule(f"2/3  TEMPO post-training, {args.timesteps} chunks on {ENV_ID}")
    settings_path, settings = args.out / "tempo_settings.json", run_settings(args)
    made_from = json.loads(settings_path.read_text()) if settings_path.is_file() else None
    if tempo_path.is_file() and not args.retrain and made_from == settings:
        console.print(f"reusing {tempo_path}, made with these settings (--retrain to train again)")
    else:
        if tempo_path.is_file() and not args.retrain:
            console.print(f"{tempo_path} was made with other --sft/--timesteps/--seed/--conf-file: training again")
        tempo_path = post_train(args.sft, args.out, args.timesteps, args.seed, args.conf_file)
        atomic_write_json(settings_path, settings)
    console.rule("3/3  TEMPO policy")
    summaries[f"TEMPO ({args.timesteps} chunks)"] = evaluate_model(tempo_path, args.n_chains, args.workers, args.seed)
    console.print(comparison_table(summaries, title=f"Scene D, first {args.n_chains} evaluation chains"))
    atomic_write_json(args.out / "demo.json", {"args": {k: str(v) for k, v in vars(args).items()},
                                               "results": summaries})
    console.print(f"wrote {args.out / 'demo.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
