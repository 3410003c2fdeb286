"""Tests for envs.language's instruction sets (read from envs/data/instructions.json) and ``instruction_for``;
the encoder and its caches are tests/envs/test_language.py."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from envs import language as L

EXPECTED_TASKS = (
    "rotate_red_block_right", "rotate_red_block_left", "rotate_blue_block_right",
    "rotate_blue_block_left", "rotate_pink_block_right", "rotate_pink_block_left",
    "push_red_block_right", "push_red_block_left", "push_blue_block_right",
    "push_blue_block_left", "push_pink_block_right", "push_pink_block_left",
    "move_slider_left", "move_slider_right", "open_drawer", "close_drawer",
    "lift_red_block_table", "lift_red_block_slider", "lift_red_block_drawer",
    "lift_blue_block_table", "lift_blue_block_slider", "lift_blue_block_drawer",
    "lift_pink_block_table", "lift_pink_block_slider", "lift_pink_block_drawer",
    "place_in_slider", "place_in_drawer", "stack_block", "unstack_block",
    "turn_on_lightbulb", "turn_off_lightbulb", "turn_on_led", "turn_off_led",
    "push_into_drawer",
)

# Modules that may, later, define CALVIN_TASKS; cross-checked when present.
_CALVIN_TASK_MODULES = ("envs.tasks", "envs.calvin_tasks", "envs.calvin", "envs.calvin_env", "envs.scene")

def _norm(s: str) -> str:
    return s.strip().lower()


def _all_train():
    return [s for t in L.TASK_NAMES for s in L.TRAIN_INSTRUCTIONS[t]]


# ---------------------------------------------------------------- instruction sets

def test_task_names():
    assert L.TASK_NAMES == EXPECTED_TASKS
    assert len(set(L.TASK_NAMES)) == 34
    assert L.LANG_DIM == 384


def test_task_names_match_calvin_tasks_if_defined():
    for name in _CALVIN_TASK_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        tasks = getattr(mod, "CALVIN_TASKS", None)
        if tasks is None:
            continue
        names = list(tasks.keys()) if isinstance(tasks, dict) else [getattr(t, "name", t) for t in tasks]
        assert tuple(names) == L.TASK_NAMES, f"{name}.CALVIN_TASKS differs from envs.language.TASK_NAMES"
        return
    pytest.skip("no module defines CALVIN_TASKS yet")


def test_every_task_has_train_and_eval_instructions():
    assert set(L.TRAIN_INSTRUCTIONS) == set(L.TASK_NAMES)
    assert set(L.EVAL_INSTRUCTIONS) == set(L.TASK_NAMES)
    for task in L.TASK_NAMES:
        train = L.TRAIN_INSTRUCTIONS[task]
        assert isinstance(train, tuple)
        assert 10 <= len(train) <= 14, task
        assert all(isinstance(s, str) and s.strip() for s in train), task
        assert len({_norm(s) for s in train}) == len(train), f"duplicate paraphrase in {task}"
        ev = L.EVAL_INSTRUCTIONS[task]
        assert isinstance(ev, str) and ev.strip(), task


def test_train_and_eval_disjoint_and_no_shared_sentences():
    owner: dict[str, str] = {}
    for task in L.TASK_NAMES:
        for s in L.TRAIN_INSTRUCTIONS[task] + (L.EVAL_INSTRUCTIONS[task],):
            key = _norm(s)
            assert owner.setdefault(key, task) == task, f"{s!r} belongs to {owner[key]} and {task}"
    train = {_norm(s) for s in _all_train()}
    evals = {_norm(s) for s in L.EVAL_INSTRUCTIONS.values()}
    assert len(evals) == 34
    assert not train & evals


def test_colour_tasks_mention_their_colour():
    for task in L.TASK_NAMES:
        for colour in ("red", "blue", "pink"):
            if f"_{colour}_" in task:
                for s in L.TRAIN_INSTRUCTIONS[task] + (L.EVAL_INSTRUCTIONS[task],):
                    assert colour in s, (task, s)
                    others = {"red", "blue", "pink"} - {colour}
                    assert not any(o in s.split() for o in others), (task, s)


def test_colour_tasks_are_worded_alike_but_for_the_colour():
    # What used to be generated from per-colour templates is data now: the three colours keep parallel wording.
    for task in L.TASK_NAMES:
        if "_red_" not in task:
            continue
        red = (*L.TRAIN_INSTRUCTIONS[task], L.EVAL_INSTRUCTIONS[task])
        for colour in ("blue", "pink"):
            other = task.replace("_red_", f"_{colour}_")
            assert (*L.TRAIN_INSTRUCTIONS[other], L.EVAL_INSTRUCTIONS[other]) == tuple(
                s.replace("red", colour) for s in red), other


def test_instructions_are_read_from_the_data_file():
    import json

    table = json.loads(L.INSTRUCTIONS_FILE.read_text(encoding="utf-8"))
    assert list(table) == list(L.TASK_NAMES)
    assert {t: tuple(v["train"]) for t, v in table.items()} == L.TRAIN_INSTRUCTIONS
    assert {t: v["eval"] for t, v in table.items()} == L.EVAL_INSTRUCTIONS


# ---------------------------------------------------------------- instruction_for

def test_instruction_for_eval_and_default():
    for task in L.TASK_NAMES:
        assert L.instruction_for(task, "eval") == L.EVAL_INSTRUCTIONS[task]
        assert L.instruction_for(task) == L.TRAIN_INSTRUCTIONS[task][0]
        assert L.instruction_for(task, "train", None) == L.TRAIN_INSTRUCTIONS[task][0]


def test_instruction_for_is_deterministic_with_seeded_rng():
    def draws(seed):
        rng = np.random.default_rng(seed)
        return [L.instruction_for(t, "train", rng) for t in L.TASK_NAMES for _ in range(5)]

    a, b = draws(123), draws(123)
    assert a == b
    assert a != draws(124)
    for i, task in enumerate(L.TASK_NAMES):
        assert all(s in L.TRAIN_INSTRUCTIONS[task] for s in a[5 * i: 5 * i + 5])


def test_instruction_for_covers_all_paraphrases():
    rng = np.random.default_rng(0)
    task = "open_drawer"
    seen = {L.instruction_for(task, "train", rng) for _ in range(300)}
    assert seen == set(L.TRAIN_INSTRUCTIONS[task])


def test_instruction_for_bad_inputs():
    with pytest.raises(ValueError, match="open_the_fridge"):
        L.instruction_for("open_the_fridge")
    with pytest.raises(ValueError, match="test"):
        L.instruction_for("open_drawer", split="test")
    with pytest.raises(ValueError, match="validation"):
        L.instruction_for("open_drawer", "validation", np.random.default_rng(0))
