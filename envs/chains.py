"""CALVIN's long-horizon (LH-MTLC) task chain generator.

One job: the 192 symbolic start states and the chains of 5 tasks drawn for them. The rules follow
``calvin_models/calvin_agent/evaluation/multistep_sequences.py`` in the public CALVIN evaluation code
(mees/calvin): the task categories, the 192 start states and the chain sampler (``get_sequences`` /
``get_sequences_for_state2`` / ``check_sequence``). The symbolic state and its transition table are
envs/symbolic.py; the physical scene of a start state is envs/start_states.py (both re-exported here).

With ``seed=None``, :func:`make_chains` reproduces CALVIN's evaluation chains
draw for draw. Only local ``RandomState`` objects are used, so numpy's global
RNG is never touched (CALVIN seeds the global one; legacy ``RandomState(s)``
gives the same stream as ``np.random.seed(s)``). The 1000 benchmark chains
need about 7 million draws (~25 s), so the generator's output for n=1000 is
stored in envs/data/calvin_eval_chains.json; the tests regenerate it in part,
and in full in tests/envs/test_chains.py.
"""

from __future__ import annotations

import functools
import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from envs.files import atomic_write_text
from envs.start_states import EVAL_ROBOT_OBS, fnv1_32, initial_scene_obs
from envs.symbolic import CHAIN_TASK_NAMES, SYMBOLIC_KEYS, TRANSITIONS, apply_task

EVAL_TABLE = Path(__file__).parent / "data" / "calvin_eval_chains.json"

__all__ = [
    "CHAIN_TASK_NAMES",
    "TASK_CATEGORY",
    "SYMBOLIC_KEYS",
    "Chain",
    "symbolic_start_states",
    "apply_task",
    "make_chains",
    "fnv1_32",
    "initial_scene_obs",
    # re-exported for importers of the pre-split module (envs/symbolic.py, envs/start_states.py)
    "TRANSITIONS",
    "EVAL_ROBOT_OBS",
]

CHAIN_LENGTH = 5
NUM_EVAL_CHAINS = 1000


def _category_of(task: str) -> int:
    if task.startswith(("rotate_", "push_")) and task != "push_into_drawer":
        return 1
    if task.startswith("move_slider_"):
        return 2
    if task in ("open_drawer", "close_drawer"):
        return 3
    if task.startswith("lift_"):
        return {"table": 4, "slider": 5, "drawer": 6}[task.rsplit("_", 1)[1]]
    if task.startswith("place_in_"):
        return 7
    if task.startswith("turn_"):
        return 8
    return {"push_into_drawer": 9, "stack_block": 10, "unstack_block": 11}[task]


# Categories of CALVIN's ``task_categories``: a chain never repeats one.
TASK_CATEGORY: dict[str, int] = {t: _category_of(t) for t in CHAIN_TASK_NAMES}
_CATEGORY: Mapping[str, int] = MappingProxyType(dict(TASK_CATEGORY))  # what the sampler uses


# Values of the start-state product, in CALVIN's order (the product order fixes
# each state's index, which is also its sampling seed).
_START_VALUES = (
    ("led", (0, 1)),
    ("lightbulb", (0, 1)),
    ("slider", ("right", "left")),
    ("drawer", ("closed", "open")),
    ("red_block", ("table", "slider_right", "slider_left")),
    ("blue_block", ("table", "slider_right", "slider_left")),
    ("pink_block", ("table", "slider_right", "slider_left")),
    ("grasped", (0,)),
)


# --------------------------------------------------------------------------
# Start states and chains
# --------------------------------------------------------------------------


def _start_state_values() -> tuple[tuple, ...]:
    assert tuple(k for k, _ in _START_VALUES) == SYMBOLIC_KEYS
    out = []
    for vals in itertools.product(*(v for _, v in _START_VALUES)):
        blocks = vals[4:7]
        # CALVIN's filter: one or two blocks on the table, at most one per
        # slider compartment.
        if blocks.count("table") in (1, 2) and blocks.count("slider_right") < 2 and blocks.count("slider_left") < 2:
            out.append(vals)
    return tuple(out)


_START_STATE_VALUES = _start_state_values()
NUM_START_STATES = len(_START_STATE_VALUES)  # 192


def symbolic_start_states() -> list[dict]:
    """CALVIN's 192 start states, in Cartesian-product order (fresh dicts)."""
    return [dict(zip(SYMBOLIC_KEYS, vals)) for vals in _START_STATE_VALUES]


@dataclass(frozen=True)
class Chain:
    """One chain: the symbolic start state, its 5 tasks, and its list position."""

    initial_state: dict
    tasks: tuple[str, ...]
    index: int


def _per_state_counts(n: int) -> list[int]:
    # np.array_split(range(n), 192): the first n % 192 states get one extra.
    q, r = divmod(n, NUM_START_STATES)
    return [q + 1] * r + [q] * (NUM_START_STATES - r)


class _Lookup(NamedTuple):
    start_ids: tuple[int, ...]  # id of each start state
    next_id: np.ndarray  # (ids + 1, 34): state id after a task; the last id is the dead state
    dead: int
    category_bit: np.ndarray  # (34,): 1 << category


@functools.lru_cache(maxsize=1)
def _lookup() -> _Lookup:
    """apply_task tabulated over every state a 5-task chain can pass through, so
    that a batch of draws is checked by array indexing."""
    ids: dict[tuple, int] = {}
    values: list[tuple] = []
    rows: list[list[int | None]] = []

    def id_of(vals: tuple) -> int:
        if vals not in ids:
            ids[vals] = len(values)
            values.append(vals)
            rows.append([None] * len(CHAIN_TASK_NAMES))
        return ids[vals]

    start_ids = tuple(id_of(v) for v in _START_STATE_VALUES)
    frontier = list(dict.fromkeys(start_ids))
    for _ in range(CHAIN_LENGTH):  # rows for the states before each of the 5 tasks
        reached = []
        for sid in frontier:
            state = dict(zip(SYMBOLIC_KEYS, values[sid]))
            for t, task in enumerate(CHAIN_TASK_NAMES):
                nxt = apply_task(state, task)
                if nxt is not None:
                    vals = tuple(nxt[k] for k in SYMBOLIC_KEYS)
                    new = vals not in ids
                    rows[sid][t] = id_of(vals)
                    if new:
                        reached.append(ids[vals])
        frontier = reached
    dead = len(ids)
    table = np.full((dead + 1, len(CHAIN_TASK_NAMES)), dead, dtype=np.int32)
    for sid, row in enumerate(rows):
        for t, nid in enumerate(row):
            if nid is not None:
                table[sid, t] = nid
    bits = np.array([1 << _CATEGORY[t] for t in CHAIN_TASK_NAMES], dtype=np.int64)
    return _Lookup(start_ids, table, dead, bits)


def _valid_draws(start_id: int, draws: np.ndarray) -> np.ndarray:
    """Boolean mask over rows of task indices (k, 5): CALVIN's acceptance rule."""
    lk = _lookup()
    bits = lk.category_bit[draws]
    # Powers of two sum to their OR exactly when none repeats.
    ok = bits.sum(axis=1) == np.bitwise_or.reduce(bits, axis=1)
    sid = np.full(len(draws), start_id, dtype=np.int32)
    for k in range(draws.shape[1]):
        sid = lk.next_id[sid, draws[:, k]]
    return ok & (sid != lk.dead)


def _sample_for_state(rng: np.random.RandomState, state_index: int, count: int, forbidden=frozenset()):
    """CALVIN's per-state loop: draw 5 distinct tasks until ``count`` draws pass.

    Repeats of an already accepted chain are *not* rejected (CALVIN does not).
    Legacy ``choice(34 names, 5, replace=False)`` is ``permutation(34)[:5]``,
    i.e. a shuffle of a fresh ``arange(34)``; rows are shuffled in batches and
    checked together. Drawing past the last needed draw is harmless, because
    this generator is used for this one state only.
    """
    start_id = _lookup().start_ids[state_index]
    accepted: list[tuple[int, ...]] = []
    batch = 1024
    while len(accepted) < count:
        rows = np.tile(np.arange(len(CHAIN_TASK_NAMES)), (batch, 1))
        for row in rows:
            rng.shuffle(row)
        draws = rows[:, :CHAIN_LENGTH]
        for r in np.flatnonzero(_valid_draws(start_id, draws)):
            tasks = tuple(int(t) for t in draws[r])
            if tasks not in forbidden:
                accepted.append(tasks)
                if len(accepted) == count:
                    break
        batch = min(2 * batch, 1 << 15)
    return accepted


def _assemble(per_state, shuffle_rng: np.random.RandomState) -> tuple[tuple[int, tuple[int, ...]], ...]:
    # CALVIN pairs chains with their states (np.repeat), then shuffles that
    # list once in place; a list of the same length gets the same permutation.
    pairs = [(i, tasks) for i, chains in enumerate(per_state) for tasks in chains]
    shuffle_rng.shuffle(pairs)
    return tuple(pairs)


def _generate_eval_pairs(n: int) -> tuple[tuple[int, tuple[int, ...]], ...]:
    """CALVIN's get_sequences(n), as (start-state index, task indices) pairs."""
    per_state = [
        _sample_for_state(np.random.RandomState(i), i, count) for i, count in enumerate(_per_state_counts(n))
    ]
    return _assemble(per_state, np.random.RandomState(0))


@functools.lru_cache(maxsize=8)
def _eval_pairs(n: int) -> tuple[tuple[int, tuple[int, ...]], ...]:
    if n == NUM_EVAL_CHAINS:
        # Generating the 1000 takes ~7M draws (about 20 s), so the result of
        # _generate_eval_pairs(1000) is stored in envs/data; tests regenerate it.
        return _load_eval_table()
    return _generate_eval_pairs(n)


@functools.lru_cache(maxsize=1)
def _eval_exclusions() -> tuple[frozenset, ...]:
    """Per start state, the task tuples of CALVIN's 1000 evaluation chains."""
    used: list[set] = [set() for _ in range(NUM_START_STATES)]
    for i, tasks in _eval_pairs(NUM_EVAL_CHAINS):
        used[i].add(tasks)
    return tuple(frozenset(u) for u in used)


def _sample_fast(rng: np.random.Generator, state_index: int, count: int, forbidden=frozenset()):
    """The same draw as ``_sample_for_state`` (5 distinct tasks, uniform and ordered; CALVIN's acceptance rule),
    from a ``np.random.Generator`` in whole batches: 5 uniform indices with repeats rejected are a uniform ordered
    draw without replacement. Far faster than the legacy row-by-row shuffles, which only the evaluation chains
    need, for their exact stream."""
    start_id = _lookup().start_ids[state_index]
    accepted: list[tuple[int, ...]] = []
    while len(accepted) < count:
        draws = rng.integers(len(CHAIN_TASK_NAMES), size=(16384, CHAIN_LENGTH))
        ordered = np.sort(draws, axis=1)
        distinct = np.all(ordered[:, 1:] != ordered[:, :-1], axis=1)
        for r in np.flatnonzero(distinct & _valid_draws(start_id, draws)):
            tasks = tuple(int(t) for t in draws[r])
            if tasks not in forbidden:
                accepted.append(tasks)
                if len(accepted) == count:
                    break
    return accepted


@functools.lru_cache(maxsize=8)
def _train_pairs(n: int, seed: int) -> tuple[tuple[int, tuple[int, ...]], ...]:
    # SeedSequence children: streams unrelated to the evaluation's RandomState(0..191), for any seed.
    root = np.random.SeedSequence(seed)
    children = root.spawn(NUM_START_STATES)
    exclusions = _eval_exclusions()
    per_state = [
        _sample_fast(np.random.default_rng(children[i]), i, count, exclusions[i])
        for i, count in enumerate(_per_state_counts(n))
    ]
    pairs = [(i, tasks) for i, chains in enumerate(per_state) for tasks in chains]
    order = np.random.default_rng(root).permutation(len(pairs))
    return tuple(pairs[k] for k in order)


def _load_eval_table() -> tuple[tuple[int, tuple[int, ...]], ...]:
    """envs/data/calvin_eval_chains.json: _generate_eval_pairs(1000), in CALVIN's order, as state index + names
    (written by ``python -m envs.chains``; tests/envs/test_chains.py regenerates it in full)."""
    rows = json.loads(EVAL_TABLE.read_text())
    index = {name: t for t, name in enumerate(CHAIN_TASK_NAMES)}
    return tuple((int(r["state"]), tuple(index[name] for name in r["tasks"])) for r in rows)


def write_eval_table(path: Path = EVAL_TABLE) -> None:
    rows = [{"state": i, "tasks": [CHAIN_TASK_NAMES[t] for t in tasks]} for i, tasks in _generate_eval_pairs(1000)]
    atomic_write_text(path, "[\n" + ",\n".join(json.dumps(r) for r in rows) + "\n]\n")


def _check_int(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        bound = "positive" if minimum == 1 else "non-negative"
        raise ValueError(f"{name} must be a {bound} int, got {value!r}")


def make_chains(n: int = NUM_EVAL_CHAINS, seed: int | None = None) -> list[Chain]:
    """``n`` chains of 5 tasks, each with its symbolic start state.

    ``seed=None`` gives CALVIN's ``get_sequences(n)`` exactly (n=1000 is the
    benchmark). Other ``n`` follow CALVIN too: the counts are re-split over
    the 192 states, so e.g. ``n=5`` holds the first chain of each of states
    0-4 (in shuffled order), not the first 5 of the 1000.

    An integer ``seed`` gives training chains: the same counts, the same
    distribution of draws and acceptance rule under seed-derived generators
    (batched, see ``_sample_fast``), shuffled under ``seed``, and never one
    of the 1000 evaluation (start state, tasks) pairs.
    """
    _check_int("n", n, 1)
    if seed is not None:
        _check_int("seed", seed, 0)
    pairs = _eval_pairs(int(n)) if seed is None else _train_pairs(int(n), int(seed))
    # Fresh dicts each call, so callers cannot alter the cached lists.
    return [
        Chain(
            initial_state=dict(zip(SYMBOLIC_KEYS, _START_STATE_VALUES[i])),
            tasks=tuple(CHAIN_TASK_NAMES[t] for t in tasks),
            index=k,
        )
        for k, (i, tasks) in enumerate(pairs)
    ]


if __name__ == "__main__":
    write_eval_table()
    print(f"wrote {EVAL_TABLE}")
