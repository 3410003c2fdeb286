"""SFT and evaluation on the real-robot replicas: the state backbone reads their 7-D scene_obs, a recording names
its env, and ``evaluate.py --env`` scores seeded trials."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import envs  # noqa: F401  (registers the ids)
from tempo_cli import evaluate
from envs import realworld_demos
from envs.realworld import INSTRUCTIONS
from tempo_sb3 import VLAPolicy
from tempo_sb3.sft import DemoDataset, SFTConfig, recording_env_id, train_sft
from envs.trials import summarize_trials
from tempo_sb3.vla.backbone import StateBackbone, scene_angle_layout


@pytest.fixture(scope="module")
def blockslide_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("blockslide")
    realworld_demos.record(out, env_id="BlockSlide-v0", demos=2, seed=0, static_resolution=16, gripper_resolution=16,
                           noise=0.3, progress=False)
    return out


def test_scene_angle_layout_by_size_and_bad_layouts():
    assert scene_angle_layout(7) == (slice(4, 7),)
    assert scene_angle_layout(24) == (slice(9, 12), slice(15, 18), slice(21, 24))
    assert scene_angle_layout(5, [[1, 3]]) == (slice(1, 3),)
    with pytest.raises(ValueError, match="9-D scene_obs"):
        scene_angle_layout(9)
    with pytest.raises(ValueError, match="do not fit a 7-D"):
        scene_angle_layout(7, [[5, 9]])


def test_state_backbone_turns_the_object_angles_into_sin_cos():
    env = gym.make("BlockSlide-v0", obs_mode="state", action_chunk=10)
    backbone = StateBackbone(env.observation_space)
    obs, _ = env.reset(seed=0)
    env.close()
    obs = {k: th.as_tensor(v)[None] for k, v in obs.items()}
    features = backbone.raw_features(obs)[0]
    # robot 14 + 3 (TCP Euler as sin and cos), scene 7 + 3 (the object's Euler as sin and cos)
    assert features.shape == (14 + 3 + 7 + 3,)
    yaw = obs["scene_obs"][0, 6]
    assert th.isclose(features[-4], th.sin(yaw)) and th.isclose(features[-1], th.cos(yaw))
    wrapped = {**obs, "scene_obs": obs["scene_obs"].clone()}
    wrapped["scene_obs"][0, 6] += 2 * np.pi  # the same pose: the same features
    assert th.allclose(backbone.raw_features(wrapped), backbone.raw_features(obs), atol=1e-5)


def test_dataset_reads_a_real_robot_recording(blockslide_recording):
    data = DemoDataset([blockslide_recording], "state", chunk=10)
    assert data.task_names == ["block_slide"] and data.n_segments == 2
    assert data.paraphrases.shape == (1, 1, 384)
    obs, actions = data.batch(np.arange(4), np.random.default_rng(0))
    assert obs["scene_obs"].shape == (4, 7) and actions.shape == (4, 10, 7)
    assert np.allclose(obs["lang"], envs.language.embed_instruction(INSTRUCTIONS["block_slide"]))


def test_recording_names_its_env_and_mixed_envs_are_refused(blockslide_recording, recording, tmp_path):
    assert recording_env_id([blockslide_recording]) == "BlockSlide-v0"
    assert recording_env_id([recording]) == "CalvinReplica-D-v0"
    with pytest.raises(ValueError, match="different envs"):
        recording_env_id([blockslide_recording, recording])
    with pytest.raises(ValueError, match="no manifest"):
        recording_env_id([tmp_path / "nothing"])


def test_sft_on_blockslide_builds_a_policy_for_its_chunk_env(blockslide_recording, tmp_path):
    summary = train_sft(SFTConfig(demos=[str(blockslide_recording)], out=str(tmp_path / "sft"), steps=5, batch_size=8,
                                  save_every=5, threads=1, policy_kwargs=dict(latent_dim=8, backbone_kwargs=dict(
                                      token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8))),
                        progress=False)
    assert summary["env"] == "BlockSlide-v0" and summary["steps"] == 5
    policy = VLAPolicy.load(summary["policy"], device="cpu")
    env = gym.make("BlockSlide-v0", obs_mode="state", action_chunk=10)
    assert policy.observation_space == env.observation_space and policy.action_space == env.action_space
    env.close()


def test_trials_summary_on_hand_made_results():
    rows = [dict(seed=0, success=True, steps=100, start_opening=0.15, narrow=False),
            dict(seed=1, success=False, steps=360, start_opening=0.05, narrow=True),
            dict(seed=2, success=True, steps=200, start_opening=0.03, narrow=True),
            dict(seed=3, success=False, steps=360, start_opening=0.19, narrow=False)]
    s = summarize_trials(rows)
    assert s["trials"] == 4 and s["summed_reward"] == 2 and s["success_rate"] == 0.5
    assert s["narrow"] == 2 and s["success_narrow"] == 0.5 and s["success_wide"] == 0.5 and s["mean_steps"] == 150
    with pytest.raises(ValueError):
        summarize_trials([])


def test_evaluate_trials_is_seeded_and_refuses_a_calvin_model(blockslide_recording, tmp_path, tiny_sft_policy):
    train_sft(SFTConfig(demos=[str(blockslide_recording)], out=str(tmp_path / "sft"), steps=2, batch_size=8,
                        threads=1, policy_kwargs=dict(latent_dim=8, backbone_kwargs=dict(
                            token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8))), progress=False)
    outputs = []
    for name in ("a", "b"):
        path = tmp_path / f"{name}.json"
        argv = ["--env", "BlockSlide-v0", "--model", str(tmp_path / "sft" / "policy.pt"), "--trials", "2",
                "--first-seed", "5", "--no-progress", "--json", str(path)]
        assert evaluate.main(argv) == 0
        outputs.append(json.loads(path.read_text()))
    first, second = outputs
    assert first["trials"] == 2 and [r["seed"] for r in first["results"]] == [5, 6]
    assert first["results"] == second["results"]
    assert first["summed_reward"] == sum(r["success"] for r in first["results"])
    # a policy made for CALVIN's observations: one clear error, exit code 2
    assert evaluate.main(["--env", "BlockSlide-v0", "--model", str(tiny_sft_policy), "--trials", "1",
                          "--no-progress"]) == 2
