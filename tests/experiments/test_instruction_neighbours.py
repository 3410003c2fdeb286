"""experiments/instruction_neighbours.py: which held-out instructions sit nearest another task's paraphrases."""

from __future__ import annotations

import pytest

from conftest import load_experiment
from envs.language import EVAL_INSTRUCTIONS, TRAIN_INSTRUCTIONS


@pytest.fixture(scope="module")
def script():
    return load_experiment("instruction_neighbours")


def test_a_held_out_instruction_worded_as_another_task_lands_on_it(script, monkeypatch):
    held_out = dict(EVAL_INSTRUCTIONS)
    held_out["open_drawer"] = TRAIN_INSTRUCTIONS["close_drawer"][2]  # worded exactly as a close_drawer paraphrase
    held_out["turn_on_led"] = TRAIN_INSTRUCTIONS["turn_on_led"][1]  # worded as one of its own
    monkeypatch.setattr(script, "EVAL_INSTRUCTIONS", held_out)
    rows = {r["task"]: r for r in script.nearest_training_tasks()}
    assert rows["open_drawer"]["nearest_task"] == "close_drawer"
    assert rows["open_drawer"]["nearest_cosine"] == pytest.approx(1.0, abs=1e-5)
    assert rows["open_drawer"]["own_cosine"] < 1 - 1e-3
    assert rows["turn_on_led"]["nearest_task"] == "turn_on_led"
    assert rows["turn_on_led"]["own_cosine"] == pytest.approx(1.0, abs=1e-5)
    assert len(rows) == len(TRAIN_INSTRUCTIONS)


def test_leave_one_out_counts_a_paraphrase_only_when_its_own_task_is_nearest(script, monkeypatch):
    # two tasks, two paraphrases each; open_drawer's second paraphrase is worded as close_drawer's first
    table = {"open_drawer": ("open the drawer", TRAIN_INSTRUCTIONS["close_drawer"][0]),
             "close_drawer": (TRAIN_INSTRUCTIONS["close_drawer"][0], "close the drawer")}
    monkeypatch.setattr(script, "TRAIN_INSTRUCTIONS", table)
    hits = script.leave_one_out()
    assert hits["paraphrases"] == 4
    # left out, open_drawer's copy of a close_drawer sentence lands on close_drawer, and that sentence, left out of
    # close_drawer, lands on its copy in open_drawer: at most two of the four are right by nearest paraphrase
    assert hits["nearest paraphrase"] <= 2
