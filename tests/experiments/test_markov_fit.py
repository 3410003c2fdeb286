"""experiments/markov_fit.py: the commanded target rebuilt from a recording is the env's own."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from conftest import load_experiment
from envs.experts import ScriptedExpert


@pytest.fixture(scope="module")
def script():
    return load_experiment("markov_fit")


def test_rebuilt_targets_follow_the_env_through_a_reset_and_the_expert(script):
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", chains="eval")
    expert = ScriptedExpert(env)
    obs, _ = env.reset(options={"chain": 0})
    expert.reset()
    robot_obs, actions, true_positions, true_eulers = [], [], [], []
    for _ in range(60):
        robot = env.unwrapped.robot
        true_positions.append(robot.target_pos.copy()), true_eulers.append(robot.target_orn.copy())
        jitter = np.random.default_rng(len(actions)).normal(0, 0.3, 7) * np.r_[np.ones(6), 0]  # as the recorder's
        action = np.clip(expert(obs) + jitter, -1, 1)
        robot_obs.append(obs["robot_obs"]), actions.append(action.astype(np.float32))
        obs, *_ = env.step(actions[-1])
    env.close()
    positions, eulers = script.commanded_targets(np.array(robot_obs), np.array(actions))
    np.testing.assert_allclose(positions, np.array(true_positions), atol=1e-5)
    np.testing.assert_allclose(eulers, np.array(true_eulers), atol=1e-5)
    assert np.linalg.norm(positions - np.array(robot_obs)[:, :3], axis=1).max() > 0.005  # the target did run ahead


def test_targets_stop_at_the_workspace_wall(script):
    from envs.robot import WORKSPACE_HIGH

    start = np.zeros((1, 15), np.float32)
    start[0, :3] = WORKSPACE_HIGH - [0, 0, 0.01]
    up = np.tile(np.array([0, 0, 1, 0, 0, 0, 1], np.float32), (4, 1))
    positions, _ = script.commanded_targets(np.repeat(start, 4, axis=0), up)
    np.testing.assert_allclose(positions[:, 2], [WORKSPACE_HIGH[2] - 0.01] + [WORKSPACE_HIGH[2]] * 3, atol=1e-6)


def test_history_holds_the_actions_before_each_frame(script, recording):
    from tempo_sb3.recordings import load_shard, read_manifest

    data = script.frames([recording])
    assert data["history"].shape == (len(data["action"]), 7 * script.HISTORY)
    entry = read_manifest(recording)["shards"][0]
    shard = load_shard(Path(recording) / entry["file"])
    seg = next(s for s in shard["segments"] if s["success"])
    t = next(t for t in range(seg["start"] + script.HISTORY, seg["end"]) if not shard["perturbed"][t])
    row = int(np.flatnonzero((data["action"] == shard["rel_actions"][t]).all(1)
                             & (data["observed"][:, :15] == shard["robot_obs"][t]).all(1))[0])
    np.testing.assert_array_equal(data["history"][row].reshape(script.HISTORY, 7),
                                  shard["rel_actions"][t - script.HISTORY:t])


def test_a_markov_recording_is_fitted_on_the_experts_labels_of_every_frame(script, tmp_path):
    """Where a recording holds ``expert_actions``, the perturbed frames count too, with the expert's label as target."""
    from envs import demos
    from tempo_sb3.recordings import iter_segments

    out = tmp_path / "markov"
    demos.record(out, ["D"], episodes=1, seed=2, noise=1.0, static_resolution=32, gripper_resolution=32,
                 subtasks_per_episode=3, progress=False, expert="markov", layout_obs=True)
    segments = [s for s in iter_segments(out) if s["success"]]
    assert segments and any(s["perturbed"].any() for s in segments)
    data = script.frames([out])
    labels = np.concatenate([s["expert_actions"] for s in segments])
    assert len(data["action"]) == len(labels)
    np.testing.assert_array_equal(data["action"], labels)
    assert data["observed"].shape[1] == 15 + 24 + 18 + len(script.TASKS)  # layout_obs among the inputs


def test_training_scores_score_the_models_own_frames(script, recording, capsys):
    """Fitted and scored on the same recording, each model's training-frame row repeats its held-out row (the same
    frames, up to order), one per input set."""
    assert script.main(["--train", str(recording), "--test", str(recording), "--steps", "3",
                        "--training-scores"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "(" in line and "│" in line]
    held_out = [line for line in lines if "own training frames" not in line]
    own = [line for line in lines if "own training frames" in line]
    assert len(own) == len(held_out) >= 2
    for a, b in zip(held_out, own):
        assert a.split("│")[2:] == b.split("│")[2:]
