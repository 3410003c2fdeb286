"""CALVIN's symbolic scene state and its task transition table.

One job: which of the 34 subtasks can be done in a symbolic state, and the state it leads to. The rules follow
``calvin_models/calvin_agent/evaluation/multistep_sequences.py`` in the public CALVIN evaluation code
(mees/calvin): the task order and the transition table that ``check_sequence`` applies. The chain generator that
draws tasks through this table is envs/chains.py; the physical scene of a start state is envs/start_states.py.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from types import MappingProxyType
from typing import NamedTuple

from envs.tasks import CALVIN_TASKS

__all__ = [
    "CHAIN_TASK_NAMES",
    "SYMBOLIC_KEYS",
    "TRANSITIONS",
    "Branch",
    "apply_task",
]

# Order of CALVIN's ``tasks`` dict in multistep_sequences.py: np.random.choice draws from it, so the order is part
# of what makes the evaluation chains reproducible. It is the task file's order too (tests/envs/test_chains.py checks).
CHAIN_TASK_NAMES: tuple[str, ...] = CALVIN_TASKS

_COLORS = ("red", "blue", "pink")

SYMBOLIC_KEYS = ("led", "lightbulb", "slider", "drawer", "red_block", "blue_block", "pink_block", "grasped")


class Branch(NamedTuple):
    """One way a task can apply: every ``condition`` entry must hold (a frozenset
    means "any of"), then ``effect`` overwrites those keys."""

    condition: Mapping[str, object]
    effect: Mapping[str, object]


def _br(condition: dict, effect: dict) -> Branch:
    return Branch(MappingProxyType(condition), MappingProxyType(effect))


def _blk(color: str) -> str:
    return f"{color}_block"


_IN_SLIDER = frozenset({"slider_left", "slider_right"})
# The slider door covers one compartment: at "right" the left one is open and
# vice versa, so a block is reachable only in the uncovered compartment.
_OPEN_COMPARTMENT = {"right": "slider_left", "left": "slider_right"}


def _build_table() -> dict[str, tuple[Branch, ...]]:
    t: dict[str, tuple[Branch, ...]] = {}
    for verb in ("rotate", "push"):
        for c in _COLORS:
            for side in ("right", "left"):
                t[f"{verb}_{c}_block_{side}"] = (_br({_blk(c): "table", "grasped": 0}, {_blk(c): "table"}),)
    t["move_slider_left"] = (_br({"slider": "right", "grasped": 0}, {"slider": "left"}),)
    t["move_slider_right"] = (_br({"slider": "left", "grasped": 0}, {"slider": "right"}),)
    t["open_drawer"] = (_br({"drawer": "closed", "grasped": 0}, {"drawer": "open"}),)
    t["close_drawer"] = (_br({"drawer": "open", "grasped": 0}, {"drawer": "closed"}),)
    def lifted(c: str) -> dict:
        return {_blk(c): "grasped", "grasped": 1}

    for c in _COLORS:
        t[f"lift_{c}_block_table"] = (_br({_blk(c): "table", "grasped": 0}, lifted(c)),)
        t[f"lift_{c}_block_slider"] = tuple(
            _br({_blk(c): slot, "slider": door, "grasped": 0}, lifted(c)) for door, slot in _OPEN_COMPARTMENT.items()
        )
        t[f"lift_{c}_block_drawer"] = (_br({_blk(c): "drawer", "drawer": "open", "grasped": 0}, lifted(c)),)
    t["place_in_slider"] = tuple(
        _br({_blk(c): "grasped", "slider": door, "grasped": 1}, {_blk(c): f"slider_{door}", "grasped": 0})
        for c in _COLORS
        for door in ("right", "left")
    )
    t["place_in_drawer"] = tuple(
        _br({_blk(c): "grasped", "drawer": "open", "grasped": 1}, {_blk(c): "drawer", "grasped": 0}) for c in _COLORS
    )
    # Ordered (top, bottom) pairs; with two blocks on the table two branches
    # match, and CALVIN then rejects the step as ambiguous.
    pairs = list(itertools.permutations(_COLORS, 2))
    t["stack_block"] = tuple(
        _br(
            {_blk(top): "grasped", _blk(bottom): "table", "grasped": 1},
            {_blk(top): "stacked_top", _blk(bottom): "stacked_bottom", "grasped": 0},
        )
        for top, bottom in pairs
    )
    t["unstack_block"] = tuple(
        _br(
            {_blk(top): "stacked_top", _blk(bottom): "stacked_bottom", "grasped": 0},
            {_blk(top): "table", _blk(bottom): "table"},
        )
        for top, bottom in pairs
    )
    for light in ("lightbulb", "led"):
        t[f"turn_on_{light}"] = (_br({light: 0, "grasped": 0}, {light: 1}),)
        t[f"turn_off_{light}"] = (_br({light: 1, "grasped": 0}, {light: 0}),)
    t["push_into_drawer"] = tuple(
        _br(
            {
                _blk(c): "table",
                **{_blk(o): _IN_SLIDER for o in _COLORS if o != c},
                "drawer": "open",
                "grasped": 0,
            },
            {_blk(c): "drawer", "grasped": 0},
        )
        for c in _COLORS
    )
    assert set(t) == set(CHAIN_TASK_NAMES), sorted(set(t) ^ set(CHAIN_TASK_NAMES))
    return {name: t[name] for name in CHAIN_TASK_NAMES}


TRANSITIONS: Mapping[str, tuple[Branch, ...]] = MappingProxyType(_build_table())


def _holds(state: Mapping, condition: Mapping) -> bool:
    for key, want in condition.items():
        have = state[key]
        if not (have in want if isinstance(want, frozenset) else have == want):
            return False
    return True


def apply_task(state: Mapping, task: str) -> dict | None:
    """The symbolic state after ``task``, or None if it cannot be done.

    As in CALVIN's ``check_sequence``, a task is done only when exactly one of
    its branches matches; zero (precondition fails) or several (ambiguous, e.g.
    stack_block with two free blocks on the table) give None.
    """
    try:
        branches = TRANSITIONS[task]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {task!r}") from None
    matches = [b for b in branches if _holds(state, b.condition)]
    if len(matches) != 1:
        return None
    nxt = dict(state)
    nxt.update(matches[0].effect)
    return nxt
