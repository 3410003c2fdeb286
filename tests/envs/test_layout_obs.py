"""The opt-in layout observation (``layout_obs=True``): where the table's parts stand, per scene and as they move."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env

from envs.calvin import CalvinReplicaEnv, make_calvin_env  # importing envs registers the env ids
from envs.experts import landmarks
from envs.language import LANG_DIM
from envs.scene import (
    CABINET_Y, DRAWER_KNOB, LAYOUT_PARTS, SWITCH_AXIS, SWITCH_LEVER, TABLE_TOP, slide_handle_center,
)
from envs.scene_configs import SCENES

# Each part's link and the point in that link's frame, written out here rather than taken from PlayTable.
PART_LINKS = {
    "drawer_handle": "drawer_link", "slide_handle": "slide_link", "button_top": "button_link",
    "switch_lever": "switch_link", "led": "led_link", "lightbulb": "light_link",
}
ATOL = 1e-6  # float32 of positions below 1 m


def local_point(cfg, part):
    return {
        "drawer_handle": DRAWER_KNOB[0], "slide_handle": slide_handle_center(cfg), "button_top": (0.0, 0.0, 0.01),
        "switch_lever": SWITCH_LEVER[0], "led": (0.0, 0.0, 0.0), "lightbulb": (0.0, 0.0, 0.0),
    }[part]


def parts(obs) -> dict:
    vec = obs["layout_obs"]
    assert vec.shape == (18,) and vec.dtype == np.float32
    return dict(zip(LAYOUT_PARTS, vec.reshape(6, 3).astype(np.float64)))


def with_joints(env, slide=0.0, drawer=0.0, button=0.0, switch=0.0):
    """Set the four joints (blocks where they are) and return the observation of that state, without a step."""
    scene = env.table.observation()
    scene[:4] = slide, drawer, button, switch
    env.set_state(scene_obs=scene)
    obs, _ = env.start_task(env.task)
    return obs


@pytest.fixture(scope="module")
def layout_env():
    made = {}

    def make(scene):
        if scene not in made:
            made[scene] = CalvinReplicaEnv(scene=scene, obs_mode="state", layout_obs=True)
            made[scene].reset(options={"chain": 0})
        return made[scene]

    yield make
    for env in made.values():
        env.close()


def test_the_order_is_the_documented_one():
    assert LAYOUT_PARTS == ("drawer_handle", "slide_handle", "button_top", "switch_lever", "led", "lightbulb")


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_positions_are_the_scenes_parts(layout_env, scene):
    env, cfg = layout_env(scene), SCENES[scene]
    got = parts(with_joints(env))
    for part, link in PART_LINKS.items():  # read independently from PyBullet: link frame + the part's offset
        state = env.p.getLinkState(env.table.uid, env.table.links[link], computeForwardKinematics=True)
        np.testing.assert_allclose(state[5], (0, 0, 0, 1), atol=1e-12, err_msg=part)  # unrotated in every scene
        np.testing.assert_allclose(got[part], np.add(state[4], local_point(cfg, part)), atol=ATOL, err_msg=part)
    # against the scene config, at q = 0
    np.testing.assert_allclose(got["button_top"], np.add(cfg.button, (0, 0, 0.01)), atol=ATOL)
    np.testing.assert_allclose(got["switch_lever"][[0, 2]], np.array(cfg.switch)[[0, 2]], atol=ATOL)
    np.testing.assert_allclose(got["switch_lever"][1], 0.075 + SWITCH_LEVER[0][1], atol=ATOL)  # the column's front
    np.testing.assert_allclose(got["lightbulb"][:2], cfg.bulb_xy, atol=ATOL)
    np.testing.assert_allclose(got["led"][0], cfg.led_xy[0], atol=ATOL)
    np.testing.assert_allclose(got["led"][1], CABINET_Y[1] - 0.006, atol=ATOL)  # on the back wall's front face,
    assert abs(got["led"][1] - cfg.led_xy[1]) < 0.01                            # 6 mm before CALVIN's y
    assert got["led"][2] == got["lightbulb"][2] and got["led"][2] > TABLE_TOP
    np.testing.assert_allclose(got["drawer_handle"][0], cfg.drawer_x, atol=ATOL)
    np.testing.assert_allclose(got["slide_handle"][0], cfg.compartment_center("slider_right"), atol=ATOL)
    # the experts aim at the same points
    for part, fn in (("drawer_handle", landmarks.drawer_knob), ("slide_handle", landmarks.slide_handle),
                     ("button_top", landmarks.button_top), ("switch_lever", landmarks.switch_lever)):
        np.testing.assert_allclose(got[part], fn(env), atol=ATOL, err_msg=part)


def test_the_four_scenes_differ(layout_env):
    vectors = {scene: with_joints(layout_env(scene))["layout_obs"] for scene in sorted(SCENES)}
    for a in vectors:
        for b in vectors:
            if a < b:
                assert np.abs(vectors[a] - vectors[b]).max() > 0.05, (a, b)


@pytest.mark.parametrize("scene", ["A", "D"])
def test_moving_parts_follow_their_joints(layout_env, scene):
    env = layout_env(scene)
    closed = parts(with_joints(env))
    cases = [
        (dict(drawer=0.2), "drawer_handle", (0.0, -0.2, 0.0)),  # the drawer opens toward the robot, -y
        (dict(slide=0.15), "slide_handle", (-0.15, 0.0, 0.0)),  # the door slides toward -x
        (dict(button=0.015), "button_top", (0.0, 0.0, -0.015)),  # pressed down
        (dict(switch=0.05), "switch_lever", 0.05 * np.array(SWITCH_AXIS)),  # up along the tilted axis
    ]
    for joints, moved, shift in cases:
        got = parts(with_joints(env, **joints))
        for part in LAYOUT_PARTS:
            expected = closed[part] + (shift if part == moved else 0.0)
            np.testing.assert_allclose(got[part], expected, atol=ATOL, err_msg=f"{joints}: {part}")


def test_through_gym_make_and_the_wrappers_it_is_current_and_inside_the_space():
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", layout_obs=True, action_chunk=10, action_history=3)
    assert env.observation_space["layout_obs"] == spaces.Box(-np.inf, np.inf, (18,), np.float32)
    assert "previous_actions" in env.observation_space.spaces
    obs, _ = env.reset(options={"chain": 0})
    assert env.observation_space.contains(obs)
    base = env.unwrapped
    knob_y_shut = -0.18 - 0.03  # the table's front edge, and the knob's centre 3 cm before it (DRAWER_KNOB)
    rng = np.random.default_rng(0)
    for _ in range(4):
        obs, *_ = env.step(rng.uniform(-1, 1, (10, 7)).astype(np.float32))
        assert env.observation_space.contains(obs)
        got = parts(obs)
        np.testing.assert_allclose(got["drawer_handle"][1], knob_y_shut - obs["scene_obs"][1], atol=ATOL)
        np.testing.assert_allclose(base.table.layout_observation(), obs["layout_obs"], atol=ATOL)
    env.close()


def test_rgb_mode_and_the_gymnasium_checker():
    raw = make_calvin_env(scene="B", layout_obs=True, action_chunk=10, static_resolution=16, gripper_resolution=16)
    gym_check_env(raw, skip_render_check=True)
    obs, _ = raw.reset(options={"chain": 1})
    assert set(obs) == {"robot_obs", "scene_obs", "lang", "rgb_static", "rgb_gripper", "layout_obs"}
    assert raw.observation_space.contains(obs)
    raw.close()


def test_default_is_calvins_observation_unchanged():
    today = spaces.Dict({
        "robot_obs": spaces.Box(-np.inf, np.inf, (15,), np.float32),
        "scene_obs": spaces.Box(-np.inf, np.inf, (24,), np.float32),
        "lang": spaces.Box(-1.0, 1.0, (LANG_DIM,), np.float32),
    })
    plain = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)
    explicit = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, layout_obs=False)
    layout = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, layout_obs=True)
    assert plain.observation_space == today and explicit.observation_space == today
    assert layout.observation_space == spaces.Dict(
        {**today.spaces, "layout_obs": spaces.Box(-np.inf, np.inf, (18,), np.float32)})
    # the same run with and without the key: every other entry bit-identical (reading the parts changes nothing)
    observed = [env.reset(seed=5)[0] for env in (plain, explicit, layout)]
    rng = np.random.default_rng(1)
    for _ in range(3):
        action = rng.uniform(-1, 1, (10, 7)).astype(np.float32)
        observed = [env.step(action)[0] for env in (plain, explicit, layout)]
        a, b, c = observed
        assert set(a) == set(b) == set(today.spaces) and set(c) == set(today.spaces) | {"layout_obs"}
        for key in today.spaces:
            assert a[key].tobytes() == b[key].tobytes() == c[key].tobytes(), key
    rgb = CalvinReplicaEnv(scene="D", static_resolution=16, gripper_resolution=16)
    assert set(rgb.observation_space.spaces) == {"robot_obs", "scene_obs", "lang", "rgb_static", "rgb_gripper"}
    for env in (plain, explicit, layout, rgb):
        env.close()


@pytest.mark.parametrize("value", ["yes", 1, 0, None, 1.0])
def test_a_non_bool_is_a_value_error_naming_it(value):
    with pytest.raises(ValueError, match=f"layout_obs={value!r}".replace(".", r"\.")):
        CalvinReplicaEnv(scene="D", obs_mode="state", layout_obs=value)
