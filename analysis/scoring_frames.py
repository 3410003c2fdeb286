"""Recorded frames to score saved policies on without simulating: the shared part of the open-loop checks in
``experiments/`` (``chunk_fit.py``, ``critic_alignment.py``). Their command line (``--model``, ``--demos``,
``--frames``, ``--seed``) and the frames themselves: the same frames for every model of one run."""

from __future__ import annotations

import argparse
from typing import Sequence

import numpy as np

from envs.checks import non_negative_int, positive_int, require
from envs.chunk import action_history_length


def frame_parser(description: str, model_help: str, default_frames: int) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", nargs="+", required=True, help=model_help)
    parser.add_argument("--demos", nargs="+", required=True, help="recording folders (envs.demos output)")
    parser.add_argument("--frames", type=int, default=default_frames, help="how many frames to score")
    parser.add_argument("--seed", type=int, default=0, help="which frames")
    return parser


def parse_frame_args(parser: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    args = parser.parse_args(argv)
    require(parser, positive_int, args, "--frames")
    require(parser, non_negative_int, args, "--seed")
    return args


def scoring_frames(policies: Sequence, directories: Sequence[str], n: int, seed: int) -> tuple[dict, np.ndarray]:
    """``n`` usable frames of the recordings (drawn with ``seed``) and their recorded chunks, for VLAPolicies that
    share one observation mode, chunk size and action history (the frames are loaded once for all of them)."""
    from tempo_sb3.sft import DemoDataset

    kinds = {(policy.obs_mode, int(policy.action_space.shape[0]), action_history_length(policy.observation_space))
             for policy in policies}
    if len(kinds) > 1:
        raise ValueError(f"the models mix (observation mode, chunk, action history) {sorted(kinds)}; score one kind "
                         "at a time (the same --frames and --seed draw the same frames)")
    obs_mode, chunk, history = kinds.pop()
    dataset = DemoDataset(directories, obs_mode, chunk=chunk, action_history=history)
    if n > len(dataset):
        raise ValueError(f"--frames {n}: the recordings hold {len(dataset)} usable frames")
    rng = np.random.default_rng(seed)
    return dataset.batch(rng.choice(len(dataset), n, replace=False), rng)
