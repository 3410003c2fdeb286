"""SFT's ``layout_mixing``: the layout parts a task does not depend on (envs/task_parts.py) are varied, the others
kept, and the Markov expert's label indeed does not depend on the varied ones."""

from __future__ import annotations

import numpy as np
import pytest

import envs  # noqa: F401  (registers the replica)
from envs.experts.markov import SKILLS
from envs.experts.markov.view import View
from envs.scene import LAYOUT_PARTS
from envs.task_parts import TASK_LAYOUT_PARTS, task_layout_parts
from envs.tasks import CALVIN_TASKS
from tempo_sb3.demo_dataset import DemoDataset
from tempo_sb3.sft import SFTConfig, train_sft


@pytest.fixture(scope="module")
def layout_recording(tmp_path_factory):
    """Markov-expert play in scenes A and B with the layout in every frame (3 subtasks per episode)."""
    from envs import demos

    out = tmp_path_factory.mktemp("layout_demos")
    demos.record(out, ["A", "B"], episodes=2, seed=3, noise=0.3, static_resolution=16, gripper_resolution=16,
                 subtasks_per_episode=3, progress=False, expert="markov", action_reference="clamped",
                 layout_obs=True)
    return out


def test_every_task_names_known_parts():
    assert set(TASK_LAYOUT_PARTS) == set(CALVIN_TASKS)
    for task in CALVIN_TASKS:
        parts = task_layout_parts(task)
        assert parts and set(parts) <= set(LAYOUT_PARTS)
    assert task_layout_parts("turn_on_led") == ("button_top", "led")
    with pytest.raises(ValueError, match="open_the_fridge"):
        task_layout_parts("open_the_fridge")


def test_the_expert_does_not_read_the_parts_its_task_leaves_out():
    """Every task's Markov skill, driving the arm in scene A for a few steps: moving each part the task does not
    depend on to where scene D has it leaves the skill's action unchanged at every step, so what layout_mixing varies
    carries no information about the label. (The skills also read the scene's config, e.g. the button's plate for
    block paths; a task that does so lists that part.)"""
    import gymnasium as gym

    other = gym.make("CalvinReplica-D-v0", obs_mode="state", layout_obs=True)
    elsewhere = other.reset(seed=0)[0]["layout_obs"].reshape(-1, 3)
    other.close()
    env = gym.make("CalvinReplica-A-v0", obs_mode="state", layout_obs=True, action_reference="clamped")
    cfg = env.unwrapped.cfg
    for k, task in enumerate(CALVIN_TASKS):
        skill = SKILLS[task]
        free = [LAYOUT_PARTS.index(p) for p in LAYOUT_PARTS if p not in task_layout_parts(task)]
        obs, _ = env.reset(seed=0) if k == 0 else env.reset()  # the next training chain's start (cheap)
        for step in range(6):  # a pick skill's plan costs ~0.2 s a call
            layout = obs["layout_obs"].reshape(-1, 3)
            moved = layout.copy()
            moved[free] = elsewhere[free]
            action = skill(View.from_obs(obs["robot_obs"], obs["scene_obs"], layout, cfg))
            np.testing.assert_array_equal(skill(View.from_obs(obs["robot_obs"], obs["scene_obs"], moved, cfg)),
                                          action, err_msg=f"{task}, step {step}")
            obs, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            if terminated or truncated:
                obs, _ = env.reset()
    env.close()


def test_mixing_varies_only_the_parts_a_task_leaves_out(layout_recording):
    data = DemoDataset([layout_recording], "state", targets="expert", layout_obs=True, layout_mixing=True)
    recorded = data.obs["layout_obs"].copy()
    index = np.arange(len(data))
    obs, _ = data.batch(index, np.random.default_rng(1))
    np.testing.assert_array_equal(data.obs["layout_obs"], recorded)  # the dataset keeps its frames
    mixed = obs["layout_obs"].reshape(len(index), -1, 3)
    original = recorded.reshape(len(index), -1, 3)
    changed = np.zeros(len(LAYOUT_PARTS), int)
    for i in index:
        task = data.task_names[data.tasks[i]]
        for k, part in enumerate(LAYOUT_PARTS):
            if part in task_layout_parts(task):
                np.testing.assert_array_equal(mixed[i, k], original[i, k])
            else:  # where the part stood in some recorded frame
                assert (original[:, k] == mixed[i, k]).all(axis=1).any()
                changed[k] += not np.array_equal(mixed[i, k], original[i, k])
    assert changed.sum() > len(index) // 4  # two scenes: about half the varied parts come from the other one
    plain = DemoDataset([layout_recording], "state", targets="expert", layout_obs=True)
    np.testing.assert_array_equal(plain.batch(index, np.random.default_rng(1))[0]["layout_obs"], recorded)


def test_mixing_needs_the_layout(layout_recording, tmp_path):
    with pytest.raises(ValueError, match="layout_mixing"):
        DemoDataset([layout_recording], "state", targets="expert", layout_obs=False, layout_mixing=True)
    config = SFTConfig(demos=[str(layout_recording)], out=str(tmp_path / "run"), targets="expert", steps=2,
                       layout_obs=False, layout_mixing=True)
    with pytest.raises(ValueError, match="layout_mixing"):
        train_sft(config, progress=False)
    assert not (tmp_path / "run" / "sft_config.json").exists()


def test_sft_with_mixing_trains_and_exports(layout_recording, tmp_path):
    config = SFTConfig(demos=[str(layout_recording)], out=str(tmp_path / "run"), targets="expert", steps=3,
                       layout_mixing=True, batch_size=16, log_every=1, save_every=3,
                       policy_kwargs={"backbone_kwargs": {"egocentric": True}})
    summary = train_sft(config, progress=False)
    assert summary["steps"] == 3 and np.isfinite(summary["final_loss"])
