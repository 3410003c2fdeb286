"""CALVIN's long-horizon protocol (LH-MTLC) over the replica's chains, and its results table.

Per chain: start its initial state; per subtask up to 360 control steps with the oracle checked after each;
success continues from the current state with the next instruction, failure ends the chain. A chain scores
0-5 consecutive successes; SR_k is the fraction of chains scoring >= k and Avg. Len. the mean score.
(``calvin_models/calvin_agent/evaluation/evaluate_policy.py``.)
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

CHAIN_LENGTH = 5


@dataclass
class ChainResult:
    chain_id: int
    tasks: tuple[str, ...]
    successes: int  # consecutive successes from the start, 0-5
    steps: list[int] = field(default_factory=list)  # control steps spent on each attempted subtask


class RandomPolicy:
    """Uniform random actions from the env's action space, seeded."""

    def __init__(self, action_space, seed: int = 0):
        self.action_space = action_space
        self.action_space.seed(seed)

    def reset(self) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return self.action_space.sample()


def run_chain(env, policy: Callable, chain_id: int) -> ChainResult:
    """One chain under CALVIN's protocol. ``env`` is a CalvinReplica env (7-D or chunk-level)."""
    obs, info = env.reset(options={"chain": chain_id})
    tasks = tuple(env.unwrapped.chain.tasks)
    result = ChainResult(chain_id, tasks, 0)
    for subtask in range(len(tasks)):
        if subtask > 0:
            obs, info = env.reset()  # continues the chain from the current state after a success
        if hasattr(policy, "reset"):
            policy.reset()
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy(obs))
        result.steps.append(info["steps"])
        if not terminated:
            break
        result.successes += 1
    return result


def run_chains(env, policy: Callable, chain_ids: Sequence[int], progress: bool = True) -> list[ChainResult]:
    columns = (TextColumn("[bold]chains"), BarColumn(), MofNCompleteColumn(), TextColumn("avg len {task.fields[avg]:.2f}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    results: list[ChainResult] = []
    with Progress(*columns, disable=not progress, transient=False) as bar:
        job = bar.add_task("chains", total=len(chain_ids), avg=0.0)
        for k in chain_ids:
            results.append(run_chain(env, policy, int(k)))
            bar.update(job, advance=1, avg=float(np.mean([r.successes for r in results])))
    return results


def summarize(results: Sequence[ChainResult]) -> dict:
    """``avg_len``, ``sr`` (SR1-SR5) and ``per_task`` (``success_rate`` and ``count`` over attempts)."""
    if not results:
        raise ValueError("no chain results to summarize")
    scores = np.array([r.successes for r in results])
    sr = [float(np.mean(scores >= k)) for k in range(1, CHAIN_LENGTH + 1)]
    attempts, wins = defaultdict(int), defaultdict(int)
    for r in results:
        for i, task in enumerate(r.tasks[: min(r.successes + 1, len(r.tasks))]):
            attempts[task] += 1
            wins[task] += int(i < r.successes)
    per_task = {t: {"success_rate": wins[t] / attempts[t], "count": attempts[t]} for t in sorted(attempts)}
    return {"n_chains": len(results), "avg_len": float(scores.mean()), "sr": sr, "per_task": per_task}


def results_table(summary: dict, title: str = "CALVIN long-horizon evaluation") -> Table:
    table = Table(title=f"{title} ({summary['n_chains']} chains)")
    for k in range(1, CHAIN_LENGTH + 1):
        table.add_column(f"SR{k}", justify="right")
    table.add_column("Avg. Len.", justify="right", style="bold")
    table.add_row(*[f"{100 * s:.1f}%" for s in summary["sr"]], f"{summary['avg_len']:.2f}")
    return table


def per_task_table(summary: dict) -> Table:
    table = Table(title="Per-task success")
    table.add_column("task")
    table.add_column("success", justify="right")
    table.add_column("attempts", justify="right")
    for task, row in summary["per_task"].items():
        table.add_row(task, f"{100 * row['success_rate']:.1f}%", str(row["count"]))
    return table


def print_summary(summary: dict, console: Console | None = None, per_task: bool = True) -> None:
    console = console or Console()
    console.print(results_table(summary))
    if per_task:
        console.print(per_task_table(summary))
