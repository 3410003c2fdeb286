"""The chained env and the chunk env: checkers, episodes, determinism, physical sanity, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs.calvin import EP_LEN


def make(scene="D", **kwargs):
    return gym.make(f"CalvinReplica-{scene}-v0", **kwargs)


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_checkers_pass_for_every_id(env_id):
    from envs.calvin import make_calvin_env

    scene = gym.spec(env_id).kwargs["scene"]
    for kwargs in (dict(obs_mode="state"), dict(obs_mode="state", action_chunk=10), dict(action_chunk=10)):
        raw = make_calvin_env(scene=scene, **kwargs)  # gymnasium's checker wants the env without gym.make's wrappers
        gym_check_env(raw, skip_render_check=True)
        raw.close()
        env = gym.make(env_id, **kwargs)
        sb3_check_env(env, warn=False)
        env.close()


def test_spaces():
    env = make(action_chunk=10, static_resolution=32, gripper_resolution=24)
    assert env.action_space.shape == (10, 7)
    assert float(env.action_space.low.min()) == -1.0 and float(env.action_space.high.max()) == 1.0
    space = env.observation_space
    assert space["rgb_static"].shape == (32, 32, 3) and space["rgb_static"].dtype == np.uint8
    assert space["rgb_gripper"].shape == (24, 24, 3)
    assert space["robot_obs"].shape == (15,) and space["scene_obs"].shape == (24,) and space["lang"].shape == (384,)
    state_env = make(obs_mode="state")
    assert set(state_env.observation_space.spaces) == {"robot_obs", "scene_obs", "lang"}
    assert state_env.action_space.shape == (7,)
    env.close(), state_env.close()


def test_eval_chain_reset_matches_the_chain_and_its_start_state():
    env = make(obs_mode="state")
    chain = envs.make_chains(1000)[3]
    obs, info = env.reset(options={"chain": 3})
    assert info["chain_id"] == 3 and info["subtask_index"] == 0 and info["task"] == chain.tasks[0]
    assert info["chain_split"] == "eval"
    from envs.language import EVAL_INSTRUCTIONS, embed_instruction

    assert info["instruction"] == EVAL_INSTRUCTIONS[chain.tasks[0]]
    np.testing.assert_allclose(obs["lang"], embed_instruction(info["instruction"]), atol=1e-6)
    scene = obs["scene_obs"]
    state = chain.initial_state
    assert (scene[1] > 0.2) == (state["drawer"] == "open")
    assert (scene[0] > 0.2) == (state["slider"] == "left")
    assert scene[4] == state["lightbulb"] and scene[5] == state["led"]
    np.testing.assert_allclose(obs["robot_obs"][:3], (0.02586889, -0.2313129, 0.5712808), atol=0.01)
    env.close()


def test_home_tcp_pose_is_calvins():
    env = make(obs_mode="state")
    obs, _ = env.reset(options={"chain": 0})
    np.testing.assert_allclose(obs["robot_obs"][:3], (0.02586889, -0.2313129, 0.5712808), atol=0.01)
    diff = (obs["robot_obs"][3:6] - np.array((3.09045411, -0.02908596, 1.50013585)) + np.pi) % (2 * np.pi) - np.pi
    assert np.all(np.abs(diff) < 0.05)
    env.close()


def test_truncation_after_360_control_steps_and_next_chain():
    env = make(obs_mode="state", action_chunk=10)
    env.reset(options={"chain": 0})
    zero = np.zeros((10, 7), np.float32)
    zero[:, 6] = 1.0
    for i in range(EP_LEN // 10):
        _, reward, terminated, truncated, info = env.step(zero)
        assert reward == 0.0 and not terminated
        assert truncated == (i == EP_LEN // 10 - 1)
    assert info["steps"] == EP_LEN
    _, info = env.reset()  # failure: the next chain starts, at its first subtask
    assert info["subtask_index"] == 0
    env.close()


def test_success_terminates_and_the_chain_continues():
    """Drive a chain whose first task is a door move by writing the joint directly, then step once."""
    env = make(obs_mode="state")
    chains = envs.make_chains(1000)
    k = next(i for i, c in enumerate(chains) if c.tasks[0] == "open_drawer")
    env.reset(options={"chain": k})
    base = env.unwrapped
    base.p.resetJointState(base.table.uid, base.table.joints["base__drawer"], 0.2)
    obs, reward, terminated, truncated, info = env.step(np.zeros(7, np.float32))
    assert terminated and reward == 1.0 and not truncated and info["is_success"]
    _, info = env.reset()
    assert info["chain_id"] == k and info["subtask_index"] == 1 and info["task"] == chains[k].tasks[1]
    env.close()


def test_same_seed_same_observations():
    def rollout(seed):
        env = make(action_chunk=10, static_resolution=32, gripper_resolution=32)
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        frames = [obs]
        for _ in range(5):
            obs, *_ = env.step(env.action_space.sample())
            frames.append(obs)
        env.close()
        return info, frames

    info_a, a = rollout(7)
    info_b, b = rollout(7)
    assert info_a == info_b
    for x, y in zip(a, b):
        for key in x:
            np.testing.assert_array_equal(x[key], y[key])
    _, c = rollout(8)
    assert any(not np.array_equal(x["scene_obs"], y["scene_obs"]) for x, y in zip(a, c))


def test_eval_chains_can_say_their_tasks_in_training_words():
    from envs.language import TRAIN_INSTRUCTIONS, embed_instruction

    env = make(obs_mode="state", instructions="train")
    chain = envs.make_chains(1000)[3]
    obs, info = env.reset(options={"chain": 3})
    assert info["chain_split"] == "eval" and info["task"] == chain.tasks[0]
    assert info["instruction"] == TRAIN_INSTRUCTIONS[chain.tasks[0]][0]
    np.testing.assert_allclose(obs["lang"], embed_instruction(info["instruction"]), atol=1e-6)
    env.close()
    with pytest.raises(ValueError, match="instructions='heldout'"):
        make(obs_mode="state", instructions="heldout")


def test_training_chains_are_not_evaluation_chains():
    env = make(obs_mode="state")
    eval_pairs = {(tuple(c.initial_state.items()), c.tasks) for c in envs.make_chains(1000)}
    env.reset(seed=0)
    for _ in range(5):
        chain = env.unwrapped.chain
        assert (tuple(chain.initial_state.items()), chain.tasks) not in eval_pairs
        assert env.unwrapped._split == "train"
        env.reset()
    env.close()


def test_validation_chains_are_the_training_generators_under_their_seed():
    env = make(obs_mode="state", validation_seed=5)
    validation = envs.make_chains(1000, seed=5)
    _, info = env.reset(options={"chain": 7})
    assert env.unwrapped.chain == validation[7] and info["task"] == validation[7].tasks[0]
    assert info["chain_split"] == "eval"  # CALVIN's protocol and held-out words, on other chains
    calvin = {(tuple(c.initial_state.items()), c.tasks) for c in envs.make_chains(1000)}
    assert not calvin & {(tuple(c.initial_state.items()), c.tasks) for c in validation}
    env.close()


@pytest.mark.parametrize("scene", envs.SCENE_NAMES)
def test_random_chunks_stay_physical(scene):
    """No NaN, nothing through the floor or launched away, doors and switch inside their joint ranges.

    A block may leave the table top: uniform random chunks sweep the arm across the table and can push a block
    over the front edge, which is 3 cm from CALVIN's spawn area (and must stay open: push_into_drawer pushes
    blocks over it into the drawer). It then lies on the floor in front of the table, inside the play area below.
    """
    env = make(scene, obs_mode="state", action_chunk=10)
    env.reset(seed=11)
    env.action_space.seed(11)
    cfg = env.unwrapped.cfg
    for _ in range(100):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        robot, scene_obs = obs["robot_obs"], obs["scene_obs"]
        assert np.all(np.isfinite(robot)) and np.all(np.isfinite(scene_obs))
        for k in range(3):
            x, y, z = scene_obs[6 + 6 * k: 9 + 6 * k]
            assert -0.6 < x < 0.6 and -0.6 < y < 0.25 and -0.001 < z < 1.0, (scene, k, (x, y, z))
        assert -0.005 <= scene_obs[0] <= cfg.slide_max + 0.005 and -0.005 <= scene_obs[1] <= 0.225
        assert -0.005 <= scene_obs[3] <= 0.093
        if terminated or truncated:
            env.reset()
    env.close()


def test_chunk_renders_once_per_chunk(monkeypatch):
    env = make(action_chunk=10, static_resolution=32, gripper_resolution=32)
    env.reset(options={"chain": 0})
    base = env.unwrapped
    calls = []
    original = base.render_static
    monkeypatch.setattr(base, "render_static", lambda: calls.append(1) or original())
    env.step(np.zeros((10, 7), np.float32))
    assert len(calls) == 1
    env.close()


@pytest.mark.parametrize(
    "action, match",
    [
        (np.zeros(6, np.float32), "shape"),
        (np.zeros((10, 7), np.float32), "shape"),
        (np.array(["a"] * 7), "dtype"),
        (np.array([np.nan, 0, 0, 0, 0, 0, 1], np.float32), "NaN"),
        (np.array([np.inf, 0, 0, 0, 0, 0, 1], np.float32), "NaN or infinite"),
    ],
)
def test_bad_actions_raise_and_env_stays_usable(action, match):
    env = make(obs_mode="state")
    env.reset(options={"chain": 0})
    before = env.unwrapped.robot.observation()
    with pytest.raises(ValueError, match=match):
        env.unwrapped.step(action)
    np.testing.assert_array_equal(env.unwrapped.robot.observation(), before)
    obs, *_ = env.step(np.zeros(7, np.float32))
    assert np.all(np.isfinite(obs["robot_obs"]))
    env.close()


def test_bad_chunk_action_raises():
    env = make(obs_mode="state", action_chunk=10)
    env.reset(options={"chain": 0})
    with pytest.raises(ValueError, match="shape"):
        env.unwrapped  # noqa: B018  (the chunk wrapper validates before anything moves)
        env.env.step(np.zeros((9, 7), np.float32))
    env.step(np.zeros((10, 7), np.float32))
    env.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(scene="E"), "unknown scene 'E'"),
        (dict(obs_mode="depth"), "obs_mode='depth'"),
        (dict(action_mode="joint"), "action_mode='joint'"),
        (dict(static_resolution=8), "static_resolution=8"),
        (dict(gripper_resolution=4096), "gripper_resolution=4096"),
        (dict(static_resolution=64.5), "static_resolution=64.5"),
        (dict(action_chunk=0), "action_chunk=0"),
        (dict(chains="test"), "chains='test'"),
        (dict(validation_seed=-1), "validation_seed=-1"),
        (dict(validation_seed="0"), "validation_seed='0'"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    from envs.calvin import make_calvin_env

    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace(")", r"\)")):
        make_calvin_env(**kwargs)


@pytest.mark.parametrize(
    "options, match",
    [({"chian": 3}, "unknown reset option"), ({"chain": 1000}, "options\\['chain'\\]=1000"),
     ({"chain": -1}, "options\\['chain'\\]=-1"), ({"chain": "3"}, "options\\['chain'\\]='3'")],
)
def test_bad_reset_options_raise_and_env_stays_usable(options, match):
    env = make(obs_mode="state")
    env.reset(options={"chain": 0})
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)
    _, info = env.reset(options={"chain": 1})
    assert info["chain_id"] == 1
    env.close()


@pytest.mark.parametrize("env_id", ["CalvinReplica-D-v0", "BlockSlide-v0"])
def test_an_env_whose_first_reset_raised_steps_after_a_good_reset(env_id):
    env = gym.make(env_id, obs_mode="state")
    with pytest.raises(Exception, match="[Ss]eed|chain"):  # Gymnasium's seeding error, or the env's ValueError
        env.reset(seed=-1) if env_id == "BlockSlide-v0" else env.reset(options={"chain": 5000})
    env.reset(seed=0)
    _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert isinstance(reward, float) and not terminated and not truncated
    env.close()


@pytest.mark.parametrize("env_id, kwargs", [("CalvinReplica-D-v0", dict(action_chunk=10)),
                                            ("BlockSlide-v0", {})])
def test_a_closed_env_says_it_was_closed(env_id, kwargs):
    env = gym.make(env_id, obs_mode="state", **kwargs)
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="was closed; make a new env"):
        env.step(env.action_space.sample())
    with pytest.raises(RuntimeError, match="was closed; make a new env"):
        env.reset(seed=0)
    env.close()  # closing twice is fine


def test_absolute_actions_reach_the_commanded_pose():
    env = make(obs_mode="state", action_mode="absolute")
    obs, _ = env.reset(options={"chain": 0})
    target = obs["robot_obs"][:3] + np.array([0.05, 0.03, -0.05])
    action = np.concatenate([target, obs["robot_obs"][3:6], [1.0]]).astype(np.float32)
    for _ in range(30):
        obs, *_ = env.step(action)
    np.testing.assert_allclose(obs["robot_obs"][:3], target, atol=0.01)
    env.close()


def test_relative_actions_move_the_tcp_by_their_scale():
    env = make(obs_mode="state")
    obs, _ = env.reset(options={"chain": 0})
    start = obs["robot_obs"][:3].copy()
    action = np.array([0, 0, 1, 0, 0, 0, 1], np.float32)  # +0.02 m in z per step
    for _ in range(5):
        obs, *_ = env.step(action)
    for _ in range(10):  # let the arm catch up with its target
        obs, *_ = env.step(np.array([0, 0, 0, 0, 0, 0, 1], np.float32))
    np.testing.assert_allclose(obs["robot_obs"][:3] - start, (0, 0, 0.10), atol=0.01)
    env.close()


def test_action_history_holds_the_last_actions_executed_and_clears_with_a_new_chain():
    env = make(obs_mode="state", action_chunk=10, action_history=15, chains="eval")
    obs, _ = env.reset(options={"chain": 0})
    assert obs["previous_actions"].shape == (15, 7) and not obs["previous_actions"].any()
    assert env.observation_space["previous_actions"].shape == (15, 7)
    first, second = np.full((10, 7), 0.1, np.float32), np.full((10, 7), -0.2, np.float32)
    env.step(first)
    obs, *_ = env.step(second)
    np.testing.assert_array_equal(obs["previous_actions"], np.concatenate([first[5:], second]))
    obs, _ = env.reset(options={"chain": 1})
    assert not obs["previous_actions"].any()
    env.close()
    with pytest.raises(ValueError, match="action_history=0.5"):
        make(obs_mode="state", action_history=0.5)


# --- rendering ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["CalvinReplica-D-v0", "BlockSlide-v0"])
def test_rgb_array_renders_at_its_own_resolution(env_id):
    env = gym.make(env_id, obs_mode="rgb", static_resolution=32, gripper_resolution=32, render_mode="rgb_array",
                   render_resolution=48)
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 48, 3) and frame.dtype == np.uint8 and frame.std() > 0
    assert obs["rgb_static"].shape == (32, 32, 3)  # the observation keeps its camera
    env.close()


def test_gym_make_sees_the_render_modes_so_rgb_array_list_collects_frames():
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, render_mode="rgb_array_list",
                   render_resolution=32)
    assert gym.spec("CalvinReplica-D-v0").entry_point == "envs.calvin:make_calvin_env"
    env.reset(options={"chain": 0})
    for _ in range(2):
        env.step(np.zeros((10, 7), np.float32))
    frames = env.render()
    assert len(frames) == 3 and all(f.shape == (32, 32, 3) for f in frames)  # the reset's and one per step
    env.close()


def test_human_rendering_without_a_display_is_one_clear_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(ValueError, match="render_mode='human' opens PyBullet's GUI window, which needs a display"):
        gym.make("CalvinReplica-D-v0", obs_mode="state", render_mode="human")
    with pytest.raises(ValueError, match="render_resolution=8: camera resolution must be an int"):
        gym.make("CalvinReplica-D-v0", obs_mode="state", render_mode="rgb_array", render_resolution=8)
