"""CALVIN's long-horizon metrics on hand-made results, and the chain runner on the real env."""

import functools
import os

import gymnasium as gym
import pytest

import envs  # noqa: F401
from rich.console import Console

from envs.evaluation import ChainResult, RandomPolicy, comparison_table, run_chains, run_chains_parallel, summarize

TASKS = ("open_drawer", "turn_on_led", "move_slider_left", "lift_red_block_table", "stack_block")


def test_sr_and_avg_len_on_hand_made_results():
    results = [ChainResult(i, TASKS, s) for i, s in enumerate([0, 1, 2, 5, 5, 3, 0, 4])]
    summary = summarize(results)
    # SR_k = share of chains with >= k consecutive successes.
    assert summary["sr"] == pytest.approx([6 / 8, 5 / 8, 4 / 8, 3 / 8, 2 / 8])
    assert summary["avg_len"] == pytest.approx(20 / 8)
    assert summary["avg_len"] == pytest.approx(sum(summary["sr"]))
    # Attempts: a chain that scores s attempted its first min(s + 1, 5) tasks.
    assert summary["per_task"]["open_drawer"] == {"success_rate": 6 / 8, "count": 8}
    assert summary["per_task"]["turn_on_led"] == {"success_rate": 5 / 6, "count": 6}
    assert summary["per_task"]["stack_block"] == {"success_rate": 2 / 3, "count": 3}
    # Each chain's own score, by id, for chain-by-chain comparisons.
    assert summary["chain_ids"] == list(range(8)) and summary["chain_scores"] == [0, 1, 2, 5, 5, 3, 0, 4]


def test_comparison_table_has_one_row_per_policy():
    sft = summarize([ChainResult(i, TASKS, s) for i, s in enumerate([0, 1])])
    tempo = summarize([ChainResult(i, TASKS, s) for i, s in enumerate([2, 5])])
    console = Console(width=120, record=True)
    console.print(comparison_table({"SFT": sft, "TEMPO": tempo}))
    rows = [line for line in console.export_text().splitlines() if "SFT" in line or "TEMPO" in line]
    assert len(rows) == 2
    assert "50.0%" in rows[0] and "0.0%" in rows[0] and "0.50" in rows[0]
    assert rows[1].count("100.0%") == 2 and "3.50" in rows[1]


def test_summarize_rejects_empty():
    with pytest.raises(ValueError, match="no chain results"):
        summarize([])


def test_same_seed_gives_the_same_table():
    def run(seed):
        env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, chains="eval")
        results = run_chains(env, RandomPolicy(env.action_space, seed=seed), range(3), progress=False)
        env.close()
        return results

    a, b = run(3), run(3)
    assert summarize(a) == summarize(b) and [r.steps for r in a] == [r.steps for r in b]
    for r in a:  # a chain ends on a failed subtask that used all 360 steps, or after 5 successes
        assert r.successes == 5 or r.steps[-1] == 360
        assert len(r.steps) == min(r.successes + 1, 5)


class DiesOnChainTwo(RandomPolicy):
    """A policy whose process dies (as if killed, or out of memory) when chain 2 begins."""

    def begin_chain(self, chain_id: int) -> None:
        if chain_id == 2:
            os._exit(3)
        super().begin_chain(chain_id)


def dying_policy(env):
    return DiesOnChainTwo(env.action_space, seed=0, per_chain=True)


def state_chunk_env():
    return gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, chains="eval")


def test_a_worker_that_keeps_dying_ends_the_evaluation_with_one_error_instead_of_a_hang():
    with pytest.raises(RuntimeError, match=r"an evaluation worker process died 2 times .*; \d of 4 chains finished"):
        run_chains_parallel(state_chunk_env, dying_policy, range(4), workers=2, progress=False, retries=1)


class DiesOnceOnChainTwo(RandomPolicy):
    """Dies when chain 2 begins the first time only (a marker file remembers it across processes)."""

    def __init__(self, action_space, marker):
        super().__init__(action_space, seed=0, per_chain=True)
        self.marker = marker

    def begin_chain(self, chain_id: int) -> None:
        if chain_id == 2 and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os._exit(3)
        super().begin_chain(chain_id)


def once_dying_policy(marker, env):
    return DiesOnceOnChainTwo(env.action_space, marker)


def test_the_chains_of_a_dead_worker_run_again_and_each_chain_counts_once(tmp_path):
    seen = []
    results = run_chains_parallel(state_chunk_env, functools.partial(once_dying_policy, str(tmp_path / "died")),
                                  range(4), workers=2, progress=False, on_result=seen.append)
    assert (tmp_path / "died").exists()  # the worker did die
    undisturbed = run_chains_parallel(state_chunk_env, dying_policy_free, range(4), workers=1, progress=False)
    assert summarize(results) == summarize(undisturbed)
    assert sorted(r.chain_id for r in seen) == [0, 1, 2, 3]  # reported once each


def dying_policy_free(env):
    return RandomPolicy(env.action_space, seed=0, per_chain=True)
