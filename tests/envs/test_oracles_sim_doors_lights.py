"""The CALVIN oracles of the doors and lights (slider, drawer, switch and lightbulb, button and LED), in the real
PyBullet simulation of the replica; the tasks that move a block are tests/envs/test_oracles_sim.py, whose module
docstring describes the method. The scene states (``put``, ``oracle_scene_obs``) and the check that a "fires"
change fires that task and no other of the 34, and a "short" change none of them, are in tests/conftest.py.
"""

from __future__ import annotations

import math

import pytest
from conftest import DOOR_LIGHT_PREFIXES, check_oracles, put
from conftest import oracle_scene_obs as scene_obs  # conftest's own scene_obs is the experts' one

from envs.tasks import CALVIN_TASKS, is_task_success

DOOR_LIGHT_TASKS = tuple(t for t in CALVIN_TASKS if t.startswith(DOOR_LIGHT_PREFIXES))
SUBSET_SCENES = ("A", "B", "C")
SUBSET_TASKS = ("open_drawer", "turn_on_led")


# ----------------------------------------------------------------------------------------------------------------
# the state changes, one builder per task: builder(env, fires) -> (start_info, end_info)
# ----------------------------------------------------------------------------------------------------------------

def _door(joint: str, start_q: float, threshold: float):
    def build(env, fires):
        slide = start_q if joint == "base__slide" else 0.0
        drawer = start_q if joint == "base__drawer" else 0.0
        start = put(env, scene_obs(env, {}, slide=slide, drawer=drawer))
        delta = threshold + math.copysign(1.0, threshold) * (0.001 if fires else -0.001)  # 1 mm past / short
        env.p.resetJointState(env.table.uid, env.table.joints[joint], start_q + delta)
        env.p.performCollisionDetection()
        end = env.get_info()
        got = end["scene_info"]["doors"][joint]["current_state"] - start["scene_info"]["doors"][joint]["current_state"]
        assert got == pytest.approx(delta, abs=1e-9)
        return start, end
    return build


def _press_button(env, start_led: int, fires: bool):
    start = put(env, scene_obs(env, {}, led=start_led), steps=0)
    assert start["scene_info"]["lights"]["led"]["logical_state"] == start_led
    env.p.resetJointState(env.table.uid, env.table.joints["base__button"], 0.011 if fires else 0.009)
    env.table.update_lights()
    env.p.performCollisionDetection()
    return start, env.get_info()


def _move_switch(env, start_on: int, fires: bool):
    start_q = 0.088 if start_on else 0.0
    start = put(env, scene_obs(env, {}, switch=start_q, bulb=start_on), steps=0)
    env.table.update_lights()
    assert env.get_info()["scene_info"]["lights"]["lightbulb"]["logical_state"] == start_on
    # on: 0 -> 0.046 (fires) / 0.040 (short); off: 0.088 -> 0.040 (fires) / 0.046 (short)
    end_q = {(0, True): 0.046, (0, False): 0.040, (1, True): 0.040, (1, False): 0.046}[start_on, fires]
    env.p.resetJointState(env.table.uid, env.table.joints["base__switch"], end_q)
    env.table.update_lights()
    env.p.performCollisionDetection()
    return start, env.get_info()


def _build_cases() -> dict:
    cases = {}
    cases["move_slider_left"] = lambda env, fires: _door("base__slide", 0.0, 0.15)(env, fires)
    cases["move_slider_right"] = lambda env, fires: _door("base__slide", env.cfg.slide_max, -0.15)(env, fires)
    cases["open_drawer"] = _door("base__drawer", 0.0, 0.12)
    cases["close_drawer"] = _door("base__drawer", 0.22, -0.12)
    cases["turn_on_lightbulb"] = lambda env, fires: _move_switch(env, 0, fires)
    cases["turn_off_lightbulb"] = lambda env, fires: _move_switch(env, 1, fires)
    cases["turn_on_led"] = lambda env, fires: _press_button(env, 0, fires)
    cases["turn_off_led"] = lambda env, fires: _press_button(env, 1, fires)
    return cases


CASES = _build_cases()


# ----------------------------------------------------------------------------------------------------------------
# tests
# ----------------------------------------------------------------------------------------------------------------

def test_cases_cover_the_door_and_light_tasks():
    assert len(CALVIN_TASKS) == 34 and len(DOOR_LIGHT_TASKS) == 8
    assert set(CASES) == set(DOOR_LIGHT_TASKS)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task", DOOR_LIGHT_TASKS)
def test_oracle_in_sim_scene_d(make_env, task, fires):
    env = make_env("D")
    start, end = CASES[task](env, fires)
    check_oracles(task, start, end, fires)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task", SUBSET_TASKS)
@pytest.mark.parametrize("scene", SUBSET_SCENES)
def test_oracle_in_sim_other_scenes(make_env, scene, task, fires):
    env = make_env(scene)
    start, end = CASES[task](env, fires)
    check_oracles(task, start, end, fires)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task,light,before,after", [
    ("turn_on_lightbulb", 4, 0, 1), ("turn_off_lightbulb", 4, 1, 0),
    ("turn_on_led", 5, 0, 1), ("turn_off_led", 5, 1, 0),
])
def test_light_oracles_via_set_state(make_env, task, light, before, after, fires):
    """The lights' logical state written through scene_obs[4] / [5] (switch and button left where they are)."""
    env = make_env("D")
    scene = scene_obs(env, {})
    scene[light] = before
    start = put(env, scene, steps=0)
    scene[light] = after if fires else before
    env.set_state(None, scene)
    end = env.get_info()
    check_oracles(task, start, end, fires)


def test_led_toggles_on_each_rising_edge_of_the_button(make_env):
    env = make_env("D")
    button = env.table.joints["base__button"]
    infos = [put(env, scene_obs(env, {}), steps=0)]

    def led_after(q):
        env.p.resetJointState(env.table.uid, button, q)
        env.table.update_lights()
        infos.append(env.get_info())
        return infos[-1]["scene_info"]["lights"]["led"]["logical_state"]

    assert led_after(0.011) == 1  # press: on
    assert led_after(0.02) == 1  # still pressed: no second toggle
    assert led_after(0.009) == 1  # released below the midpoint: no change
    assert led_after(0.011) == 0  # pressed again: off
    assert is_task_success("turn_on_led", infos[0], infos[1])
    assert is_task_success("turn_on_led", infos[0], infos[3]) and not is_task_success("turn_on_led", infos[0], infos[4])
    assert is_task_success("turn_off_led", infos[1], infos[4])


def test_set_state_with_pressed_button_does_not_toggle(make_env):
    """A state restored with the button already pressed is synced, not counted as a new press (CALVIN HEAD)."""
    env = make_env("D")
    start = put(env, scene_obs(env, {}, button=0.015), steps=0)
    env.table.update_lights()
    assert env.get_info()["scene_info"]["lights"]["led"]["logical_state"] == 0
    assert not is_task_success("turn_on_led", start, env.get_info())
