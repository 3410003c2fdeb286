#!/usr/bin/env python
"""Train on the CALVIN replica: supervised pretraining (SFT) of a VLAPolicy from recorded demonstrations.

    python -m envs.demos --scenes A B C --episodes 130 --out data/play_abc           # record demonstrations
    python train.py --algo sft --demos data/play_abc --backbone state --out runs/sft_state_abc --minutes 30
    python evaluate.py --model runs/sft_state_abc/policy.pt --scene D --n-chains 1000 --workers 2

Rerunning the same command resumes from the run's checkpoint. TensorBoard: ``tensorboard --logdir runs``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rich.console import Console

ALGOS = ("sft",)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=ALGOS, required=True, help="what to train")
    sft = parser.add_argument_group("sft")
    sft.add_argument("--demos", nargs="+", type=Path, help="recording folders (envs.demos output)")
    sft.add_argument("--backbone", choices=("state", "rgb"), default="state", help="VLAPolicy backbone")
    sft.add_argument("--out", type=Path, help="run folder: checkpoint, TensorBoard, policy.pt")
    sft.add_argument("--steps", type=int, default=20_000, help="gradient steps")
    sft.add_argument("--minutes", type=float, default=None, help="stop after this much training time")
    sft.add_argument("--batch-size", type=int, default=128)
    sft.add_argument("--lr", type=float, default=3e-4)
    sft.add_argument("--ema", type=float, default=None, help="EMA decay of the exported weights (e.g. 0.999)")
    sft.add_argument("--save-freq", type=int, default=1000, help="checkpoint every N steps")
    sft.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.algo == "sft" and (not args.demos or args.out is None):
        parser.error("--algo sft needs --demos and --out")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from tempo_sb3.sft import SFTConfig, train_sft

    config = SFTConfig(demos=[str(d) for d in args.demos], out=str(args.out), backbone=args.backbone,
                       steps=args.steps, minutes=args.minutes, batch_size=args.batch_size, lr=args.lr, ema=args.ema,
                       save_every=args.save_freq, seed=args.seed, threads=args.threads)
    try:
        summary = train_sft(config, progress=not args.no_progress)
    except ValueError as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 2
    Console().print_json(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
