"""Scripted skills for the articulated parts: drawer, sliding door, button (LED), switch (bulb).

Every skill has the same shape: get clear of the furniture, come down next to the part's handle (from above or
from in front of it), then push (or pull) it closed loop -- each step the target is re-aimed at the handle's
current position, a little ahead of it along the push direction -- until the joint has moved far enough (or the
light toggled). If the hand loses the handle on the way (a perturbation, a slip), the skill backs off and starts
over from the approach.

Moves use ``motion.track`` with the goal clipped into the workspace box, an integral term against the IK's steady
error of up to ~1 cm near the edge of the arm's reach (the switch at x = 0.30, the far side of the door; ``IK_BIAS``)
and an early end once the TCP stalls with the integral term used up (``PATIENCE``). Defined here: ``push``
(closed-loop pushing or pulling of a moving handle), ``tilted_euler`` (TCP pointing down, tipped toward +y) and
``fingertip_edges``.
"""

from __future__ import annotations

import numpy as np

from envs.experts import landmarks
from envs.experts.motion import CLOSE, OPEN, down_euler, hold_pose, servo_action, tcp_position, track
from envs.robot import WORKSPACE_HIGH, WORKSPACE_LOW
from envs.scene import CABINET_TOP, CABINET_Y, DRAWER_KNOB, SLIDE_HANDLE_SIZE, SWITCH_AXIS, SWITCH_LEVER, SWITCH_ON

KNOB_GRASP_YAW = np.pi / 2  # fingers along world x, across the knob's 2 cm width
# Pushing yaw: fingers close along world x, so the hand's 20 cm length lies along x and its 6.4 cm thickness
# along y (it stays out of the cabinet roof when pushing the door handle); closed fingers are 2 cm deep along y.
PUSH_YAW = np.pi / 2
APPROACH = 0.08  # metres above a target before descending onto it
FINGER_TIP = 0.013  # the fingertips reach this far below the TCP
FINGER_HALF_DEPTH = 0.010  # half the fingers' 2 cm width, along world y at PUSH_YAW
FINGER_HALF_THICK = 0.012  # half the closed fingers' 2 x 1.2 cm, along world x at PUSH_YAW
ATTEMPTS = 3  # approaches before a skill gives up
SAFE_Z = 0.60  # TCP height at which the hand travels over the table, blocks, button and door
IK_BIAS = 0.02  # m per axis the integral term may shift a move's target by (motion.track's max_bias)
PATIENCE = 2  # settled steps without getting closer before a move ends (unreachable, blocked, bias used up)

AXIS = np.array(SWITCH_AXIS)


# --- shared helpers -------------------------------------------------------------------------------------------
def tilted_euler(yaw: float, tilt: float) -> np.ndarray:
    """TCP Euler of ``down_euler(yaw)`` tipped by ``tilt`` rad about world x: the fingers point down and toward +y.

    The fingers then point along (0, sin tilt, -cos tilt) and the hand leans back toward the robot: this reaches
    farther from the base (the switch at x = 0.30 is out of reach pointing straight down) and keeps the hand out
    of the cabinet roof while the fingertips are at the door handle.
    """
    c, s = np.cos(tilt), np.sin(tilt)
    tip = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    cy, sy = np.cos(yaw), np.sin(yaw)
    down = np.array([[cy, sy, 0], [sy, -cy, 0], [0, 0, -1]])  # Rz(yaw) @ Rx(pi)
    r = tip @ down
    return np.array([np.arctan2(r[2, 1], r[2, 2]), -np.arcsin(r[2, 0]), np.arctan2(r[1, 0], r[0, 0])])


def fingertip_edges(tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets from the TCP of the closed fingers' front (+y) and back tip edges, at PUSH_YAW tipped by ``tilt``."""
    along = np.array([0.0, np.sin(tilt), -np.cos(tilt)])  # finger direction
    front = np.array([0.0, np.cos(tilt), np.sin(tilt)])  # normal of the fingers' front face
    return FINGER_TIP * along + FINGER_HALF_DEPTH * front, FINGER_TIP * along - FINGER_HALF_DEPTH * front


def _joint(env, name: str) -> float:
    return env.table.articulation()[name]


def _clear(env, euler, gripper):
    """Leave the sliding cabinet toward the robot if the hand is inside it, then rise to travel height."""
    pos = tcp_position(env)
    if pos[1] > CABINET_Y[0] - 0.02 and pos[2] < CABINET_TOP + 0.05:
        yield from track(env, (pos[0], CABINET_Y[0] - 0.06, pos[2]), euler, gripper, tolerance=0.02, max_steps=40,
                         max_bias=IK_BIAS, patience=PATIENCE, clip_to_workspace=True)
    pos = tcp_position(env)
    if pos[2] < SAFE_Z - 0.01:
        yield from track(env, (pos[0], pos[1], SAFE_Z), euler, gripper, tolerance=0.02, max_steps=40,
                         max_bias=IK_BIAS, patience=PATIENCE, clip_to_workspace=True)


def _approach(env, target, euler, gripper, entry=(0.0, 0.0, APPROACH), travel_z=SAFE_Z, tolerance=0.005):
    """Travel at ``travel_z`` (or higher) to over the entry point ``target + entry``, go down to it, then move
    onto the target (from above by default; an entry in front of a face makes the last move a horizontal one).

    A target behind the cabinet's front (the switch) is approached from in front of it: travelling diagonally the
    fingers would catch the cabinet's side wall and roof edge.
    """
    target = np.asarray(target, dtype=float)
    start = target + np.asarray(entry, float)
    over = np.array([start[0], start[1], max(start[2], travel_z)])
    front_y = CABINET_Y[0] - 0.03
    if over[1] > front_y:
        yield from track(env, (over[0], front_y, max(over[2], tcp_position(env)[2])), euler, gripper,
                         tolerance=0.02, max_steps=60, max_bias=IK_BIAS, patience=PATIENCE, clip_to_workspace=True)
    yield from track(env, over, euler, gripper, tolerance=0.015, max_steps=80, max_bias=IK_BIAS, patience=PATIENCE,
                     clip_to_workspace=True)
    if over[2] - start[2] > 0.005:
        yield from track(env, start, euler, gripper, tolerance=0.01, max_steps=40, max_bias=IK_BIAS,
                         patience=PATIENCE, clip_to_workspace=True)
    yield from track(env, target, euler, gripper, tolerance=tolerance, max_steps=40, max_bias=IK_BIAS,
                     patience=PATIENCE, clip_to_workspace=True)


def push(env, contact, direction, done, euler, *, press=(0, 0, 0), lead=0.03, speed=0.6, lost=0.025, max_steps=150,
         slipped=lambda: False, gripper=CLOSE):
    """Push a handle along ``direction`` until ``done()``; returns whether it got there.

    ``contact()`` is the TCP position at which the closed fingers touch the handle's face, re-read every step (it
    moves with the handle). The target runs ``lead`` metres ahead of it along ``direction`` (plus ``press`` into
    the face), so the fingers keep pushing at the handle's pace. Gives up when the TCP strays more than ``lost``
    metres from the contact across the push direction or falls behind it (the handle escaped the fingers), gets
    1.5 cm ahead of it (slipped past it), or when ``slipped()`` says the fingers are on the wrong side of it.
    """
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    for _ in range(max_steps):
        if done():
            return True
        c = contact()
        error = tcp_position(env) - c
        along = float(error @ direction)
        # The fingers cannot get ahead of the face they push (or of the knob they hold) unless they slipped past it.
        if np.linalg.norm(error - along * direction) > lost or not -lost < along < 0.015 or slipped():
            return False
        target = np.clip(c + lead * direction + np.asarray(press), WORKSPACE_LOW, WORKSPACE_HIGH)
        yield servo_action(env, target, euler, gripper, speed)
    return False


def _retreat(env, offset, euler, gripper=CLOSE):
    """Back off by ``offset`` from where the hand is (a short move; it need not get all the way)."""
    yield from track(env, tcp_position(env) + np.asarray(offset), euler, gripper, tolerance=0.02, max_steps=20,
                     max_bias=IK_BIAS, patience=PATIENCE, clip_to_workspace=True)


# --- drawer ---------------------------------------------------------------------------------------------------
DRAWER_TILT = 0.25  # fingers tipped toward the drawer: the hand leans back, clear of the table top's front edge


def open_drawer(env):
    """Grasp the knob and pull it toward the robot, following the knob, until the drawer is open."""
    euler = tilted_euler(KNOB_GRASP_YAW, DRAWER_TILT)
    q0 = _joint(env, "base__drawer")
    done = lambda: _joint(env, "base__drawer") > min(q0 + 0.16, 0.21)
    # 2.5 cm from the knob's tip, 3.5 cm from the drawer front: a grasp that lands a centimetre off still holds.
    grasp = lambda: landmarks.drawer_knob(env) + np.array([0.0, -0.005, 0.0])

    yield from _clear(env, euler, OPEN)
    for _ in range(ATTEMPTS):
        yield from _approach(env, grasp(), euler, OPEN, travel_z=0.45)
        yield from hold_pose(env, 12, CLOSE, grasp(), euler)
        # The target leads the held knob by `lead`; lost when the knob no longer follows the fingers.
        if (yield from push(env, grasp, (0, -1, 0), done, euler, lead=0.03, speed=0.6, max_steps=80, gripper=CLOSE)):
            break
        yield from hold_pose(env, 10, OPEN)
        yield from _retreat(env, (0, 0, 0.06), euler, OPEN)
    yield from hold_pose(env, 10, OPEN)
    yield from _retreat(env, (0, 0, APPROACH), euler, OPEN)


def close_drawer(env):
    """Push the drawer's front wall (beside the knob) toward +y with closed fingers."""
    euler = down_euler(PUSH_YAW)
    q0 = _joint(env, "base__drawer")
    # 0.16 of travel (the oracle wants 0.12), or shut: the table top's edge stops the fingers there.
    done = lambda: _joint(env, "base__drawer") < max(q0 - 0.16, 0.005)

    def contact():
        knob = landmarks.drawer_knob(env)
        front = knob[1] + DRAWER_KNOB[1][1] / 2  # the knob sticks out of the front face by its own length
        # 5 cm beside the knob, fingertips 7 mm above the knob's centre line (mid-height of the front wall).
        return np.array([knob[0] - 0.05, front - FINGER_HALF_DEPTH - 0.003, knob[2] + 0.007 + FINGER_TIP])

    yield from _clear(env, euler, CLOSE)
    for _ in range(ATTEMPTS):
        yield from _approach(env, contact() - [0, 0.01, 0], euler, CLOSE, travel_z=0.45, tolerance=0.008)
        if (yield from push(env, contact, (0, 1, 0), done, euler, lead=0.03, speed=0.7, max_steps=120)):
            break
        yield from _retreat(env, (0, -0.03, 0.05), euler)
    yield from _retreat(env, (0, -0.03, 0.06), euler)


# --- sliding door ---------------------------------------------------------------------------------------------
SLIDER_TILT = 0.3  # fingers tipped toward the door: the hand stays in front of the cabinet roof (y >= 0.03)


def _move_slider(env, sign: int):
    """sign +1: door toward -x (joint +q, 'left'); -1: toward +x ('right'). Push the handle's trailing side."""
    euler = tilted_euler(PUSH_YAW, SLIDER_TILT)
    q0 = _joint(env, "base__slide")
    target_q = np.clip(q0 + sign * 0.19, 0.004, env.cfg.slide_max - 0.004)
    done = lambda: sign * (_joint(env, "base__slide") - target_q) >= 0
    direction = np.array([-sign, 0.0, 0.0])
    front_edge, _ = fingertip_edges(SLIDER_TILT)

    def contact():
        handle = landmarks.slide_handle(env)
        side = SLIDE_HANDLE_SIZE[0] / 2 + FINGER_HALF_THICK + 0.003
        # The fingers' front tip edge 3 mm in front of the door plate (y 0.015), the tips 1 cm above the handle's
        # bottom: the tipped fingers then cover the handle's side face over its height.
        y = handle[1] + SLIDE_HANDLE_SIZE[1] / 2 - 0.003 - front_edge[1]
        return np.array([handle[0] + sign * side, y, handle[2] - SLIDE_HANDLE_SIZE[2] / 2 + 0.01 + FINGER_TIP])

    yield from _clear(env, euler, CLOSE)
    for _ in range(ATTEMPTS):
        yield from _approach(env, contact() + [sign * 0.01, 0, 0], euler, CLOSE, travel_z=0.62, tolerance=0.008)
        if (yield from push(env, contact, direction, done, euler, lead=0.03, speed=0.7, max_steps=150)):
            break
        yield from _retreat(env, (sign * 0.03, -0.03, 0.0), euler)
    yield from _retreat(env, (sign * 0.02, -0.05, 0.0), euler)


def move_slider_left(env):
    yield from _move_slider(env, +1)


def move_slider_right(env):
    yield from _move_slider(env, -1)


# --- button and LED -------------------------------------------------------------------------------------------
def _press_button(env):
    """Press the button from above until the LED toggles (its rising edge past the midpoint), then release."""
    euler = down_euler(PUSH_YAW)
    led0 = env.table.lights["led"]
    done = lambda: env.table.lights["led"] != led0
    contact = lambda: landmarks.button_top(env) + [0, 0, FINGER_TIP]

    yield from _clear(env, euler, CLOSE)
    for _ in range(ATTEMPTS):
        yield from _approach(env, contact() + [0, 0, 0.01], euler, CLOSE, entry=(0, 0, 0.05), travel_z=0.54,
                             tolerance=0.008)
        if (yield from push(env, contact, (0, 0, -1), done, euler, lead=0.02, speed=0.5, max_steps=60)):
            break
        # No toggle: the button is back up (released too early) or the fingers missed it; lift and try again.
        yield from _retreat(env, (0, 0, 0.04), euler)
    yield from _retreat(env, (0, 0, 0.06), euler)


def turn_on_led(env):
    yield from _press_button(env)


def turn_off_led(env):
    yield from _press_button(env)


# --- switch and lightbulb -------------------------------------------------------------------------------------
SWITCH_TILT = 0.7  # fingers tipped 40 deg toward the wall: at x = 0.30 the switch is out of reach straight down


def _lever(env):
    """Centre of the switch lever and its half sizes (the lever box is world-aligned; it slides along AXIS)."""
    return landmarks.switch_lever(env), np.array(SWITCH_LEVER[1]) / 2


def turn_on_lightbulb(env):
    """The fingers' front tip edge low on the lever's front face; push up the tilted axis, pressing into the face."""
    euler = tilted_euler(PUSH_YAW, SWITCH_TILT)
    done = lambda: _joint(env, "base__switch") > SWITCH_ON + 0.022
    front_edge, _ = fingertip_edges(SWITCH_TILT)

    def contact():
        center, half = _lever(env)
        # 3 mm above the face's bottom edge: a finger that drifts up onto the lever's top would push it back down.
        return center + [0, -half[1] - 0.002, -half[2] + 0.003] - front_edge

    def slipped():  # the front tip edge is above the lever's top, over it
        center, half = _lever(env)
        tip = tcp_position(env) + front_edge
        return tip[2] > center[2] + half[2] - 0.002 and tip[1] > center[1] - half[1]

    yield from _clear(env, euler, CLOSE)
    for _ in range(ATTEMPTS):
        # Down in front of the lever, then onto its face horizontally: a finger that came down from above a little
        # too far back would land on the lever's top.
        yield from _approach(env, contact() - [0, 0.005, 0], euler, CLOSE, entry=(0, -0.03, 0), travel_z=0.62)
        # Along the axis, 5 mm into the face: the lever slides up with the fingers, no rubbing.
        if (yield from push(env, contact, AXIS, done, euler, press=(0, 0.005, 0), lead=0.03, speed=0.5, max_steps=80,
                            slipped=slipped)):
            break
        yield from _retreat(env, (0, -0.04, 0.0), euler)
    yield from _retreat(env, (0, -0.04, 0.02), euler)


def turn_off_lightbulb(env):
    """The fingers' back tip edge on the lever's top face; push it back down the tilted axis."""
    euler = tilted_euler(PUSH_YAW, SWITCH_TILT)
    done = lambda: _joint(env, "base__switch") < SWITCH_ON - 0.024
    _, back_edge = fingertip_edges(SWITCH_TILT)

    def contact():
        center, half = _lever(env)
        return center + [0, -0.005, half[2]] - back_edge

    yield from _clear(env, euler, CLOSE)
    for _ in range(ATTEMPTS):
        # From the front and just above: the lever's top at full travel is near the edge of the arm's reach.
        yield from _approach(env, contact() + [0, 0, 0.005], euler, CLOSE, entry=(0, -0.04, 0.02), travel_z=0.62)
        if (yield from push(env, contact, -AXIS, done, euler, press=(0, 0, -0.005), lead=0.03, speed=0.5,
                            max_steps=80)):
            break
        yield from _retreat(env, (0, 0, 0.04), euler)
    yield from _retreat(env, (0, -0.02, 0.05), euler)


SKILLS = {
    "open_drawer": open_drawer,
    "close_drawer": close_drawer,
    "move_slider_left": move_slider_left,
    "move_slider_right": move_slider_right,
    "turn_on_led": turn_on_led,
    "turn_off_led": turn_off_led,
    "turn_on_lightbulb": turn_on_lightbulb,
    "turn_off_lightbulb": turn_off_lightbulb,
}
