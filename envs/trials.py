"""Evaluation on the single-task real-robot replicas (``BlockSlide-v0``, ``CarRetrieval-v0``): success over trials.

    python evaluate.py --env BlockSlide-v0 --model runs/sft_state_blockslide/policy.pt --trials 100

Trial k is the episode reset with seed ``first_seed + k`` (its start opening is drawn from that seed), so two
policies on the same seeds meet the same drawers. The binary reward summed over the trials is the success count
(the paper's Fig. 4 plots it for 20 trials). Starts are split into narrow (below the task's ``FITS_OPENING``: the
drawer has to be opened further first) and wide.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from envs.progress import LoggedProgress


def run_trial(env, policy: Callable, seed: int) -> dict:
    """One episode of the chunk env from ``reset(seed=seed)``; success, control steps and the start opening."""
    if hasattr(policy, "begin_chain"):
        policy.begin_chain(seed)  # a stochastic policy reseeds per trial, as per chain under CALVIN's protocol
    obs, info = env.reset(seed=int(seed))
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(policy(obs))
    return dict(seed=int(seed), success=bool(terminated), steps=int(info["steps"]),
                start_opening=float(info["start_opening"]), narrow=not info["start_opening_fits"])


def run_trials(env, policy: Callable, seeds: Sequence[int], progress: bool = True) -> list[dict]:
    results = []
    columns = (TextColumn("[bold]trials"), BarColumn(), MofNCompleteColumn(),
               TextColumn("success {task.fields[rate]:.0%}"), TimeElapsedColumn())
    with LoggedProgress(*columns, disable=not progress) as bar:
        job = bar.add_task("trials", total=len(seeds), rate=0.0)
        for seed in seeds:
            results.append(run_trial(env, policy, seed))
            bar.update(job, advance=1, rate=float(np.mean([r["success"] for r in results])))
    return results


def summarize_trials(results: Sequence[dict]) -> dict:
    """Success rate overall and on narrow / wide starts, the summed reward, mean steps of the successes."""
    if not results:
        raise ValueError("no trial results to summarize")

    def rate(rows):
        return float(np.mean([r["success"] for r in rows])) if rows else None

    narrow = [r for r in results if r["narrow"]]
    wide = [r for r in results if not r["narrow"]]
    wins = [r for r in results if r["success"]]
    return dict(trials=len(results), success_rate=rate(results), summed_reward=len(wins),
                narrow=len(narrow), success_narrow=rate(narrow), success_wide=rate(wide),
                mean_steps=float(np.mean([r["steps"] for r in wins])) if wins else None, results=list(results))


def trials_table(summaries: dict, title: str) -> Table:
    """One row per labelled summary: trials, success, summed reward, narrow / wide success."""
    table = Table(title=title)
    for column in ("policy", "trials", "success", "summed reward", "narrow starts", "success narrow", "success wide"):
        table.add_column(column, justify="left" if column == "policy" else "right", no_wrap=column == "policy")

    def percent(x):
        return "-" if x is None else f"{100 * x:.0f}%"

    for label, s in summaries.items():
        table.add_row(label, str(s["trials"]), percent(s["success_rate"]), str(s["summed_reward"]), str(s["narrow"]),
                      percent(s["success_narrow"]), percent(s["success_wide"]))
    return table
