#!/usr/bin/env python
"""Control steps per second of the CALVIN replica, one process, random actions, scene D.

For each observation setting, the 7-D env (cameras rendered every control step) and the chunk env (cameras
rendered once per 10-step chunk). All rows run side by side in one process.

    python benchmarks/env_speed.py [--steps 1500]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from rich.console import Console
from rich.table import Table

import envs  # noqa: F401  (registers the ids)

SETTINGS = (  # name, env kwargs, target steps/s for (7-D env, chunk env)
    ("state", dict(obs_mode="state"), (400, 400)),
    ("default cameras", dict(obs_mode="rgb"), (100, 300)),
    ("CALVIN 200² + 84²", dict(obs_mode="rgb", static_resolution=200, gripper_resolution=84), (30, None)),
)


def steps_per_second(env_kwargs: dict, chunk: int | None, control_steps: int) -> float:
    env = gym.make("CalvinReplica-D-v0", action_chunk=chunk, chains="eval", **env_kwargs)
    env.action_space.seed(0)
    env.reset(options={"chain": 0})
    done_steps, start = 0, time.perf_counter()
    while done_steps < control_steps:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        done_steps += info.get("control_steps", 1)
        if terminated or truncated:
            env.reset(options={"chain": int(np.random.randint(1000))})
    rate = done_steps / (time.perf_counter() - start)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1500, help="control steps per row")
    args = parser.parse_args()
    torch.set_num_threads(1)
    np.random.seed(0)
    table = Table(title=f"CALVIN replica speed, control steps/s (scene D, 1 process, {args.steps} steps a row)")
    for col in ("observation", "7-D env (render every step)", "target", "chunk env (render per chunk)", "target"):
        table.add_column(col, justify="right")
    for name, kwargs, (target_step, target_chunk) in SETTINGS:
        per_step = steps_per_second(kwargs, None, args.steps)
        per_chunk = steps_per_second(kwargs, 10, args.steps)

        def verdict(rate, target):
            return "–" if target is None else f"≥ {target} {'[green]ok' if rate >= target else '[red]MISSED'}"

        table.add_row(name, f"{per_step:.0f}", verdict(per_step, target_step), f"{per_chunk:.0f}",
                      verdict(per_chunk, target_chunk))
    Console().print(table)


if __name__ == "__main__":
    main()
