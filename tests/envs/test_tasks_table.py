"""Unit tests for envs.tasks: the 34-task table and the API over it (is_task_success, completed_tasks,
validate_tasks).

Everything runs on hand-built info dicts (no simulator; the builder is in tests/conftest.py). Each check kind at
its thresholds is tests/envs/test_oracles.py.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import UID, make_info, yaw_quat

from envs import oracles as O
from envs import tasks as T

ok = T.is_task_success

# ----------------------------------------------------------------------------
# the table and the API over it
# ----------------------------------------------------------------------------


def test_34_unique_names_in_yaml_order():
    names = T.CALVIN_TASKS
    assert len(names) == 34 and len(set(names)) == 34
    assert tuple(T.TASKS) == names
    assert names[0] == "rotate_red_block_right"
    assert names[1] == "rotate_red_block_left"
    assert names[6] == "push_red_block_right"
    assert names[12:16] == ("move_slider_left", "move_slider_right", "open_drawer", "close_drawer")
    assert names[16:19] == ("lift_red_block_table", "lift_red_block_slider", "lift_red_block_drawer")
    assert names[24] == "lift_pink_block_drawer"
    assert names[25:29] == ("place_in_slider", "place_in_drawer", "stack_block", "unstack_block")
    assert names[29:33] == ("turn_on_lightbulb", "turn_off_lightbulb", "turn_on_led", "turn_off_led")
    assert names[-1] == "push_into_drawer"


def test_table_entries_use_named_checks():
    assert set(O.CHECKS) == {"rotate_object", "push_object", "move_door_rel", "lift_object",
                             "place_object", "push_object_into", "stack_objects",
                             "unstack_objects", "toggle_light"}
    for name, (fn, args) in T.TASKS.items():
        assert callable(fn) and O.CHECKS.get(fn.__name__) is fn, name
        assert getattr(O, fn.__name__) is fn
        assert isinstance(args, tuple)
    # spot-check arguments against the yaml
    assert T.TASKS["rotate_red_block_right"] == (O.rotate_object, ("block_red", -60))
    assert T.TASKS["push_blue_block_left"] == (O.push_object, ("block_blue", -0.1, 0))
    assert T.TASKS["open_drawer"] == (O.move_door_rel, ("base__drawer", 0.12))
    assert T.TASKS["move_slider_right"] == (O.move_door_rel, ("base__slide", -0.15))
    assert T.TASKS["lift_red_block_slider"] == (O.lift_object, ("block_red", 0.03, "table", "plank_link"))
    assert T.TASKS["lift_pink_block_table"] == (O.lift_object, ("block_pink", 0.05, "table", "base_link"))
    assert T.TASKS["place_in_drawer"] == (O.place_object, ("table", "drawer_link"))
    assert T.TASKS["turn_off_led"] == (O.toggle_light, ("led", 1, 0))
    fn, args = T.TASKS["push_into_drawer"]
    assert fn is O.push_object_into
    assert tuple(args[0]) == ("block_red", "block_blue", "block_pink")
    assert args[1:] == ("table", "base_link", "table", "drawer_link")


def test_nothing_fires_without_change():
    assert T.completed_tasks(make_info(), make_info()) == set()


def test_unknown_task_raises():
    with pytest.raises(ValueError, match=r"open_drawr.*envs\.CALVIN_TASKS"):
        ok("open_drawr", make_info(), make_info())
    with pytest.raises(ValueError, match="nope"):
        T.completed_tasks(make_info(), make_info(), ["open_drawer", "nope", "alsonope"])
    with pytest.raises(ValueError, match="'nope'"):
        T.validate_tasks(["open_drawer", "nope", "alsonope"])
    assert T.validate_tasks(["open_drawer", "turn_on_led"]) == ("open_drawer", "turn_on_led")
    assert T.validate_tasks("open_drawer") == ("open_drawer",)


def test_completed_tasks_filter_and_all():
    s, e = make_info(), make_info(drawer=0.2, led=1)
    assert T.completed_tasks(s, e) == {"open_drawer", "turn_on_led"}
    assert T.completed_tasks(s, e, tasks=["open_drawer", "close_drawer"]) == {"open_drawer"}
    assert T.completed_tasks(s, e, tasks=[]) == set()


def test_checks_do_not_mutate_infos():
    s = make_info(drawer=0.0)
    e = make_info(drawer=0.2, block_red=dict(orn=yaw_quat(151)))
    s0, e0 = copy.deepcopy(s), copy.deepcopy(e)
    T.completed_tasks(s, e)
    for a, b in ((s, s0), (e, e0)):
        assert a["robot_info"] == b["robot_info"]
        assert a["scene_info"]["doors"] == b["scene_info"]["doors"]
        for name in UID:
            got, want = a["scene_info"]["movable_objects"][name], b["scene_info"]["movable_objects"][name]
            assert got["contacts"] == want["contacts"]
            assert np.array_equal(got["current_orn"], want["current_orn"])
            assert np.array_equal(got["current_pos"], want["current_pos"])
