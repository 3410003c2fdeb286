"""Markov skills for the articulated parts: drawer, sliding door, button (LED) and switch (bulb).

The geometry (where the fingers touch each handle, the hand's tilts, entry directions, travel heights) is the
scripted expert's (``envs/experts/articulated.py``); what differs is that nothing is planned: each frame the skill
reads where the handle is (the view's layout), whether the hand is at it, and whether the task's end state shows
(the light is in the asked state), and acts on that alone.
"""

from __future__ import annotations

import numpy as np

from envs.experts.articulated import (AXIS, DRAWER_TILT, FINGER_HALF_DEPTH, FINGER_TIP, KNOB_GRASP_YAW, PUSH_YAW,
                                      SLIDER_TILT, SWITCH_TILT, fingertip_edges, tilted_euler)
from envs.experts.markov.moves import approach, block_in_fingers, engaged, in_cabinet_front, push_along
from envs.experts.markov.view import CLOSE, OPEN, View, move_toward, stay
from envs.experts.motion import down_euler
from envs.scene import CABINET_TOP, CABINET_Y, DRAWER_KNOB, SLIDE_HANDLE_SIZE, SWITCH_LEVER

FINGERS_OPEN = 0.07  # a gap above this counts as open
KNOB_HELD = 0.012  # closed on the 2 cm knob the gap stays above this; closed on nothing it goes to zero
GRASP_REACH = 0.008  # m from the grasp point at which the fingers close


# --- a block left between the fingers -------------------------------------------------------------------------
def let_go(view: View) -> np.ndarray | None:
    """For skills that work with closed fingers: a block between them is let go first (the fingers open where
    they are), then the open hand leaves it (out of the cabinet toward the robot, else up); None if none is."""
    if not block_in_fingers(view):
        return None
    if view.gripper < 0 or view.width < FINGERS_OPEN:
        return stay(view, view.euler, OPEN)
    tcp = view.tcp
    if in_cabinet_front(view) and tcp[2] < CABINET_TOP + 0.05:
        return move_toward(view, (tcp[0], CABINET_Y[0] - 0.06, tcp[2]), view.euler, OPEN, speed=0.6)
    return move_toward(view, tcp + [0.0, 0.0, 0.05], view.euler, OPEN, speed=0.6)


# --- drawer ---------------------------------------------------------------------------------------------------
# Travel height to the drawer front: a hand that starts low (at the cabinet, beside a block) rises to it before it
# travels; at the scripted expert's 0.45 the fingertips would skim the table top and catch the button (top 0.47)
# or a block. 0.56 is blocks.SAFE_Z: the fingertips clear a stacked block.
DRAWER_TRAVEL_Z = 0.56
def open_drawer(view: View) -> np.ndarray:
    """Grasp the knob and pull toward the robot."""
    euler = tilted_euler(KNOB_GRASP_YAW, DRAWER_TILT)
    grasp = view.parts["drawer_handle"] + np.array([0.0, -0.005, 0.0])
    near = view.distance(grasp)
    release = let_go(view)
    if release is not None:
        return release
    if view.gripper < 0 and near < 0.02:
        if view.width > 0.03:  # still closing
            return stay(view, euler, CLOSE)
        if view.width > KNOB_HELD:  # holding the knob: pull
            return push_along(view, grasp, (0, -1, 0), euler, CLOSE, lead=0.03, speed=0.6)
        return stay(view, euler, OPEN)  # closed on nothing: let go, then come again
    if near < GRASP_REACH and view.turned_to(euler, 0.1):
        return stay(view, euler, CLOSE if view.width > FINGERS_OPEN else OPEN)
    return approach(view, grasp, euler, OPEN, travel_z=DRAWER_TRAVEL_Z, leg=0.015)


def close_drawer(view: View) -> np.ndarray:
    """Push the drawer's front wall (beside the knob) toward +y with closed fingers."""
    euler = down_euler(PUSH_YAW)
    knob = view.parts["drawer_handle"]
    front = knob[1] + DRAWER_KNOB[1][1] / 2
    contact = np.array([knob[0] - 0.05, front - FINGER_HALF_DEPTH - 0.003, knob[2] + 0.007 + FINGER_TIP])
    release = let_go(view)
    if release is not None:
        return release
    if engaged(view, contact, (0, 1, 0)):
        return push_along(view, contact, (0, 1, 0), euler, CLOSE, lead=0.03, speed=0.7)
    return approach(view, contact - [0, 0.01, 0], euler, CLOSE, travel_z=DRAWER_TRAVEL_Z, leg=0.012)


# --- sliding door ---------------------------------------------------------------------------------------------
def _move_slider(view: View, sign: int) -> np.ndarray:
    """sign +1: the door toward -x (left); -1: toward +x. The fingers push the handle's trailing side."""
    euler = tilted_euler(PUSH_YAW, SLIDER_TILT)
    handle = view.parts["slide_handle"]
    front_edge, _ = fingertip_edges(SLIDER_TILT)
    side = SLIDE_HANDLE_SIZE[0] / 2 + 0.012 + 0.003
    y = handle[1] + SLIDE_HANDLE_SIZE[1] / 2 - 0.003 - front_edge[1]
    contact = np.array([handle[0] + sign * side, y, handle[2] - SLIDE_HANDLE_SIZE[2] / 2 + 0.01 + FINGER_TIP])
    direction = (-sign, 0.0, 0.0)
    release = let_go(view)
    if release is not None:
        return release
    if engaged(view, contact, direction, across=0.015):
        return push_along(view, contact, direction, euler, CLOSE, lead=0.03, speed=0.7)
    return approach(view, contact + [sign * 0.01, 0, 0], euler, CLOSE, travel_z=0.62, leg=0.012)


def move_slider_left(view: View) -> np.ndarray:
    return _move_slider(view, +1)


def move_slider_right(view: View) -> np.ndarray:
    return _move_slider(view, -1)


# --- button and LED -------------------------------------------------------------------------------------------
BUTTON_BOTTOM = 0.017  # button travel (of 0.02) past which it is held down: release it to press it again


def _press_button(view: View, led_goal: int) -> np.ndarray:
    """Press from above until the LED is in the asked state; a press that did not toggle it is released first."""
    euler = down_euler(PUSH_YAW)
    contact = view.parts["button_top"] + np.array([0.0, 0.0, FINGER_TIP])
    over = contact + np.array([0.0, 0.0, 0.06])
    release = let_go(view)
    if release is not None:
        return release
    if view.led == led_goal or (view.button > BUTTON_BOTTOM and view.xy_distance(contact) < 0.02):
        return move_toward(view, over, euler, CLOSE)
    if engaged(view, contact, (0, 0, -1), across=0.01, behind=0.02, ahead=0.03):
        return push_along(view, contact, (0, 0, -1), euler, CLOSE, lead=0.02, speed=0.5)
    return approach(view, contact + [0, 0, 0.01], euler, CLOSE, entry=(0, 0, 0.05), travel_z=0.54, leg=0.01)


def turn_on_led(view: View) -> np.ndarray:
    return _press_button(view, 1)


def turn_off_led(view: View) -> np.ndarray:
    return _press_button(view, 0)


# --- switch and lightbulb -------------------------------------------------------------------------------------
def turn_on_lightbulb(view: View) -> np.ndarray:
    """The fingers' front tip edge low on the lever's front face, pushing up the tilted axis."""
    euler = tilted_euler(PUSH_YAW, SWITCH_TILT)
    front_edge, _ = fingertip_edges(SWITCH_TILT)
    center, half = view.parts["switch_lever"], np.array(SWITCH_LEVER[1]) / 2
    contact = center + [0, -half[1] - 0.002, -half[2] + 0.003] - front_edge
    tip = view.tcp + front_edge
    over_top = tip[2] > center[2] + half[2] - 0.002 and tip[1] > center[1] - half[1]
    release = let_go(view)
    if release is not None:
        return release
    if engaged(view, contact, AXIS, across=0.012) and not over_top:
        return push_along(view, contact, AXIS, euler, CLOSE, lead=0.03, press=(0, 0.005, 0), speed=0.5)
    return approach(view, contact - [0, 0.005, 0], euler, CLOSE, entry=(0, -0.03, 0), travel_z=0.62)


def turn_off_lightbulb(view: View) -> np.ndarray:
    """The fingers' back tip edge on the lever's top face, pushing down the tilted axis."""
    euler = tilted_euler(PUSH_YAW, SWITCH_TILT)
    _, back_edge = fingertip_edges(SWITCH_TILT)
    center, half = view.parts["switch_lever"], np.array(SWITCH_LEVER[1]) / 2
    contact = center + [0, -0.005, half[2]] - back_edge
    release = let_go(view)
    if release is not None:
        return release
    if engaged(view, contact, -AXIS, across=0.012):
        return push_along(view, contact, -AXIS, euler, CLOSE, lead=0.03, press=(0, 0, -0.005), speed=0.5)
    return approach(view, contact + [0, 0, 0.005], euler, CLOSE, entry=(0, -0.04, 0.02), travel_z=0.62)


SKILLS = {skill.__name__: skill for skill in (open_drawer, close_drawer, move_slider_left, move_slider_right,
                                              turn_on_led, turn_off_led, turn_on_lightbulb, turn_off_lightbulb)}
