"""Unit tests for envs.tasks: the 34-task table and each check kind at its thresholds.

Everything runs on hand-built info dicts (no simulator).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs import tasks as T

# ----------------------------------------------------------------------------
# info builder
# ----------------------------------------------------------------------------

ROBOT, RED, BLUE, PINK, TABLE = 1, 2, 3, 4, 5
BASE, PLANK, DRAWER = -1, 3, 7          # table link indices (base_link is always -1)
FINGER_L, FINGER_R = 10, 11              # robot link indices
UID = {"block_red": RED, "block_blue": BLUE, "block_pink": PINK}
TOP = (TABLE, BASE)


def yaw_quat(deg: float, x_deg: float = 0.0, y_deg: float = 0.0) -> np.ndarray:
    """World quaternion (x, y, z, w) from extrinsic xyz Euler angles in degrees."""
    return Rotation.from_euler("xyz", [x_deg, y_deg, deg], degrees=True).as_quat()


def make_info(**changes) -> dict:
    """A resting scene: three blocks on the table top, everything off/closed.

    Keyword arguments: block names (``block_red=dict(pos=..., orn=..., contacts=...,
    lin_vel=..., ang_vel=...)``, partial), ``robot_contacts``, ``slide``,
    ``drawer``, ``led``, ``lightbulb``.
    """
    blocks = {}
    for i, (name, uid) in enumerate(UID.items()):
        blocks[name] = {
            "uid": uid,
            "current_pos": np.array([-0.1 + 0.1 * i, -0.1, 0.46]),
            "current_orn": yaw_quat(90.0),
            "current_lin_vel": np.zeros(3),
            "current_ang_vel": np.zeros(3),
            "contacts": {TOP},
        }
    keymap = {"pos": "current_pos", "orn": "current_orn", "lin_vel": "current_lin_vel",
              "ang_vel": "current_ang_vel", "contacts": "contacts"}
    for name in UID:
        for k, v in changes.pop(name, {}).items():
            blocks[name][keymap[k]] = np.asarray(v, float) if k != "contacts" else set(v)
    info = {
        "robot_info": {"uid": ROBOT, "contacts": set(changes.pop("robot_contacts", set()))},
        "scene_info": {
            "fixed_objects": {"table": {"uid": TABLE, "links": {
                "base_link": BASE, "plank_link": PLANK, "drawer_link": DRAWER,
                "slide_link": 2, "button_link": 5, "switch_link": 6}}},
            "movable_objects": blocks,
            "doors": {"base__slide": {"current_state": changes.pop("slide", 0.0)},
                      "base__drawer": {"current_state": changes.pop("drawer", 0.0)}},
            "buttons": {"base__button": {"joint_state": 0.0}},
            "switches": {"base__switch": {"joint_state": 0.0}},
            "lights": {"lightbulb": {"logical_state": changes.pop("lightbulb", 0)},
                       "led": {"logical_state": changes.pop("led", 0)}},
        },
    }
    assert not changes, f"unknown builder keys {sorted(changes)}"
    return info


def pos(name: str, dx=0.0, dy=0.0, dz=0.0) -> np.ndarray:
    return make_info()["scene_info"]["movable_objects"][name]["current_pos"] + [dx, dy, dz]


ok = T.is_task_success

# ----------------------------------------------------------------------------
# the table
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
    assert set(T.CHECKS) == {"rotate_object", "push_object", "move_door_rel", "lift_object",
                             "place_object", "push_object_into", "stack_objects",
                             "unstack_objects", "toggle_light"}
    for name, (fn, args) in T.TASKS.items():
        assert callable(fn) and T.CHECKS.get(fn.__name__) is fn, name
        assert getattr(T, fn.__name__) is fn
        assert isinstance(args, tuple)
    # spot-check arguments against the yaml
    assert T.TASKS["rotate_red_block_right"] == (T.rotate_object, ("block_red", -60))
    assert T.TASKS["push_blue_block_left"] == (T.push_object, ("block_blue", -0.1, 0))
    assert T.TASKS["open_drawer"] == (T.move_door_rel, ("base__drawer", 0.12))
    assert T.TASKS["move_slider_right"] == (T.move_door_rel, ("base__slide", -0.15))
    assert T.TASKS["lift_red_block_slider"] == (T.lift_object, ("block_red", 0.03, "table", "plank_link"))
    assert T.TASKS["lift_pink_block_table"] == (T.lift_object, ("block_pink", 0.05, "table", "base_link"))
    assert T.TASKS["place_in_drawer"] == (T.place_object, ("table", "drawer_link"))
    assert T.TASKS["turn_off_led"] == (T.toggle_light, ("led", 1, 0))
    fn, args = T.TASKS["push_into_drawer"]
    assert fn is T.push_object_into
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


# ----------------------------------------------------------------------------
# move_door_rel
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("dq,fires", [(0.1201, True), (0.1199, False), (0.12, False)])
def test_open_drawer_threshold(dq, fires):
    assert ok("open_drawer", make_info(drawer=0.0), make_info(drawer=dq)) is fires


def test_close_drawer_and_slider():
    assert ok("close_drawer", make_info(drawer=0.2), make_info(drawer=0.2 - 0.1201))
    assert not ok("close_drawer", make_info(drawer=0.2), make_info(drawer=0.2 - 0.1199))
    assert not ok("close_drawer", make_info(drawer=0.0), make_info(drawer=0.2))
    assert ok("move_slider_left", make_info(slide=0.0), make_info(slide=0.1501))
    assert not ok("move_slider_left", make_info(slide=0.0), make_info(slide=0.1499))
    assert ok("move_slider_right", make_info(slide=0.28), make_info(slide=0.28 - 0.1501))
    assert not ok("move_slider_right", make_info(slide=0.28), make_info(slide=0.28 - 0.1499))


# ----------------------------------------------------------------------------
# rotate_object
# ----------------------------------------------------------------------------


def _rot(task, dz_deg, *, x=0.0, y=0.0, contacts=(TOP,), dx=0.0):
    s = make_info()
    e = make_info(block_red=dict(orn=yaw_quat(90.0 + dz_deg, x, y), contacts=contacts,
                                 pos=pos("block_red", dx=dx)))
    return ok(task, s, e)


def test_rotate_thresholds():
    assert _rot("rotate_red_block_left", 61)
    assert not _rot("rotate_red_block_left", 59)
    assert _rot("rotate_red_block_right", -61)
    assert not _rot("rotate_red_block_right", -59)
    assert not _rot("rotate_red_block_right", 61)       # wrong direction
    assert not ok("rotate_blue_block_left", make_info(), make_info(block_red=dict(orn=yaw_quat(151))))


def test_rotate_is_relative_to_start_orientation():
    s = make_info(block_red=dict(orn=yaw_quat(-30.0)))
    e = make_info(block_red=dict(orn=yaw_quat(-30.0 + 61)))
    assert ok("rotate_red_block_left", s, e)


def test_rotate_needs_non_robot_contact_at_end():
    assert not _rot("rotate_red_block_left", 61, contacts={(ROBOT, FINGER_L), (ROBOT, FINGER_R)})
    assert not _rot("rotate_red_block_left", 61, contacts=set())
    # robot plus any non-robot body is fine (by uid)
    assert _rot("rotate_red_block_left", 61, contacts={(ROBOT, FINGER_L), (BLUE, -1)})


def test_rotate_tilt_and_movement_limits():
    assert _rot("rotate_red_block_left", 61, x=29)
    assert not _rot("rotate_red_block_left", 61, x=31)
    assert not _rot("rotate_red_block_left", 61, y=31)
    assert _rot("rotate_red_block_left", 61, dx=0.099)
    assert not _rot("rotate_red_block_left", 61, dx=0.101)


# ----------------------------------------------------------------------------
# push_object
# ----------------------------------------------------------------------------


def _push(task, dx, start_contacts=(TOP,), end_contacts=(TOP,)):
    s = make_info(block_red=dict(contacts=start_contacts))
    e = make_info(block_red=dict(pos=pos("block_red", dx=dx), contacts=end_contacts))
    return ok(task, s, e)


def test_push_thresholds():
    assert _push("push_red_block_right", 0.101)
    assert not _push("push_red_block_right", 0.099)
    assert _push("push_red_block_left", -0.101)
    assert not _push("push_red_block_left", -0.099)
    assert not _push("push_red_block_left", 0.101)


def test_push_support_subset_rule():
    R = "push_red_block_right"
    # robot contacts are ignored on both sides
    assert _push(R, 0.101, {TOP, (ROBOT, FINGER_L)}, {TOP, (ROBOT, FINGER_R)})
    # S subset of E: gaining a contact is fine, losing one is not
    assert _push(R, 0.101, {TOP}, {TOP, (BLUE, -1)})
    assert not _push(R, 0.101, {TOP, (BLUE, -1)}, {TOP})
    # compared as (uid, link) pairs: table top -> cabinet floor is not "the same support"
    assert not _push(R, 0.101, {TOP}, {(TABLE, PLANK)})
    # both sets must be non-empty
    assert not _push(R, 0.101, {(ROBOT, FINGER_L)}, {TOP})
    assert not _push(R, 0.101, {TOP}, {(ROBOT, FINGER_L)})


# ----------------------------------------------------------------------------
# lift_object
# ----------------------------------------------------------------------------

HELD = {(ROBOT, FINGER_L), (ROBOT, FINGER_R)}


def _lift(task, dz, start_contacts=(TOP,), end_contacts=HELD, block="block_red"):
    s = make_info(**{block: dict(contacts=start_contacts)})
    e = make_info(**{block: dict(pos=pos(block, dz=dz), contacts=end_contacts)})
    return ok(task, s, e)


def test_lift_table_thresholds():
    assert _lift("lift_red_block_table", 0.051)
    assert not _lift("lift_red_block_table", 0.049)
    assert _lift("lift_pink_block_table", 0.051, block="block_pink")


def test_lift_slider_and_drawer_surfaces():
    assert _lift("lift_red_block_slider", 0.031, start_contacts={(TABLE, PLANK)})
    assert not _lift("lift_red_block_slider", 0.029, start_contacts={(TABLE, PLANK)})
    assert _lift("lift_red_block_drawer", 0.051, start_contacts={(TABLE, DRAWER)})
    assert not _lift("lift_red_block_drawer", 0.049, start_contacts={(TABLE, DRAWER)})
    # the start surface is matched by (uid, link): right body, wrong link fails
    assert not _lift("lift_red_block_table", 0.051, start_contacts={(TABLE, DRAWER)})
    assert not _lift("lift_red_block_drawer", 0.051, start_contacts={TOP})
    assert not _lift("lift_red_block_slider", 0.051, start_contacts={TOP})


def test_lift_end_contacts_only_robot():
    assert _lift("lift_red_block_table", 0.051, end_contacts={(ROBOT, FINGER_L)})
    assert not _lift("lift_red_block_table", 0.051, end_contacts=HELD | {(BLUE, -1)})
    assert not _lift("lift_red_block_table", 0.051, end_contacts=HELD | {TOP})
    assert not _lift("lift_red_block_table", 0.051, end_contacts=set())  # thrown, not held


def test_lift_allows_robot_contact_at_start():
    # calvin_env HEAD has the "robot not touching at start" condition commented out
    assert _lift("lift_red_block_table", 0.051, start_contacts={TOP, (ROBOT, FINGER_L)})


# ----------------------------------------------------------------------------
# place_object
# ----------------------------------------------------------------------------


def _place(task, *, robot_start=frozenset({(RED, -1)}), red_start=HELD,
           robot_end=frozenset(), red_end=frozenset({(TABLE, PLANK)})):
    s = make_info(robot_contacts=robot_start,
                  block_red=dict(pos=pos("block_red", dz=0.1), contacts=red_start))
    e = make_info(robot_contacts=robot_end, block_red=dict(contacts=red_end))
    return ok(task, s, e)


def test_place_in_slider_and_drawer():
    assert _place("place_in_slider")
    assert not _place("place_in_drawer")
    assert _place("place_in_drawer", red_end={(TABLE, DRAWER)})
    assert not _place("place_in_slider", red_end={TOP})
    # other end contacts of the block and of the robot do not matter
    assert _place("place_in_slider", red_end={(TABLE, PLANK), (BLUE, -1)}, robot_end={TOP})


def test_place_start_conditions():
    # robot touches two bodies at start
    assert not _place("place_in_slider", robot_start={(RED, -1), TOP})
    # robot touches one body, but it is the table, not a block
    assert not _place("place_in_slider", robot_start={TOP})
    # robot touches nothing
    assert not _place("place_in_slider", robot_start=set())
    # the held block touches something besides the robot
    assert not _place("place_in_slider", red_start=HELD | {(BLUE, -1)})
    # two contact points on the same block are one body
    assert _place("place_in_slider", robot_start={(RED, -1), (RED, 0)})


def test_place_robot_must_release():
    assert not _place("place_in_slider", robot_end={(RED, -1)}, red_end={(TABLE, PLANK), (ROBOT, FINGER_L)})


# ----------------------------------------------------------------------------
# push_object_into
# ----------------------------------------------------------------------------


def _into(start=frozenset({TOP}), end=frozenset({(TABLE, DRAWER)}), block="block_red"):
    s = make_info(**{block: dict(contacts=start)})
    e = make_info(**{block: dict(contacts=end)})
    return ok("push_into_drawer", s, e)


def test_push_into_drawer():
    assert _into()
    assert _into(block="block_pink")
    assert _into(end={(TABLE, DRAWER), (BLUE, -1)})
    assert not _into(end={TOP})
    # start must be exactly the table top
    assert not _into(start={(TABLE, PLANK)})
    assert not _into(start={TOP, (BLUE, -1)})
    assert not _into(start={TOP, (ROBOT, FINGER_L)})


def test_push_into_drawer_robot_check_never_fires():
    # CALVIN's "robot not touching" test compares a uid with (uid, link) pairs,
    # so the robot touching the block at the end does not prevent success.
    assert _into(end={(TABLE, DRAWER), (ROBOT, FINGER_L)})


# ----------------------------------------------------------------------------
# stack / unstack
# ----------------------------------------------------------------------------


def _stack(*, red_start=HELD, red_end=frozenset({(BLUE, -1)}), lin=(0, 0, 0), ang=(0, 0, 0)):
    s = make_info(block_red=dict(contacts=red_start, pos=pos("block_blue", dz=0.08)))
    e = make_info(block_red=dict(contacts=red_end, pos=pos("block_blue", dz=0.04),
                                 lin_vel=lin, ang_vel=ang),
                  block_blue=dict(contacts={TOP, (RED, -1)}))
    return ok("stack_block", s, e)


def test_stack():
    assert _stack()
    assert _stack(red_start={TOP})                        # slid/placed from the table also counts
    assert _stack(lin=(0.99, -0.99, 0.99), ang=(-0.99, 0.99, 0.99))
    assert not _stack(lin=(0, 1.01, 0))
    assert not _stack(ang=(0, 0, -1.01))
    assert not _stack(lin=(1.0, 0, 0))                   # strict: |v| < 1
    assert not _stack(red_end={(BLUE, -1), (ROBOT, FINGER_L)})   # still held
    assert not _stack(red_end={(BLUE, -1), TOP})         # leaning on the table
    assert not _stack(red_start={(PINK, -1)})            # already touching a block at start
    assert not _stack(red_end=HELD)


def _unstack(*, red_start=frozenset({(BLUE, -1)}), red_end=HELD, lin=(0, 0, 0), ang=(0, 0, 0)):
    s = make_info(block_red=dict(contacts=red_start, pos=pos("block_blue", dz=0.04),
                                 lin_vel=lin, ang_vel=ang),
                  block_blue=dict(contacts={TOP, (RED, -1)}))
    e = make_info(block_red=dict(contacts=red_end, pos=pos("block_blue", dz=0.1)))
    return ok("unstack_block", s, e)


def test_unstack():
    assert _unstack()
    assert _unstack(red_end={TOP})
    assert _unstack(lin=(0.99, 0, 0), ang=(0, 0.99, 0))
    assert not _unstack(lin=(0, 0, 1.01))                # start velocity is the one checked
    assert not _unstack(ang=(1.01, 0, 0))
    assert not _unstack(red_end={(BLUE, -1), (ROBOT, FINGER_L)})
    assert not _unstack(red_start={(BLUE, -1), (ROBOT, FINGER_L)})  # not only blocks at start
    assert not _unstack(red_start={TOP})


# ----------------------------------------------------------------------------
# toggle_light
# ----------------------------------------------------------------------------


def test_toggle_light():
    assert ok("turn_on_led", make_info(led=0), make_info(led=1))
    assert not ok("turn_on_led", make_info(led=1), make_info(led=1))
    assert not ok("turn_on_led", make_info(led=0), make_info(led=0))
    assert ok("turn_off_led", make_info(led=1), make_info(led=0))
    assert ok("turn_on_lightbulb", make_info(lightbulb=0), make_info(lightbulb=1))
    assert ok("turn_off_lightbulb", make_info(lightbulb=1), make_info(lightbulb=0))
    assert not ok("turn_off_lightbulb", make_info(led=1), make_info(led=0))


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
