"""Tests for envs.start_states: the robot and scene observations of CALVIN's start states."""

import math

import numpy as np
import pytest

from envs.chains import symbolic_start_states
from envs.start_states import fnv1_32, initial_scene_obs
from envs.symbolic import SYMBOLIC_KEYS

SLOT_T0 = (0.05, -0.12, 0.45999)
SLOT_T1 = (0.23, -0.12, 0.45999)
SLIDER_LEFT = (-0.24085, 0.09240, 0.46099)
SLIDER_RIGHT = (0.07034, 0.09240, 0.46099)
YAW_LO, YAW_HI = math.pi / 2 - math.pi / 8, math.pi / 2 + math.pi / 8


def test_fnv1_32():
    text = str(dict(zip(SYMBOLIC_KEYS, (1, 1, "left", "open", "slider_left", "table", "slider_right", 0))).values())
    assert text == "dict_values([1, 1, 'left', 'open', 'slider_left', 'table', 'slider_right', 0])"
    assert fnv1_32(text.encode("utf-16-le")) == 2138410836
    assert fnv1_32(b"") == 0
    assert fnv1_32(b"\x01") == 1  # 0 * prime, then xor: FNV-1 (not FNV-1a) from basis 0


def example_state():
    return dict(zip(SYMBOLIC_KEYS, (1, 1, "left", "open", "slider_left", "table", "slider_right", 0)))


def test_initial_scene_obs_example_state():
    robot, scene = initial_scene_obs(example_state())
    assert robot.shape == (15,) and scene.shape == (24,)
    assert robot.dtype == scene.dtype == np.float64
    np.testing.assert_allclose(robot[:3], [0.02586889, -0.2313129, 0.5712808])
    assert robot[6] == pytest.approx(0.07999963) and robot[14] == 1.0
    np.testing.assert_allclose(scene[:6], [0.28, 0.22, 0.0, 0.088, 1.0, 1.0])
    np.testing.assert_allclose(scene[6:9], SLIDER_LEFT, atol=1e-5)  # red
    np.testing.assert_allclose(scene[18:21], SLIDER_RIGHT, atol=1e-5)  # pink
    # CALVIN's draws under the spec's example seed: shuffle [T0, T1], then 3 yaws.
    rs = np.random.RandomState(2138410836)
    slots = [np.array(SLOT_T0), np.array(SLOT_T1)]
    rs.shuffle(slots)
    yaws = [rs.uniform(YAW_LO, YAW_HI) for _ in range(3)]
    np.testing.assert_allclose(scene[12:15], slots[0], atol=1e-5)  # blue, the only table block, takes slot[0]
    np.testing.assert_allclose(scene[[11, 17, 23]], yaws)
    assert np.all(scene[[9, 10, 15, 16, 21, 22]] == 0)


@pytest.mark.parametrize("state_index", [0, 5, 77, 140, 191])
def test_initial_scene_obs_properties(state_index):
    state = symbolic_start_states()[state_index]
    robot, scene = initial_scene_obs(state)
    assert scene[0] == (0.28 if state["slider"] == "left" else 0.0)
    assert scene[1] == (0.22 if state["drawer"] == "open" else 0.0)
    assert scene[2] == 0.0
    assert scene[3] == (0.088 if state["lightbulb"] else 0.0)
    assert (scene[4], scene[5]) == (state["lightbulb"], state["led"])
    table_xy = []
    for key, start in (("red_block", 6), ("blue_block", 12), ("pink_block", 18)):
        pose = scene[start : start + 6]
        assert YAW_LO <= pose[5] <= YAW_HI and pose[3] == pose[4] == 0.0
        where = state[key]
        if where == "table":
            assert pose[2] == pytest.approx(0.45999, abs=1e-6)
            assert any(np.allclose(pose[:3], slot, atol=1e-5) for slot in (SLOT_T0, SLOT_T1))
            table_xy.append(tuple(pose[:2]))
        else:
            assert pose[2] == pytest.approx(0.46099, abs=1e-6)
            np.testing.assert_allclose(pose[:3], SLIDER_LEFT if where == "slider_left" else SLIDER_RIGHT, atol=1e-5)
    assert len(set(table_xy)) == len(table_xy)  # two table blocks never share a slot
    robot2, scene2 = initial_scene_obs(dict(state))
    assert np.array_equal(robot, robot2) and np.array_equal(scene, scene2)


def test_initial_scene_obs_both_table_slots_used():
    state = symbolic_start_states()[0]  # red and blue on the table
    _, scene = initial_scene_obs(state)
    assert sorted(round(x, 2) for x in (scene[6], scene[12])) == [0.05, 0.23]


def test_initial_scene_obs_slider_override_and_rng():
    state = example_state()
    np.random.seed(5)
    before = np.random.get_state()
    _, base = initial_scene_obs(state)
    _, moved = initial_scene_obs(state, {"slider_left": (0.1, 0.2, 0.3)})
    assert np.array_equal(np.random.get_state()[1], before[1])
    np.testing.assert_allclose(moved[6:9], [0.1, 0.2, 0.3])
    assert np.array_equal(np.delete(moved, [6, 7, 8]), np.delete(base, [6, 7, 8]))
    # numpy ints/bools hash like CALVIN's plain ints
    np_state = dict(state, led=np.int64(1), lightbulb=True)
    assert np.array_equal(initial_scene_obs(np_state)[1], base)


def test_initial_scene_obs_bad_inputs():
    state = example_state()
    with pytest.raises(ValueError):
        initial_scene_obs(dict(state, red_block="drawer"))
    with pytest.raises(ValueError):
        initial_scene_obs({k: v for k, v in state.items() if k != "led"})
    with pytest.raises(ValueError):
        initial_scene_obs(state, {"slider_middle": (0, 0, 0)})
    with pytest.raises(ValueError):
        initial_scene_obs(state, {"slider_left": (0, 0)})
