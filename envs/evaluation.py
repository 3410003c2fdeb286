"""CALVIN's long-horizon protocol (LH-MTLC) over the replica's chains, and its results table.

Per chain: start its initial state; per subtask up to 360 control steps with the oracle checked after each;
success continues from the current state with the next instruction, failure ends the chain. A chain scores
0-5 consecutive successes; SR_k is the fraction of chains scoring >= k and Avg. Len. the mean score.
(``calvin_models/calvin_agent/evaluation/evaluate_policy.py``.)

A policy is a callable ``policy(obs) -> action`` with optional hooks: ``reset()`` before each subtask (it may raise
``SubtaskUnsupported``: the subtask then counts as failed without a step) and ``begin_chain(chain_id)`` before each
chain (per-chain seeding, so that a chain's result does not depend on which chains ran before it in the same
process). ``run_chains_parallel`` splits the chains over worker processes and merges the results in chain order.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from envs.checks import positive_int
from envs.chunk import action_history_length
from envs.progress import LoggedProgress

CHAIN_LENGTH = 5


@dataclass
class ChainResult:
    chain_id: int
    tasks: tuple[str, ...]
    successes: int  # consecutive successes from the start, 0-5
    steps: list[int] = field(default_factory=list)  # control steps spent on each attempted subtask
    unsupported: str | None = None  # the subtask the policy could not attempt (scored as failed), if any


class SubtaskUnsupported(Exception):
    """Raised by a policy's ``reset()`` when it cannot attempt the env's current subtask (e.g. a scripted expert
    without a skill for it): ``run_chain`` scores that subtask as failed, with 0 steps, and ends the chain."""


class RandomPolicy:
    """Uniform random actions from the env's action space, seeded.

    ``per_chain=True`` reseeds at each chain from ``(seed, chain_id)``, so a chain's actions do not depend on the
    chains before it (what splitting chains over processes needs); otherwise one stream runs through all chains.
    """

    def __init__(self, action_space, seed: int = 0, per_chain: bool = False):
        self.action_space = action_space
        self.seed, self.per_chain = int(seed), bool(per_chain)
        self.action_space.seed(self.seed)

    def begin_chain(self, chain_id: int) -> None:
        if self.per_chain:
            self.action_space.seed(int(np.random.SeedSequence([self.seed, int(chain_id)]).generate_state(1)[0]))

    def reset(self) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return self.action_space.sample()


def run_chain(env, policy: Callable, chain_id: int) -> ChainResult:
    """One chain under CALVIN's protocol. ``env`` is a CalvinReplica env (7-D or chunk-level)."""
    if hasattr(policy, "begin_chain"):
        policy.begin_chain(chain_id)
    obs, info = env.reset(options={"chain": chain_id})
    tasks = tuple(env.unwrapped.chain.tasks)
    result = ChainResult(chain_id, tasks, 0)
    for subtask in range(len(tasks)):
        if subtask > 0:
            obs, info = env.reset()  # continues the chain from the current state after a success
        if hasattr(policy, "reset"):
            try:
                policy.reset()
            except SubtaskUnsupported:
                result.steps.append(0)
                result.unsupported = tasks[subtask]
                break
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy(obs))
        result.steps.append(info["steps"])
        if not terminated:
            break
        result.successes += 1
    return result


def _progress(disable: bool) -> LoggedProgress:
    columns = (TextColumn("[bold]chains"), BarColumn(), MofNCompleteColumn(),
               TextColumn("avg len {task.fields[avg]:.2f}"), TimeElapsedColumn(), TimeRemainingColumn())
    return LoggedProgress(*columns, disable=disable, transient=False)


def run_chains(env, policy: Callable, chain_ids: Sequence[int], progress: bool = True,
               on_result: Callable[[ChainResult], None] | None = None) -> list[ChainResult]:
    results: list[ChainResult] = []
    with _progress(disable=not progress) as bar:
        job = bar.add_task("chains", total=len(chain_ids), avg=0.0)
        for k in chain_ids:
            results.append(run_chain(env, policy, int(k)))
            if on_result is not None:
                on_result(results[-1])
            bar.update(job, advance=1, avg=float(np.mean([r.successes for r in results])))
    return results


_WORKER: dict = {}  # the env and policy of a worker process, built once by _init_worker


def _init_worker(make_env: Callable, make_policy: Callable) -> None:
    env = make_env()
    _WORKER.update(env=env, policy=make_policy(env))


def run_chains_parallel(make_env: Callable, make_policy: Callable, chain_ids: Sequence[int], workers: int = 1,
                        progress: bool = True, start_method: str = "spawn", retries: int = 2,
                        on_result: Callable[[ChainResult], None] | None = None) -> list[ChainResult]:
    """``run_chains`` over ``workers`` processes, each with its own env (``make_env()``) and policy
    (``make_policy(env)``); both callables must pickle (module-level functions or ``functools.partial``).

    Chains are handed out one at a time and the results come back in the order of ``chain_ids``. The table equals
    the one-process table when a chain's result depends only on the chain: the env resets its physics at each chain,
    and a seeded policy must reseed per chain (``begin_chain``), as ``RandomPolicy(per_chain=True)`` does.
    ``workers=1`` runs in this process. A worker that dies (killed, out of memory) takes the pool with it: the
    finished chains are kept and the rest run again in a new pool, at most ``retries`` times, then one
    ``RuntimeError`` (never a wait on a chain that never ends, never a chain lost or counted twice).
    ``on_result(result)`` is called in this process as each chain finishes (evaluate.py keeps a journal with it).
    """
    positive_int("workers", workers)
    chain_ids = [int(k) for k in chain_ids]
    if workers == 1 or len(chain_ids) <= 1:
        env = make_env()
        try:
            return run_chains(env, make_policy(env), chain_ids, progress=progress, on_result=on_result)
        finally:
            env.close()
    done: dict[int, ChainResult] = {}
    context = multiprocessing.get_context(start_method)
    with _progress(disable=not progress) as bar:
        job = bar.add_task("chains", total=len(chain_ids), avg=0.0)
        for attempt in range(retries + 1):
            todo = [(i, k) for i, k in enumerate(chain_ids) if i not in done]
            try:
                _run_pool(context, min(int(workers), len(todo)), make_env, make_policy, todo, done, bar, job,
                          on_result)
                break
            except BrokenProcessPool as error:  # a worker was killed or crashed: stop waiting on it
                if attempt == retries:
                    raise RuntimeError(f"an evaluation worker process died {retries + 1} times (killed, out of "
                                       f"memory, or crashed in its env or policy); {len(done)} of "
                                       f"{len(chain_ids)} chains finished") from error
                Console(stderr=True).print(f"[yellow]an evaluation worker died; running the {len(chain_ids) - len(done)} "
                                  f"unfinished chains again in new processes")
    return [done[i] for i in range(len(chain_ids))]


def _run_pool(context, workers: int, make_env, make_policy, todo, done: dict, bar, job, on_result) -> None:
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                             initargs=(make_env, make_policy)) as pool:
        pending = [pool.submit(_run_indexed, item) for item in todo]
        try:
            for future in as_completed(pending):
                position, result = future.result()
                done[position] = result
                if on_result is not None:
                    on_result(result)
                bar.update(job, advance=1, avg=float(np.mean([r.successes for r in done.values()])))
        finally:  # on any error the chains not yet started are dropped, not run to the end before it is raised
            for future in pending:
                future.cancel()


def _run_indexed(item: tuple[int, int]) -> tuple[int, ChainResult]:
    position, chain_id = item
    return position, run_chain(_WORKER["env"], _WORKER["policy"], chain_id)


def summarize(results: Sequence[ChainResult]) -> dict:
    """``avg_len``, ``sr`` (SR1-SR5), ``per_task`` (``success_rate`` and ``count`` over attempts), and each
    chain's score by chain id (``chain_ids``, ``chain_scores``): two runs on the same chains can then be compared
    chain by chain (``python -m analysis.compare --pair``)."""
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
    unsupported = Counter(r.unsupported for r in results if r.unsupported is not None)
    return {"n_chains": len(results), "avg_len": float(scores.mean()), "sr": sr, "per_task": per_task,
            "unsupported": dict(sorted(unsupported.items())),
            "chain_ids": [int(r.chain_id) for r in results], "chain_scores": scores.astype(int).tolist()}


def results_table(summary: dict, title: str = "CALVIN long-horizon evaluation") -> Table:
    return comparison_table({None: summary}, title=f"{title} ({summary['n_chains']} chains)")


def comparison_table(summaries: dict, title: str = "CALVIN long-horizon evaluation") -> Table:
    """CALVIN's table, one row per policy: ``{name: summarize(...)}`` (a ``None`` name: no policy column)."""
    table = Table(title=title)
    named = any(name is not None for name in summaries)
    if named:
        table.add_column("policy")
    for k in range(1, CHAIN_LENGTH + 1):
        table.add_column(f"SR{k}", justify="right")
    table.add_column("Avg. Len.", justify="right", style="bold")
    for name, summary in summaries.items():
        cells = [f"{100 * s:.1f}%" for s in summary["sr"]] + [f"{summary['avg_len']:.2f}"]
        table.add_row(*([str(name)] if named else []), *cells)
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
    unsupported = summary.get("unsupported") or {}
    if unsupported:
        listed = ", ".join(f"{task} ({n} chain{'s' * (n > 1)})" for task, n in unsupported.items())
        console.print(f"[yellow]policy could not attempt {len(unsupported)} task(s), scored as failed: {listed}")


# --- learned policies ------------------------------------------------------------------------------------------
def env_settings(policy) -> dict:
    """The env keywords a policy's spaces need (``obs_mode``, ``action_chunk``, camera resolutions, and
    ``action_history`` / ``layout_obs`` only where it sees previous actions / the layout), read from its
    ``observation_space`` and ``action_space`` (any SB3 policy built for a chunk env of the replica), and the env
    options it was trained under that its spaces cannot show (a VLAPolicy's ``env_options``, e.g.
    ``action_reference``)."""
    space = policy.observation_space
    obs_mode = "rgb" if "rgb_static" in space.spaces else "state"
    settings = dict(obs_mode=obs_mode, action_chunk=int(policy.action_space.shape[0]))
    if action_history_length(space):
        settings["action_history"] = action_history_length(space)
    if "layout_obs" in space.spaces:
        settings["layout_obs"] = True
    settings.update(getattr(policy, "env_options", None) or {})
    if obs_mode == "rgb":  # (S, S, 3), or (3, S, S) as an RL model saw it: S either way
        settings["resolutions"] = dict(static_resolution=int(space["rgb_static"].shape[1]),
                                       gripper_resolution=int(space["rgb_gripper"].shape[1]))
    return settings


class ChunkPolicy:
    """An SB3 policy (``predict`` and its spaces; e.g. a loaded VLAPolicy) under the protocol: one chunk per call,
    torch reseeded per chain (for ``deterministic=False``). ``name`` is how errors call it."""

    def __init__(self, policy, env, seed: int = 0, deterministic: bool = True, name: str = "the policy"):
        import torch as th

        th.set_num_threads(1)  # inference at batch 1, one evaluation worker per core (docs/design.md §4)
        self.policy = policy
        ours, theirs = env.observation_space.spaces, self.policy.observation_space.spaces
        # an RL model trained on images saw them channel-first (SB3's VecTransposeImage): transpose for it
        self.transpose = [k for k in ours if k in theirs and len(ours[k].shape) == 3
                          and theirs[k].shape == (ours[k].shape[2], *ours[k].shape[:2])]
        if set(theirs) != set(ours) or any(theirs[k].shape != ours[k].shape for k in ours if k not in self.transpose):
            raise ValueError(f"{name} was built for observations {self.policy.observation_space}, the env gives "
                             f"{env.observation_space}")
        if self.policy.action_space.shape != env.action_space.shape:
            raise ValueError(f"{name} predicts {self.policy.action_space.shape} chunks, the env takes "
                             f"{env.action_space.shape}")
        self.seed, self.deterministic = int(seed), deterministic

    def begin_chain(self, chain_id: int) -> None:
        import torch as th

        th.manual_seed(int(np.random.SeedSequence([self.seed, int(chain_id)]).generate_state(1)[0]))

    def __call__(self, obs) -> np.ndarray:
        if self.transpose:
            obs = {k: np.transpose(v, (2, 0, 1)) if k in self.transpose else v for k, v in obs.items()}
        return self.policy.predict(obs, deterministic=self.deterministic)[0]
