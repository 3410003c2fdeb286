#!/usr/bin/env python
"""The cost of one SFT step of the committed base's model, by part, and what the optimiser and EMA variants save.

    python benchmarks/sft_step.py --steps 100

SFT's budget is 60 minutes on the 2 cores, so its step time sets how many steps a recipe gets. One step here is
what ``tempo_sb3.sft.train_sft`` does per batch (flow-matching loss plus the task classifier's cross-entropy,
backward, gradient clipping, AdamW, the EMA of the weights), on the committed base's policy
(``checkpoints/sft_markov_abc_bottleneck``: state backbone, egocentric + FiLM, task bottleneck, flow expert) and
batches drawn from its observation space (the cost does not depend on the values). The variants are timed
interleaved in one run, step by step in turn (the machine is shared and noisy: read the ratios):
- ``sft``: as SFT runs today (``th.optim.AdamW``, one ``lerp_`` per parameter for the EMA);
- ``fused``: AdamW with ``fused=True`` and the EMA as one ``torch._foreach_lerp_`` (the same arithmetic in fewer
  kernels; AdamW's rounding may differ in the last bits).
Each variant is timed at every batch size given, with ``--threads`` torch threads.
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table

import envs  # noqa: F401  (registers the env ids)
from tempo_sb3.policies import load_model
from tempo_sb3.sft import recognition_loss

BASE = Path(__file__).resolve().parent.parent / "tempo_cli" / "checkpoints" / "sft_markov_abc_bottleneck" / "policy.pt"
PARTS = ("forward", "backward", "optimiser", "ema")


class Variant:
    """One policy with its optimiser and EMA copy; ``step(batch)`` returns the seconds each part took."""

    def __init__(self, policy, fused: bool):
        self.policy, self.fused = copy.deepcopy(policy), fused
        self.policy.set_training_mode(True)
        self.ema = copy.deepcopy(self.policy)
        self.params, self.ema_params = list(self.policy.parameters()), list(self.ema.parameters())
        self.optimiser = th.optim.AdamW(self.params, lr=3e-4, weight_decay=1e-4, **({"fused": True} if fused else {}))

    def step(self, obs: dict, actions: th.Tensor, mask: th.Tensor, classes: th.Tensor) -> list[float]:
        t0 = time.perf_counter()
        loss = self.policy.flow_loss(obs, actions, mask) + recognition_loss(self.policy, obs["lang"], classes)
        t1 = time.perf_counter()
        self.optimiser.zero_grad()
        loss.backward()
        t2 = time.perf_counter()
        th.nn.utils.clip_grad_norm_(self.params, 1.0)
        self.optimiser.step()
        t3 = time.perf_counter()
        with th.no_grad():
            if self.fused:
                th._foreach_lerp_(self.ema_params, self.params, 1e-3)
            else:
                for p_ema, p in zip(self.ema_params, self.params):
                    p_ema.lerp_(p, 1e-3)
        t4 = time.perf_counter()
        return [t1 - t0, t2 - t1, t3 - t2, t4 - t3]


def batch(policy, size: int, rng: np.random.Generator) -> tuple:
    space = policy.observation_space
    obs = {k: th.as_tensor(rng.uniform(-1, 1, (size, *s.shape)).astype(np.float32)) for k, s in space.spaces.items()}
    lang = rng.standard_normal((size, space["lang"].shape[0])).astype(np.float32)
    obs["lang"] = th.as_tensor(lang / np.linalg.norm(lang, axis=1, keepdims=True))
    actions = th.as_tensor(rng.uniform(-1, 1, (size, *policy.action_space.shape)).astype(np.float32))
    mask = th.ones(actions.shape[:2], dtype=th.bool)
    n_classes = len(policy.backbone.instruction_bottleneck.classes)
    return obs, actions, mask, th.as_tensor(rng.integers(n_classes, size=size))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=str(BASE), help="the policy whose SFT step is timed (default: the base)")
    parser.add_argument("--steps", type=int, default=100, help="timed steps per variant and batch size")
    parser.add_argument("--warmup", type=int, default=10, help="untimed steps first")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[128, 256])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    for name in ("steps", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if min(args.batch_sizes) < 1:
        parser.error(f"--batch-sizes must be >= 1, got {args.batch_sizes}")
    th.set_num_threads(args.threads)
    th.manual_seed(0)
    policy = load_model(args.model)
    if getattr(policy.backbone, "instruction_bottleneck", None) is None:
        parser.error(f"--model {args.model}: the benchmark times SFT with the task classifier; this policy has none")
    rng = np.random.default_rng(0)
    table = Table(title=f"one SFT step, ms ({args.steps} steps each, {args.threads} threads, interleaved)")
    for column in ("batch", "variant", *PARTS, "step", "steps/s", "vs sft"):
        table.add_column(column, justify="right")
    for size in args.batch_sizes:
        variants = {"sft": Variant(policy, fused=False), "fused": Variant(policy, fused=True)}
        times = {name: np.zeros(len(PARTS)) for name in variants}
        for i in range(args.warmup + args.steps):
            data = batch(policy, size, rng)
            for name, variant in variants.items():
                spent = variant.step(*data)
                if i >= args.warmup:
                    times[name] += spent
        base = times["sft"].sum()
        for name, spent in times.items():
            per_step = spent / args.steps
            table.add_row(str(size), name, *(f"{1000 * t:.1f}" for t in per_step), f"{1000 * per_step.sum():.1f}",
                          f"{1 / per_step.sum():.1f}", f"{spent.sum() / base:.2f}x")
    Console().print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
