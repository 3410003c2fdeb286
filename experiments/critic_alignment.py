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

For TEMPO the semantic critic gets the same check in z: z_demo is the latent under which the model's pretrained
expert emits the expert's chunk (``--inversion-steps`` Adam steps from z = π^s(h), ``demo_replay.invert_expert``),
and the table adds cos(∂Q^s_1/∂z, z_demo − z) and how often Q^s_1(h, z_demo) > Q^s_1(h, z). FlowerRL has no
semantic critic.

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

from envs.checks import non_negative_int, require
from analysis.scoring_frames import frame_parser, parse_frame_args, scoring_frames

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


def compare(critic, state: th.Tensor, own: th.Tensor, demo: th.Tensor) -> dict:
    """Per row: the cosine of ∂Q_1(state, ·)/∂own with (demo − own), whether Q_1 prefers demo, both values."""
    own = own.detach().requires_grad_(True)
    q = critic.q1_forward(state, own)
    (gradient,) = th.autograd.grad(q.sum(), own)
    with th.no_grad():
        cos = th.nn.functional.cosine_similarity(gradient.flatten(1), (demo - own).flatten(1), dim=1, eps=1e-12)
        q_demo = critic.q1_forward(state, demo).flatten()
    return dict(cos=cos, demo_preferred=(q_demo > q.detach().flatten()).float(), q_policy=q.detach().flatten(),
                q_demo=q_demo)


def summary(rows: list[dict]) -> dict:
    """Means over the frames (and the cosine's standard error)."""
    columns = {key: th.cat([row[key] for row in rows]).numpy() for key in rows[0]}
    cos = columns["cos"]
    return dict(cos=float(cos.mean()), cos_se=float(cos.std(ddof=1) / np.sqrt(len(cos))),
                cos_positive=float((cos > 0).mean()), demo_preferred=float(columns["demo_preferred"].mean()),
                q_policy=float(columns["q_policy"].mean()), q_demo=float(columns["q_demo"].mean()))


def alignment(model, obs: dict, demo: np.ndarray, inversion_steps: int = 0) -> dict:
    """The action critic against the expert's chunks (cos, cos_se, cos_positive, demo_preferred, q_policy,
    q_demo); for TEMPO with ``inversion_steps`` > 0 also, under ``semantic``, the semantic critic against the
    inverted latents (the same keys)."""
    from tempo_sb3.demo_replay import invert_expert

    policy = model.policy
    policy.set_training_mode(False)
    action_rows, semantic_rows = [], []
    for start in range(0, len(demo), BATCH):
        part = slice(start, start + BATCH)
        with th.no_grad():
            h = policy.backbone(policy.obs_to_tensor({k: v[part] for k, v in obs.items()})[0])
            z = policy.projection(h)
            critic, state = critic_and_state(model, h, z)
            chunk = policy.expert.act(z, deterministic=True)
        target = th.as_tensor(demo[part], dtype=chunk.dtype).reshape(chunk.shape)
        action_rows.append(compare(critic, state, chunk, target))
        if inversion_steps and "semantic" in model.loops:
            z_demo = invert_expert(model.loops["action"].reference, z, target, inversion_steps)
            semantic_rows.append(compare(model.loops["semantic"].critic, h, z, z_demo))
    result = summary(action_rows)
    if semantic_rows:
        result["semantic"] = summary(semantic_rows)
    return result


def parse_args(argv=None) -> argparse.Namespace:
    parser = frame_parser(__doc__, "saved TEMPO / FlowerRL models (.zip)", 512)
    parser.add_argument("--inversion-steps", type=int, default=25,
                        help="TEMPO's semantic critic: Adam steps that invert the expert for z_demo (0: skip it)")
    args = parse_frame_args(parser, argv)
    require(parser, non_negative_int, args, "--inversion-steps")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    th.set_num_threads(1)
    try:
        models = {path: load_algorithm(path) for path in args.model}
        obs, demo = scoring_frames([model.policy for model in models.values()], args.demos, args.frames, args.seed)
    except ValueError as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 2
    table = Table(title=f"critics against {args.frames} recorded chunks of {' '.join(args.demos)}")
    for column in ("model", "algorithm", "chunks trained", "critic", "cos(∂Q/∂x, x_demo − x)", "cos > 0",
                   "Q(x_demo) > Q(x)", "mean Q(x)", "mean Q(x_demo)"):
        table.add_column(column)
    for path, model in models.items():
        result = alignment(model, obs, demo, args.inversion_steps)
        rows = [("Q^a(z, a), x = a" if "action" in model.loops else "Q(h, a), x = a", result)]
        if "semantic" in result:
            rows.append(("Q^s(h, z), x = z", result["semantic"]))
        for critic, row in rows:
            table.add_row(path, type(model).__name__, str(model.num_timesteps), critic,
                          f"{row['cos']:+.3f} ± {row['cos_se']:.3f}", f"{row['cos_positive']:.1%}",
                          f"{row['demo_preferred']:.1%}", f"{row['q_policy']:.3f}", f"{row['q_demo']:.3f}")
    Console(width=220).print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
