#!/usr/bin/env python
"""How far the commanded target pose runs ahead of the TCP while the scripted expert works.

    python experiments/target_lag.py --scene D --n-chains 20

CALVIN's relative actions accumulate on a target pose (``use_target_pose``), and the replica does the same: the arm
follows the target through IK, a step or more behind. The expert computes each action from that target
(``envs.experts.motion.servo_action``), but ``robot_obs`` holds only the real TCP. Wherever the two differ, the
recorded action is not a function of the observation, and a policy that sees one frame cannot fit it exactly. The
table gives the distribution of |target - TCP| over every step of the expert on the first ``--n-chains``
evaluation chains, and over the steps where the TCP moves (more than 1 mm a step).
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

import envs
from envs.checks import positive_int
from envs.experts import ScriptedExpert
from envs.progress import LoggedProgress

MOVING = 1e-3  # m a step: the TCP counts as moving above this


def expert_lags(env, chain_ids) -> tuple[np.ndarray, np.ndarray]:
    """|target - TCP| (m) before every expert action of the chains, and the TCP's displacement over that step."""
    expert, lags, moves = ScriptedExpert(env), [], []
    columns = (TextColumn("[bold]chains"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with LoggedProgress(*columns, transient=False) as bar:
        job = bar.add_task("chains", total=len(chain_ids))
        for chain_id in chain_ids:
            obs, _ = env.reset(options={"chain": int(chain_id)})
            for subtask in range(len(env.unwrapped.chain.tasks)):
                if subtask:
                    obs, _ = env.reset()
                expert.reset()
                terminated = truncated = False
                while not (terminated or truncated):
                    tcp = obs["robot_obs"][:3]
                    lags.append(np.linalg.norm(env.unwrapped.robot.target_pos - tcp))
                    obs, _, terminated, truncated, _ = env.step(expert(obs))
                    moves.append(np.linalg.norm(obs["robot_obs"][:3] - tcp))
                if not terminated:
                    break
            bar.update(job, advance=1)
    return np.array(lags), np.array(moves)


def lag_row(label: str, lags: np.ndarray) -> list[str]:
    """A table row in cm: steps, label, mean, median, 90 % and 99 % quantiles, max, share of lags over 1 cm."""
    quantiles = np.percentile(lags, [50, 90, 99]) * 100
    return [f"{len(lags)}", label, f"{lags.mean() * 100:.2f}", *(f"{q:.2f}" for q in quantiles),
            f"{lags.max() * 100:.2f}", f"{np.mean(lags > 0.01):.0%}"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", choices=envs.SCENE_NAMES, default="D")
    parser.add_argument("--n-chains", type=int, default=20, help="the first N evaluation chains")
    args = parser.parse_args(argv)
    try:
        positive_int("--n-chains", args.n_chains)
    except ValueError as error:
        parser.error(str(error))
    env = gym.make(f"CalvinReplica-{args.scene}-v0", obs_mode="state", chains="eval")
    try:
        lags, moves = expert_lags(env, range(args.n_chains))
    finally:
        env.close()
    table = Table(title=f"|target - TCP| before each expert action, scene {args.scene}, {args.n_chains} chains (cm)")
    for column in ("steps", "steps counted", "mean", "median", "90 %", "99 %", "max", "share > 1 cm"):
        table.add_column(column)
    table.add_row(*lag_row("all", lags))
    table.add_row(*lag_row("TCP moving", lags[moves > MOVING]))
    Console().print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
