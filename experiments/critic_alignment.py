#!/usr/bin/env python
"""Does the action critic's gradient point toward the demonstrations? A check of what the actor update climbs.

    python experiments/critic_alignment.py --demos data/play_d --frames 512 \\
        --model runs/table5/default_s2/tempo/CalvinReplica-D-v0_1/CalvinReplica-D-v0.zip \\
                runs/table5/default_s2/flower_rl/CalvinReplica-D-v0_1/CalvinReplica-D-v0.zip

For each saved TEMPO / FlowerRL model and each of ``--frames`` recorded frames (the same frames for every model),
a = the policy's deterministic chunk and a_demo = the recorded expert chunk. The actors climb ∂Q_1/∂a (eqs. 7 /
12; for TEMPO through the action critic Q^a(z, a), for FlowerRL through Q(h, a)), so the table gives:

- cos(∂Q/∂a, a_demo − a): near 0 for a critic that knows nothing (a random direction in the 70-D chunk space has
  a cosine of about ±0.12), positive where climbing Q moves the chunk toward the expert's;
- how often the critic values the expert's chunk above the policy's own, Q_1(s, a_demo) > Q_1(s, a);
- the mean Q_1 of each.

The frames are those SFT trains on (``tempo_sb3.sft.DemoDataset``: successful segments, chunks that hold an
injected-noise step left out), each with a training paraphrase of its segment's instruction. The expert's chunk is
one good chunk, not the best, so even a perfect critic would not give a cosine of 1.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table

from tempo_sb3.scoring_frames import frame_parser, parse_frame_args, scoring_frames

BATCH = 64


def load_algorithm(path):
    """The saved TEMPO or FlowerRL model at ``path`` (the class read from the names of the zip's saved loops, so
    the file is loaded once)."""
    import zipfile
    from pathlib import Path

    from tempo_sb3 import TEMPO, FlowerRL

    if not Path(path).is_file() or Path(path).suffix != ".zip":
        raise ValueError(f"--model {path}: not a saved TEMPO / FlowerRL model (.zip)")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
        return (FlowerRL if "joint.pth" in names else TEMPO).load(path, device="cpu")
    except Exception as error:
        raise ValueError(f"--model {path}: cannot be read ({type(error).__name__}: {error})") from error


def critic_and_state(model, h: th.Tensor, z: th.Tensor) -> tuple:
    """The critic whose gradient the chunk follows, and its state input: (Q^a, z) for TEMPO, (Q, h) for FlowerRL."""
    if "action" in model.loops:
        return model.loops["action"].critic, z
    return model.loops["joint"].critic, h


def alignment(model, obs: dict, demo: np.ndarray) -> dict:
    """Per-frame cosine of ∂Q_1/∂a with (a_demo − a), and the critic's values of both chunks."""
    policy = model.policy
    policy.set_training_mode(False)
    cosines, demo_preferred, q_policy, q_demo = [], [], [], []
    n = len(demo)
    for start in range(0, n, BATCH):
        part = slice(start, start + BATCH)
        with th.no_grad():
            h = policy.backbone(policy.obs_to_tensor({k: v[part] for k, v in obs.items()})[0])
            z = policy.projection(h)
            critic, state = critic_and_state(model, h, z)
            chunk = policy.expert.act(z, deterministic=True)
        chunk = chunk.detach().requires_grad_(True)
        q = critic.q1_forward(state, chunk)
        (gradient,) = th.autograd.grad(q.sum(), chunk)
        target = th.as_tensor(demo[part], dtype=chunk.dtype).reshape(chunk.shape)
        with th.no_grad():
            toward = (target - chunk).flatten(1)
            cosines.append(th.nn.functional.cosine_similarity(gradient.flatten(1), toward, dim=1, eps=1e-12))
            qd = critic.q1_forward(state, target)
            demo_preferred.append((qd > q).float().flatten())
            q_policy.append(q.detach().flatten())
            q_demo.append(qd.flatten())
    cos = th.cat(cosines).numpy()
    return dict(cos=float(cos.mean()), cos_se=float(cos.std(ddof=1) / np.sqrt(len(cos))),
                cos_positive=float((cos > 0).mean()), demo_preferred=float(th.cat(demo_preferred).mean()),
                q_policy=float(th.cat(q_policy).mean()), q_demo=float(th.cat(q_demo).mean()))


def parse_args(argv=None) -> argparse.Namespace:
    return parse_frame_args(frame_parser(__doc__, "saved TEMPO / FlowerRL models (.zip)", 512), argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    th.set_num_threads(1)
    try:
        models = {path: load_algorithm(path) for path in args.model}
        obs, demo = scoring_frames([model.policy for model in models.values()], args.demos, args.frames, args.seed)
    except ValueError as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 2
    table = Table(title=f"action critic against {args.frames} recorded chunks of {' '.join(args.demos)}")
    for column in ("model", "algorithm", "chunks trained", "cos(∂Q/∂a, a_demo − a)", "cos > 0",
                   "Q(a_demo) > Q(a)", "mean Q(a)", "mean Q(a_demo)"):
        table.add_column(column)
    for path, model in models.items():
        row = alignment(model, obs, demo)
        table.add_row(path, type(model).__name__, str(model.num_timesteps), f"{row['cos']:+.3f} ± {row['cos_se']:.3f}",
                      f"{row['cos_positive']:.1%}", f"{row['demo_preferred']:.1%}", f"{row['q_policy']:.3f}",
                      f"{row['q_demo']:.3f}")
    Console(width=200).print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
