"""The real-world replicas (envs/realworld.py), their scripted experts (envs/experts/realworld.py) and their
demonstration recorder (envs/realworld_demos.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs import realworld_demos
from envs.experts.realworld import RealWorldExpert, run_episode
from envs.realworld import (BLOCK_SIZE, CAB_TOP, CAR_REST_Z, DRAWER_BOTTOM, DRAWER_FLOOR, EP_LEN, FITS_OPENING,
                            INSTRUCTIONS, SCENE_OBS_DIM, TARGET_CENTER, RealWorldEnv, drawer_to_world,
                            make_realworld_env)
from envs.xarm import ROBOT_OBS_DIM
from tempo_sb3 import recordings

IDS = dict(zip(envs.REALWORLD_TASKS, envs.REALWORLD_ENV_IDS))
NARROW = {"block_slide": 0.04, "car_retrieval": 0.03}  # well below the direct route's limits (~0.07 / ~0.10 m)
WIDE = 0.18


@pytest.fixture(scope="module")
def state_envs():
    """One 7-D env with state observations per task for the module."""
    made = {task: gym.make(env_id, obs_mode="state").unwrapped for task, env_id in IDS.items()}
    yield made
    for env in made.values():
        env.close()


def _put_object(env, position, yaw: float = 0.0) -> None:
    """Test set-up only: move the task's object to ``position`` at rest."""
    p = env.p
    p.resetBasePositionAndOrientation(env.cabinet.object, tuple(position), p.getQuaternionFromEuler((0, 0, yaw)))
    p.resetBaseVelocity(env.cabinet.object, (0, 0, 0), (0, 0, 0))
    p.performCollisionDetection()


@pytest.mark.parametrize("env_id", envs.REALWORLD_ENV_IDS)
@pytest.mark.parametrize("obs_mode", ["state", "rgb"])
def test_env_checkers_pass(env_id, obs_mode):
    cameras = dict(static_resolution=24, gripper_resolution=16)
    for chunk in (None, 10):
        raw = make_realworld_env(task=gym.spec(env_id).kwargs["task"], obs_mode=obs_mode, action_chunk=chunk,
                                 **cameras)  # gymnasium's checker wants the env without gym.make's wrappers
        check_env(raw, skip_render_check=True)
        raw.close()
        env = gym.make(env_id, obs_mode=obs_mode, action_chunk=chunk, **cameras)
        sb3_check_env(env, warn=False)
        env.close()
    env = gym.make(env_id, obs_mode=obs_mode, **cameras).unwrapped
    obs, info = env.reset(seed=0)
    assert obs["robot_obs"].shape == (ROBOT_OBS_DIM,) and obs["scene_obs"].shape == (SCENE_OBS_DIM,)
    assert obs["lang"].shape == (384,) and abs(np.linalg.norm(obs["lang"]) - 1) < 1e-4
    if obs_mode == "rgb":
        assert obs["rgb_static"].shape == (24, 24, 3) and obs["rgb_gripper"].shape == (16, 16, 3)
        assert obs["rgb_static"].dtype == np.uint8 and obs["rgb_static"].std() > 0
    assert info["instruction"] == INSTRUCTIONS[env.task]
    env.close()


@pytest.mark.parametrize("task", envs.REALWORLD_TASKS)
def test_narrow_opening_blocks_the_direct_route(state_envs, task):
    env = state_envs[task]
    direct = run_episode(env, RealWorldExpert(env, open_drawer="never"), seed=1,
                         options={"drawer_opening": NARROW[task]})
    assert not direct["success"] and direct["steps"] == EP_LEN  # it tried for the whole episode
    assert not direct["opened_drawer"]
    full = run_episode(env, RealWorldExpert(env), seed=1, options={"drawer_opening": NARROW[task]})
    assert full["success"] and full["opened_drawer"]
    assert full["end_opening"] >= FITS_OPENING[task]


@pytest.mark.parametrize("task", envs.REALWORLD_TASKS)
def test_wide_opening_expert_goes_straight_for_the_object(state_envs, task):
    env = state_envs[task]
    env.reset(seed=2, options={"drawer_opening": WIDE})
    expert = RealWorldExpert(env)
    expert.reset()
    assert not expert.opens_drawer
    success = False
    for _ in range(EP_LEN):
        _, reward, terminated, truncated, info = env.step(expert(None))
        # The reward is 1 exactly on the step the success predicate holds, and that step ends the episode.
        assert reward == float(env.is_success()) == float(terminated)
        if terminated or truncated:
            success = terminated
            break
    assert success and info["is_success"]
    assert abs(info["drawer_opening"] - WIDE) < 0.01  # the drawer was left alone


def test_block_success_predicate_is_the_drawer_volume(state_envs):
    env = state_envs["block_slide"]
    env.reset(seed=0, options={"drawer_opening": WIDE})
    assert not env.is_success()  # on the cabinet top
    floor = DRAWER_BOTTOM + DRAWER_FLOOR + BLOCK_SIZE[2] / 2 + 1e-4
    _put_object(env, drawer_to_world(WIDE, (0.12, 0.0, floor)))
    assert env.is_success()
    _put_object(env, drawer_to_world(WIDE, (0.12, 0.2, floor)))  # beside the drawer, same height
    assert not env.is_success()
    _put_object(env, drawer_to_world(WIDE, (-0.12, 0.0, BLOCK_SIZE[2] / 2 + 1e-4)))  # on the table in front
    assert not env.is_success()


def test_car_success_needs_target_rest_and_release(state_envs):
    env = state_envs["car_retrieval"]
    env.reset(seed=0, options={"drawer_opening": WIDE})
    assert not env.is_success()  # in the drawer
    _put_object(env, (*TARGET_CENTER, CAR_REST_Z + 1e-4))
    assert env.is_success()
    _put_object(env, (TARGET_CENTER[0] + 0.15, TARGET_CENTER[1], CAR_REST_Z + 1e-4))  # on the table, off target
    assert not env.is_success()
    _put_object(env, (*TARGET_CENTER, CAR_REST_Z + 0.05))  # held above the target
    assert not env.is_success()


def test_same_seed_same_observations():
    a = RealWorldEnv("car_retrieval", obs_mode="rgb", static_resolution=16, gripper_resolution=16)
    b = RealWorldEnv("car_retrieval", obs_mode="rgb", static_resolution=16, gripper_resolution=16)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (15, 7)).astype(np.float32)
    a.reset(seed=7)  # a different episode first: the next one must not depend on it
    for action in actions:
        a.step(action)
    runs = []
    for env in (a, b):
        obs, info = env.reset(seed=3)
        trace = [obs]
        for action in actions:
            trace.append(env.step(action)[0])
        runs.append((info["start_opening"], trace))
    assert runs[0][0] == runs[1][0]
    for oa, ob in zip(runs[0][1], runs[1][1]):
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key], err_msg=key)
    assert a.reset(seed=4)[1]["start_opening"] != runs[0][0]
    a.close()
    b.close()


def test_bad_arguments_raise_value_errors(state_envs):
    with pytest.raises(ValueError, match="task='drawer'"):
        RealWorldEnv(task="drawer")
    with pytest.raises(ValueError, match="obs_mode='depth'"):
        RealWorldEnv(obs_mode="depth")
    with pytest.raises(ValueError, match="static_resolution=8"):
        RealWorldEnv(static_resolution=8)
    with pytest.raises(ValueError, match=r"render_mode='video': expected one of \[None, 'human', 'rgb_array'\]"):
        RealWorldEnv(render_mode="video")
    with pytest.raises(ValueError, match="action_chunk=0"):
        gym.make("BlockSlide-v0", obs_mode="state", action_chunk=0)
    env = state_envs["block_slide"]
    with pytest.raises(ValueError, match=r"drawer_opening'\]=0.5"):
        env.reset(options={"drawer_opening": 0.5})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"chain": 1})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(6, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(7, np.nan, np.float32))
    with pytest.raises(ValueError, match="open_drawer='sometimes'"):
        RealWorldExpert(env, open_drawer="sometimes")


def test_chunk_env_runs_chunks_and_stops_on_success():
    env = gym.make("BlockSlide-v0", obs_mode="state", action_chunk=10)
    assert env.action_space.shape == (10, 7)
    env.reset(seed=0, options={"drawer_opening": WIDE})
    obs, reward, terminated, truncated, info = env.step(np.zeros((10, 7), np.float32))
    assert info["control_steps"] == 10 and info["steps"] == 10 and reward == 0 and not terminated
    # With the block put into the drawer, the next chunk ends after its first control step, rewarded.
    base = env.unwrapped
    _put_object(base, drawer_to_world(WIDE, (0.12, 0.0, DRAWER_BOTTOM + DRAWER_FLOOR + BLOCK_SIZE[2] / 2 + 1e-4)))
    obs, reward, terminated, truncated, info = env.step(np.zeros((10, 7), np.float32))
    assert info["control_steps"] == 1 and reward == 1.0 and terminated and not truncated
    assert obs["scene_obs"][3] < CAB_TOP
    env.close()


def test_recorder_writes_shards_that_iter_segments_reads(tmp_path):
    out = tmp_path / "blockslide"
    kwargs = dict(env_id="BlockSlide-v0", demos=1, seed=0, static_resolution=16, gripper_resolution=16, noise=1.0,
                  progress=False)
    manifest = realworld_demos.record(out, **kwargs)
    assert manifest["totals"]["shards"] == 1 and manifest["totals"]["successful_segments"] == 1
    (segment,) = list(recordings.iter_segments(out, success=True))
    n = segment["end"] - segment["start"]
    assert n == manifest["shards"][0]["frames"] > 0
    assert segment["scene"] == "BlockSlide-v0" and segment["task"] == "block_slide"
    assert segment["instruction"] == INSTRUCTIONS["block_slide"]
    shapes = {"robot_obs": (n, ROBOT_OBS_DIM), "scene_obs": (n, SCENE_OBS_DIM), "rel_actions": (n, 7),
              "perturbed": (n,), "rgb_static": (n, 16, 16, 3), "rgb_gripper": (n, 16, 16, 3)}
    for key, shape in shapes.items():
        assert segment[key].shape == shape, key
    assert segment["rgb_static"].dtype == np.uint8 and np.abs(segment["rel_actions"]).max() <= 1.0
    assert bool(segment["perturbed"].any()) == manifest["shards"][0]["segments"][0]["perturbed"]
    shard = recordings.load_shard(out / manifest["shards"][0]["file"])
    assert shard["episode"] == 0 and shard["end_reason"].startswith("drawer")
    # Rerunning resumes (nothing re-recorded); another config is refused.
    mtime = (out / manifest["shards"][0]["file"]).stat().st_mtime_ns
    assert realworld_demos.record(out, **kwargs)["shards"] == manifest["shards"]
    assert (out / manifest["shards"][0]["file"]).stat().st_mtime_ns == mtime
    with pytest.raises(ValueError, match="another config"):
        realworld_demos.record(out, **{**kwargs, "noise": 0.5})
    with pytest.raises(ValueError, match="env='Calvin'"):
        realworld_demos.record(tmp_path / "x", **{**kwargs, "env_id": "Calvin"})
