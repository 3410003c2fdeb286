"""The Markov expert (envs/experts/markov): each action a function of the observation and the task, and the
recorder's frame-by-frame labels (``expert_actions``), also under true DAgger."""

from __future__ import annotations

import functools
import json

import gymnasium as gym
import numpy as np
import pytest

from envs import demos
from envs.calvin import CalvinReplicaEnv
from envs.chains import make_chains
from envs.experts.markov import SKILLS, MarkovExpert
from envs.experts.markov.view import View
from tempo_sb3 import recordings


@functools.lru_cache(maxsize=None)
def _first_task_starts() -> dict:
    """A training chain's start state for each task that opens one (the tasks that need a held block never do)."""
    starts = {}
    for seed in range(3):
        for chain in make_chains(1920, seed=seed):
            starts.setdefault(chain.tasks[0], chain.initial_state)
    return starts


def _start(task: str):
    return _first_task_starts().get(task)


TASKS_WITH_STARTS = [t for t in sorted(SKILLS) if _start(t) is not None]


@pytest.fixture(scope="module")
def two_envs():
    made = [CalvinReplicaEnv(obs_mode="state", layout_obs=True, action_reference="clamped") for _ in range(2)]
    for env in made:
        env.reset(seed=0)
    yield made
    for env in made:
        env.close()


@pytest.mark.parametrize("task", TASKS_WITH_STARTS)
def test_the_same_observation_gives_the_same_action_from_a_fresh_expert(two_envs, task):
    """Frames of a perturbed run, asked again of a new expert on another env in another physical state: the same
    actions, so nothing but the observation (and the task) decides them."""
    env, other = two_envs
    env._set_physical_state(_start(task))
    obs, _ = env.start_task(task)
    rng = np.random.default_rng(0)
    expert, frames = MarkovExpert(env), []
    for step in range(60):
        action = expert(obs)
        frames.append((obs, action))
        executed = action if step % 15 > 4 else np.clip(action + np.r_[rng.normal(0, 0.6, 6), 0], -1, 1)
        obs, _, terminated, _, _ = env.step(executed.astype(np.float32))
        if terminated:
            break
    other.reset()  # another chain's start: other blocks, other joints
    other.start_task(task)
    fresh = MarkovExpert(other)
    for obs, action in frames[::-1]:  # backwards, so an expert that kept any state would see it out of order
        np.testing.assert_array_equal(fresh(obs), action)


def test_actions_are_valid_and_depend_on_the_observation(two_envs):
    env, _ = two_envs
    env._set_physical_state(_start("open_drawer"))
    obs, _ = env.start_task("open_drawer")
    expert = MarkovExpert(env)
    action = expert(obs)
    assert action.shape == (7,) and action.dtype == np.float32 and np.abs(action).max() <= 1
    moved = {**obs, "robot_obs": obs["robot_obs"] + np.r_[0.05, 0, 0, np.zeros(12)].astype(np.float32)}
    assert not np.array_equal(expert(moved), action)  # the TCP 5 cm elsewhere: another move


def test_view_reads_the_observation_fields(two_envs):
    env, _ = two_envs
    env.reset()
    obs = env._observation(render=False)
    view = View.from_obs(obs["robot_obs"], obs["scene_obs"], obs["layout_obs"], env.cfg)
    np.testing.assert_allclose(view.tcp, env.robot.tcp_pose()[0], atol=1e-6)
    assert view.drawer == pytest.approx(env.table.articulation()["base__drawer"], abs=1e-6)
    np.testing.assert_allclose(view.parts["drawer_handle"], env.table.part_position("drawer_handle"), atol=1e-6)
    np.testing.assert_allclose(view.blocks["red"][0], obs["scene_obs"][6:9])


class ScriptedPolicy:
    """A fixed driving policy with SB3's ``predict`` (what the recorder's ``PolicyDriver`` asks of a policy): one
    chunk of ten steps that sways the hand sideways, whatever it sees."""

    def __init__(self):
        self.observation_space = gym.spaces.Dict({
            "robot_obs": gym.spaces.Box(-np.inf, np.inf, (15,), np.float32),
            "scene_obs": gym.spaces.Box(-np.inf, np.inf, (24,), np.float32)})

    def predict(self, obs, deterministic=True):
        phase = np.sign(obs["robot_obs"][0] + 1e-3)
        chunk = np.tile(np.array([-0.4 * phase, 0.3, 0, 0, 0, 0, 1], np.float32), (10, 1))
        return chunk, None


@pytest.fixture(scope="module")
def dagger_recording(tmp_path_factory):
    """One DAgger episode of one subtask, driven whole by ``ScriptedPolicy``, labelled by the Markov expert."""
    root = tmp_path_factory.mktemp("dagger")
    demos.record(root / "rec", ["D"], episodes=1, seed=1, noise=0.0, static_resolution=32, gripper_resolution=32,
                 subtasks_per_episode=1, progress=False, expert="markov", action_reference="clamped",
                 layout_obs=True, dagger=True, perturb_policy=_policy_file(root), perturb_probability=1.0,
                 load_policy=lambda path: ScriptedPolicy())
    return root / "rec"


def test_dagger_records_the_policy_and_labels_every_visited_frame(dagger_recording):
    """True DAgger: the policy drives whole segments; each frame's ``expert_actions`` is the Markov expert's action
    for that very frame (recomputed from the stored observation), and the executed actions are the policy's."""
    out = dagger_recording
    config = json.loads((out / "manifest.json").read_text())["config"]
    assert config["dagger"] and config["expert"] == "markov" and config["action_reference"] == "clamped"
    segment = next(recordings.iter_segments(out))
    assert segment["perturbed"].all()  # every frame driven by the policy
    env = CalvinReplicaEnv(obs_mode="state", layout_obs=True, action_reference="clamped")
    env.reset(seed=0)
    env.start_task(segment["task"])
    expert = MarkovExpert(env)
    for t in range(len(segment["rel_actions"])):
        frame = {k: segment[k][t] for k in ("robot_obs", "scene_obs", "layout_obs")}
        np.testing.assert_array_equal(segment["expert_actions"][t], expert(frame), err_msg=f"frame {t}")
    sway = np.abs(segment["rel_actions"][:, 0])
    np.testing.assert_allclose(sway, 0.4, atol=1e-6)  # what ran is the policy's chunk, not the expert's
    env.close()


def _policy_file(tmp_path):
    path = tmp_path / "policy.bin"
    path.write_bytes(b"a driving policy")  # the recorder hashes the file into its config; the loader is ours
    return path


def test_markov_recording_labels_equal_the_executed_actions_where_unperturbed(tmp_path):
    out = tmp_path / "play"
    demos.record(out, ["D"], episodes=2, seed=2, noise=1.0, static_resolution=32, gripper_resolution=32,
                 subtasks_per_episode=4, progress=False, expert="markov", layout_obs=True)
    shards = [recordings.load_shard(path) for path in sorted(out.glob("shard_*.npz"))]
    shard = {key: np.concatenate([s[key] for s in shards]) for key in ("perturbed", "expert_actions", "rel_actions",
                                                                        "layout_obs")}
    free = ~shard["perturbed"]
    assert free.any() and shard["perturbed"].any()
    np.testing.assert_array_equal(shard["expert_actions"][free], shard["rel_actions"][free])
    assert not np.array_equal(shard["expert_actions"][~free], shard["rel_actions"][~free])
    assert shard["layout_obs"].shape == (len(free), 18)


def test_dagger_needs_the_markov_expert_and_a_policy(tmp_path):
    with pytest.raises(ValueError, match="dagger"):
        demos.record(tmp_path / "a", ["D"], episodes=1, dagger=True, progress=False)
    with pytest.raises(ValueError, match="expert="):
        demos.record(tmp_path / "b", ["D"], episodes=1, expert="oracle", progress=False)
    assert not (tmp_path / "a" / "manifest.json").exists()


def test_sft_trains_toward_the_expert_labels_of_a_dagger_recording(dagger_recording):
    """targets="expert": every frame of every segment (the policy drove them all, and some failed) is a sample, and
    its target chunk is the expert's labels; targets="executed" finds no unperturbed frame there."""
    from tempo_sb3.sft import DemoDataset

    out = dagger_recording
    segment = next(recordings.iter_segments(out))
    dataset = DemoDataset([out], "state", chunk=10, targets="expert")
    n = len(segment["expert_actions"])
    usable = n if segment["success"] else n - 9
    np.testing.assert_array_equal(dataset.actions[0], segment["expert_actions"][:10])
    np.testing.assert_array_equal(dataset.obs["robot_obs"][:usable], segment["robot_obs"][:usable])
    with pytest.raises(ValueError, match="no successful demonstration frames|no labelled"):
        DemoDataset([out], "state", chunk=10, targets="executed")
    with pytest.raises(ValueError, match="targets"):
        DemoDataset([out], "state", chunk=10, targets="labels")
