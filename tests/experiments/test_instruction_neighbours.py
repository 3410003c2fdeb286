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
