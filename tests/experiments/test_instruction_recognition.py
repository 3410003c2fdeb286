"""experiments/instruction_recognition.py: which task a policy's bottleneck recognises in each held-out instruction."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the env ids)
from conftest import load_experiment
from envs.language import EVAL_INSTRUCTIONS, TRAIN_INSTRUCTIONS, embed_instruction
from tempo_sb3.policies import VLAPolicy

TASKS = sorted(TRAIN_INSTRUCTIONS)


@pytest.fixture(scope="module")
def script():
    return load_experiment("instruction_recognition")


def _policy(**backbone):
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)
    policy = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8, expert_kwargs=dict(width=8),
                       backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1, **backbone))
    env.close()
    return policy


def test_a_held_out_instruction_worded_as_its_own_paraphrase_is_recognised(script, monkeypatch):
    policy = _policy(instruction_classes=TASKS)
    policy.backbone.instruction_bottleneck.set_prototypes(
        {t: np.stack([embed_instruction(s) for s in TRAIN_INSTRUCTIONS[t]]) for t in TASKS})
    held_out = dict(EVAL_INSTRUCTIONS)
    held_out["open_drawer"] = TRAIN_INSTRUCTIONS["close_drawer"][0]  # worded as another task
    held_out["turn_on_led"] = TRAIN_INSTRUCTIONS["turn_on_led"][3]  # worded as its own
    monkeypatch.setattr(script, "EVAL_INSTRUCTIONS", held_out)
    result = script.recognition(policy)
    rows = {r["task"]: r for r in result["tasks"]}
    assert rows["open_drawer"]["recognised_as"] == "close_drawer"
    assert rows["turn_on_led"]["recognised_as"] == "turn_on_led"
    assert result["held_out_total"] == len(TASKS) == 34 and result["training_total"] == 408
    assert result["held_out_recognised"] == sum(r["recognised_as"] == r["task"] for r in rows.values()) < 34


def test_a_policy_without_the_bottleneck_is_a_clear_error(script, tmp_path, capsys):
    path = tmp_path / "policy.pt"
    _policy().save(str(path))
    assert script.main(["--model", str(path)]) == 2
    assert "without a task bottleneck" in capsys.readouterr().err
