"""Unit tests for envs.oracles: each check kind at its thresholds, through the task table.

Everything runs on hand-built info dicts (no simulator; the builder is in tests/conftest.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    BLUE,
    DRAWER,
    FINGER_L,
    FINGER_R,
    PINK,
    PLANK,
    RED,
    ROBOT,
    TABLE,
    TOP,
    make_info,
    yaw_quat,
)

from envs import tasks as T


def pos(name: str, dx=0.0, dy=0.0, dz=0.0) -> np.ndarray:
    return make_info()["scene_info"]["movable_objects"][name]["current_pos"] + [dx, dy, dz]


ok = T.is_task_success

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
