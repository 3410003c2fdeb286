"""Scripted skills for block motions on the table: rotate a block left / right, push it left / right, push a block
over the table's front edge into the open drawer.

Rotate: a top-down grasp across the block's side, a lift of 2.5 cm (the block touches only the robot, so the
oracle cannot fire while it is held, and the hand clears the sliding door), a turn of the TCP yaw by ROTATE_ANGLE
(the grasp yaw is chosen so that wrist joint 7 stays in range), down to just above the table and open: the block
drops a few millimetres and the oracle fires with the fingers already off it. If a neighbour, the button or the
table's edge is in the way of the turning block, the block is carried a few centimetres away first (the oracle
allows 10 cm).

Push: the closed fingers press on the block's side a few millimetres above the table top. A small planner picks
the block's path (straight, slanted, or in two legs) clear of the other blocks, the button's base plate and the
table's edges, with room for the fingers behind the block; each leg is pushed closed loop (the pusher's velocity
is re-aimed at the block every step). The fingers' pushing face is set square to the block's face, so that the
block slides without turning. Push left / right speeds up for the last centimetres and lets go when the block's
predicted slide carries it past 0.1 m: the robot no longer touches it when the oracle fires (a following
push_into_drawer needs the block to start touching only the table top). A block the fingers cannot get behind
(out of reach, against the sliding door) or cannot push clear of obstacles (a long block resting against the
button's plate, scene B) is first slid, held in the hand on the table top and turned if need be, to where they
can.

Moves use ``motion.track`` with an integral term against the IK's offset near the edge of the reach (1.4 cm at
x = 0.37 on the table top; ``IK_BIAS``, smaller on the way down, ``LANDING_BIAS``) and give up after ``PATIENCE``
settled steps without progress. Footprints here are oriented rectangles in the table plane (``Box``,
``boxes_overlap``), unlike pick_place's 3-D boxes; ``motion.predicted_j7`` gives wrist joint 7 after a yaw change,
to pick a turning direction that keeps it in range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from envs.experts import landmarks
from envs.experts.motion import (CLOSE, J7_LIMIT, OPEN, Actions, commanded_pose, down_euler, gripper_width, hold,
                                 predicted_j7, safe_yaw, servo_action, tcp_position, track, turn_cost)
from envs.robot import BASE_POSITION, MAX_REL_POS, wrap_angle
from envs.scene import CABINET_Y, DRAWER_SIZE, SLIDE_HANDLE_SIZE, TABLE_TOP

COLORS = ("red", "blue", "pink")
STEP_TIME = 8 / 240  # seconds per control step

# --- geometry of the hand (envs/robot.py) and the table (envs/scene.py) ---------------------------------------
FINGERS_HALF = np.array([0.012, 0.010])  # closed fingers: 2 x 1.2 cm along the closing axis, 2 cm across it
FINGER_OPEN_HALF_GAP = 0.04  # open, the fingers' inner faces are 4 cm either side of the TCP
HAND_HALF = np.array([0.10, 0.032])  # the hand body: 20 cm along the closing axis, 6.4 cm across, 7.4 cm up
TABLE_HALF_X, TABLE_FRONT_Y = 0.44, -0.18
DOOR_FRONT_Y = CABINET_Y[0] - 0.015  # the sliding door's front face (the door spans z 0.445-0.555)
SWITCH_COLUMN_Y = 0.075  # front of the switch column (z up to 0.50, under the hand)
BACK_WALL_Y = CABINET_Y[1]
BUTTON_PLATE_HALF = 0.035  # the button's 7 x 7 cm base plate, 6 mm high (part of the table's base link)
REACH = 0.78  # m from the robot base's axis, horizontally: past it the IK leaves the TCP cm off its target
SAFE_Z = 0.56  # TCP height for travelling over blocks and button (fingertips 6.7 cm over the blocks' tops)
APPROACH = 0.045  # TCP height over a block's centre where the last, vertical part of a descent starts
EDGE_CENTER_MARGIN = 0.025  # a pushed block's centre stays this far inside the table's left / right edges
FRONT_MARGIN = 0.015  # and its front face this far behind the front edge (a block there is easily knocked off)

# --- rotate -----------------------------------------------------------------------------------------------------
ROTATE_ANGLE = 1.5  # rad; the oracle needs more than 60 deg (1.05 rad)
ROTATE_LIFT = 0.025  # the held block turns this high: the hand's underside then clears the door's top
RELEASE_HEIGHT = 0.004  # the block drops this far when the fingers open
ROTATE_CLEARANCE = 0.012  # free space kept around the disc the turning block sweeps
MAX_SHIFT = 0.06  # how far a block may be carried to turn freely (the oracle allows 0.1 m)
GRASP_TRIES = 3
IK_BIAS = 0.06  # m per axis the integral term may shift the target by (motion.track's max_bias)
LANDING_BIAS = 0.015  # on the way down: a finger landing on something must not wind the target up
PATIENCE = 10  # settled steps without getting closer before a move gives up (out of reach, blocked)

# --- push -------------------------------------------------------------------------------------------------------
PUSH_Z = TABLE_TOP + 0.018  # TCP height while pushing: fingertips 5 mm above the table top
ALIGN_MAX = np.radians(28)  # the fingers push square on a block face up to this far from square to the push
PUSH_DISTANCE = 0.13  # planned block travel; the oracle needs 0.1
PUSH_NEEDED = 0.1
PUSH_SPEED = 0.45  # pusher speed in action units (0.009 m a step, 0.27 m/s)
FINAL_PUSH_SPEED = 0.85  # for the last 8 cm: a block let go at ~0.45 m/s slides ~2.7 cm
PUSH_GAP = 0.02  # the pusher comes down this far behind the block's face
MIN_GAP = 0.004
SLIDE_DECEL = 0.37 * 9.8  # a sliding block decelerates at mu g (measured: table 0.5 x block 0.7 friction)
SLIDE_MARGIN = 0.007  # let go when the predicted slide ends this far past the oracle's threshold
PUSH_TRIES = 4
SLIDE_PART = 0.08  # how far a block is slid in the hand when the fingers cannot get behind it
DRAG_TO_Y = (-0.11, -0.13)  # where a block the fingers cannot get behind is slid to, before a push into the drawer
DRAWER_GOAL_Y = -0.23  # the pushed block's centre aims 5 cm past the front edge: it tips over and falls
DRAWER_INNER_HALF = DRAWER_SIZE[0] / 2 - 0.01  # the tray's inner half width (walls 1 cm)
DRAWER_X_MARGIN = 0.03  # the falling block's footprint stays this far inside the tray's side walls
DRAWER_MIN_OPEN = 0.08  # m of drawer travel below which the block is not pushed over the edge
MAX_SIDE_PUSH = 0.06  # a block farther than this from the tray's x range is slid there in the hand


# ================================================================================================================
# travel, and reading the blocks
# ================================================================================================================
def lift_off(env, gripper: float, height: float = 0.06) -> Actions:
    """Straight up from where the TCP is."""
    up = tcp_position(env) + [0, 0, height]
    yield from track(env, up, None, gripper, tolerance=0.01, max_steps=30, max_bias=IK_BIAS, patience=PATIENCE)


def transit(env, goal_xy: Callable[[], np.ndarray], euler, gripper: float) -> Actions:
    """Travel to SAFE_Z over ``goal_xy()``. From a low pose the hand first lets go of anything between its
    fingers (a subtask may have ended the moment a released block touched down) and rises straight up (it may
    be at the drawer's handle or next to a block); from inside the cabinet it first backs out toward the robot."""
    tcp = tcp_position(env)
    low = tcp[2] < SAFE_Z - 0.03 and np.linalg.norm(tcp[:2] - goal_xy()) > 0.02
    if low and gripper_width(env) < 0.07:
        yield from hold(env, 6, OPEN)
    if tcp[1] > CABINET_Y[0] - 0.01 and tcp[2] < SAFE_Z + 0.03 and under_cabinet_front(env, tcp[0]):
        out = np.array([tcp[0], CABINET_Y[0] - 0.08, max(tcp[2], PUSH_Z + 0.02)])
        yield from track(env, out, None, OPEN, tolerance=0.02, patience=PATIENCE)
    if low:
        up = np.append(tcp_position(env)[:2], SAFE_Z)
        yield from track(env, up, None, OPEN, tolerance=0.02, patience=PATIENCE)
    yield from track(env, lambda: np.append(goal_xy(), SAFE_Z), euler, gripper, tolerance=0.03, patience=PATIENCE)


def block_position(env, color: str) -> np.ndarray:
    return landmarks.block_pose(env, color)[0]


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


# --- footprints: oriented rectangles in the table plane ---------------------------------------------------------
@dataclass
class Box:
    center: np.ndarray  # xy
    yaw: float
    half: np.ndarray  # half sizes along the box's own x and y

    def axes(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, s], [-s, c]])

    def extent(self, direction) -> float:
        """Half the box's width along a unit direction."""
        return float(np.abs(self.axes() @ np.asarray(direction, float)) @ self.half)

    def moved(self, center, grow: float = 0.0) -> "Box":
        return Box(np.asarray(center, float), self.yaw, self.half + grow)


def boxes_overlap(a: Box, b: Box) -> bool:
    """Separating-axis test of two oriented rectangles."""
    delta = b.center - a.center
    return all(abs(delta @ axis) <= a.extent(axis) + b.extent(axis) for axis in np.vstack([a.axes(), b.axes()]))


def footprint(env, color: str) -> Box:
    pos, euler = landmarks.block_pose(env, color)
    return Box(pos[:2], float(euler[2]), landmarks.block_size(env, color)[:2] / 2)


def obstacles(env, color: str) -> list[Box]:
    """What a block moving on the table top must not run into: the other blocks lying on the table top, the
    button with its base plate, the sliding door's handle."""
    boxes = [footprint(env, other) for other in COLORS
             if other != color and block_position(env, other)[2] < TABLE_TOP + 0.07
             and block_position(env, other)[1] < DOOR_FRONT_Y]
    boxes.append(Box(np.asarray(env.cfg.button[:2], float), 0.0, np.full(2, BUTTON_PLATE_HALF)))
    # the sliding door's handle sticks out 2.5 cm in front of the door, 3.5-8.5 cm above the table top: low
    # enough to catch a block's top edge and the fingers
    boxes.append(Box(landmarks.slide_handle(env)[:2], 0.0, np.array(SLIDE_HANDLE_SIZE[:2]) / 2))
    return boxes


def reachable(xy) -> bool:
    """Whether the TCP can get to ``xy`` low over the table with a small IK offset."""
    return float(np.hypot(xy[0] - BASE_POSITION[0], xy[1] - BASE_POSITION[1])) < REACH


def under_cabinet_front(env, x: float) -> bool:
    """Whether ``x`` is in front of the sliding cabinet (its door closes the table area at y = DOOR_FRONT_Y)."""
    lo = env.cfg.compartment_center("slider_left") - 0.14 - 0.01
    hi = env.cfg.compartment_center("slider_right") + 0.14 + 0.01
    return lo < x < hi


def rear_clear(env, center, closing: float) -> bool:
    """Whether closed fingers and hand at TCP ``center`` (xy, low over the table), closing along world angle
    ``closing``, stay in front of the sliding door, the switch column and the back wall."""
    fingers = Box(np.asarray(center, float), closing, FINGERS_HALF + 0.004)
    hand = Box(np.asarray(center, float), closing, HAND_HALF + 0.01)  # with the IK's few-mm offset
    for box in (fingers, hand):
        corners = box.center + np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * box.half @ box.axes()
        for x, y in corners:
            if under_cabinet_front(env, x):
                limit = DOOR_FRONT_Y
            else:
                limit = SWITCH_COLUMN_Y if box is fingers else BACK_WALL_Y
            if y > limit:
                return False
    return True


# --- the wrist ---------------------------------------------------------------------------------------------------
def closing_angle(yaw: float) -> float:
    """World angle of the fingers' closing axis at TCP yaw ``yaw`` (they close along (sin, -cos) yaw)."""
    return yaw - np.pi / 2


# ================================================================================================================
# grasping: rotate, and sliding a block in the hand
# ================================================================================================================
def grasp_yaws(env, color: str) -> list[float]:
    """TCP yaws whose fingers close across the block: across its 4 cm y side, or also across its x side when
    that is shorter than the 8 cm opening with room to spare."""
    size = landmarks.block_size(env, color)
    yaw = landmarks.block_pose(env, color)[1][2]
    step = np.pi / 2 if size[0] < 0.065 else np.pi
    return [float(wrap_angle(yaw + k * step)) for k in range(int(round(2 * np.pi / step)))]


def fingers_clear(env, color: str, psi: float) -> bool:
    """Whether the open fingers, coming down around the block at TCP yaw ``psi``, land clear of its neighbours
    (and of the button and the door's handle)."""
    center = block_position(env, color)[:2]
    closing = closing_angle(psi)
    axis = np.array([np.cos(closing), np.sin(closing)])
    others = obstacles(env, color)
    for side in (-1, 1):
        finger = Box(center + side * (FINGER_OPEN_HALF_GAP + FINGERS_HALF[0] / 2) * axis, closing,
                     np.array([FINGERS_HALF[0] / 2, FINGERS_HALF[1]]) + 0.004)
        if any(boxes_overlap(finger, o) for o in others):
            return False
    return True


def grasp(env, color: str, psi: float) -> Actions:
    """Top-down grasp of a block at TCP yaw ``psi``: over it at SAFE_Z, down the last APPROACH vertically, close."""
    euler = down_euler(psi)

    def block():
        return block_position(env, color)

    yield from transit(env, lambda: block()[:2], euler, OPEN)
    yield from track(env, lambda: block() + [0, 0, APPROACH], euler, OPEN, tolerance=0.006, max_bias=IK_BIAS,
                     patience=PATIENCE)
    yield from track(env, lambda: block() + [0, 0, 0.005], euler, OPEN, tolerance=0.004, max_bias=LANDING_BIAS,
                     patience=PATIENCE)
    yield from hold(env, 15, CLOSE)


def release(env) -> Actions:
    """Open the fingers, then go straight up."""
    yield from hold(env, 8, OPEN)
    yield from lift_off(env, OPEN)


def rotation_grasp(env, color: str, turn: float) -> float:
    """The grasp yaw for turning the block by ``turn``: joint 7 in range both at the grasp and after the turn,
    the hand clear of the door at the grasp; then the least worst joint 7, the least wrist travel, and the
    fingers across the block's short side."""
    pos = block_position(env, color)
    size = landmarks.block_size(env, color)
    short_side = float(wrap_angle(landmarks.block_pose(env, color)[1][2]))

    def cost(psi):
        j0 = predicted_j7(env, psi, pos)
        worst = max(abs(j0), abs(j0 - turn))
        across_long = size[0] > size[1] and abs(np.sin(psi - short_side)) > 0.5
        return ((10.0 if worst > J7_LIMIT else 0.0) + (5.0 if not rear_clear(env, pos[:2], closing_angle(psi)) else 0.0)
                + (3.0 if not fingers_clear(env, color, psi) else 0.0)
                + 0.3 * worst + 0.2 * turn_cost(env, psi) + (0.3 if across_long else 0.0))

    return min(grasp_yaws(env, color), key=cost)


def turning_spot(env, color: str) -> np.ndarray:
    """Where to turn the block: in place if the disc it sweeps is free, else the nearest free spot within
    MAX_SHIFT."""
    box = footprint(env, color)
    radius = float(np.linalg.norm(box.half)) + ROTATE_CLEARANCE
    disc = Box(box.center, 0.0, np.array([radius, radius]))
    others = obstacles(env, color)

    def free(center):
        d = disc.moved(center)
        x, y = center
        return (abs(x) + radius < TABLE_HALF_X and y - radius > TABLE_FRONT_Y and y + radius < DOOR_FRONT_Y
                and not any(boxes_overlap(d, o) for o in others))

    if free(box.center):
        return box.center
    for r in np.arange(0.01, MAX_SHIFT + 1e-9, 0.01):
        for a in np.linspace(0, 2 * np.pi, 16, endpoint=False):
            c = box.center + r * np.array([np.cos(a), np.sin(a)])
            if free(c):
                return c
    return box.center  # nowhere better: turn in place


def rotate_block(color: str, turn: float):
    """Skill: turn a block by ``turn`` rad about z (left > 0) and put it back down."""

    def skill(env):
        for _ in range(GRASP_TRIES):
            psi0 = rotation_grasp(env, color, turn)
            yield from grasp(env, color, psi0)
            spot = turning_spot(env, color)
            held = tcp_position(env)
            z0 = block_position(env, color)[2]
            lifted = np.array([spot[0], spot[1], held[2] + ROTATE_LIFT])
            grip, turned = down_euler(psi0), down_euler(psi0 + turn)
            # Lift first, then carry to the free spot (if any) while turning: the block touches only the robot.
            yield from track(env, np.array([held[0], held[1], lifted[2]]), grip, CLOSE, max_steps=20,
                             max_bias=IK_BIAS, patience=PATIENCE)
            if block_position(env, color)[2] < z0 + ROTATE_LIFT / 2:
                yield from release(env)  # the grasp missed (a perturbation, a slip): try again
                continue
            yield from track(env, lifted, turned, CLOSE, max_steps=60, max_bias=IK_BIAS, patience=PATIENCE)
            yield from track(env, lifted - [0, 0, ROTATE_LIFT - RELEASE_HEIGHT], turned, CLOSE, tolerance=0.003,
                             max_steps=20, max_bias=IK_BIAS, patience=PATIENCE)
            yield from release(env)
            return

    return skill


def drag_block(env, color: str, goal_xy, turn: float = 0.0) -> Actions:
    """Grasp a block and slide it on the table top to ``goal_xy``, turning it by ``turn`` on the way, then let
    go. For blocks the pusher cannot get behind, or cannot push clear of obstacles; the fingers close along
    world x when the block allows it, so that they need no room behind it."""
    pos = block_position(env, color)
    psi = min(grasp_yaws(env, color), key=lambda y: abs(np.cos(y)) + 0.1 * turn_cost(env, y)
              + (10.0 if max(abs(predicted_j7(env, y, pos)), abs(predicted_j7(env, y, pos) - turn)) > J7_LIMIT
                 else 0.0) + (3.0 if not fingers_clear(env, color, y) else 0.0))
    yield from grasp(env, color, psi)
    held = tcp_position(env)
    goal = np.array([goal_xy[0], goal_xy[1], held[2] - 0.002])  # pressed lightly onto the table: it slides
    yield from track(env, goal, down_euler(psi + turn), CLOSE, tolerance=0.006, max_steps=60, speed=0.5,
                     max_bias=IK_BIAS, patience=PATIENCE)
    yield from release(env)


def reposition_for_push(env, color: str, sign: float, distance: float) -> tuple[np.ndarray, float] | None:
    """A spot (and turn) near the block from which it can be pushed straight along ``sign`` * x when no push
    path is clear from where it is (e.g. a long block against the button's plate and the door's handle in
    scene B): the block is slid there in the hand, touching the table top all along."""
    box = footprint(env, color)
    others = obstacles(env, color)
    for turn in (0.0, np.pi / 2, -np.pi / 2):
        turned = Box(box.center, box.yaw + turn, box.half)
        for dy in (0.03, -0.03, 0.05, -0.05, 0.07, 0.08, 0.09):
            spot = box.center + [0.0, dy]
            slide = [box.center, spot]
            # the slide (with the fingers around the block) and the push from the spot must be clear
            front = front_limit(box)
            if not path_clear(env, turned, slide, others, lambda b: on_table(env, b, front), pushed=False):
                continue
            if path_clear(env, turned.moved(spot), [spot, spot + [sign * distance, 0.0]], others,
                          lambda b: on_table(env, b, front)):
                return spot, turn
    return None


# ================================================================================================================
# pushing with the closed fingers
# ================================================================================================================
def push_face(box: Box, direction) -> tuple[np.ndarray, float]:
    """The block face that a push along ``direction`` presses on: its inward normal (the one nearest the push)
    and the angle between that normal and the push."""
    d = _unit(direction)
    normals = np.vstack([box.axes(), -box.axes()])
    n = normals[np.argmax(normals @ d)]
    return n, float(np.arccos(np.clip(n @ d, -1.0, 1.0)))


@dataclass
class Pusher:
    """The closed fingers' pose for a push: the world angle of the pushing face's normal, the fingers' closing
    axis (along that normal, or across it), and the TCP xy where they come down."""
    normal: float
    closing: float
    start: np.ndarray

    def fingers(self, center=None, grow: float = 0.0) -> Box:
        return Box(self.start if center is None else np.asarray(center, float), self.closing, FINGERS_HALF + grow)


def plan_pusher(env, box: Box, direction, gap: float = PUSH_GAP) -> Pusher:
    """Fingers square to the block's face when that face is within ALIGN_MAX of square to the push (the push
    then sticks: the block translates without turning), else square to the push (a corner is pushed and the
    block turns until a face lies flat on the fingers); closing along the normal (the hand's length along the
    push), or across it when the hand would otherwise reach into the sliding door. They come down on the line
    through the block's centre along the push, so that the push does not turn the block, ``gap`` behind it, or
    closer (down to MIN_GAP) when the door is in the way."""
    d = _unit(direction)
    n, alpha = push_face(box, d)
    v = n if alpha <= ALIGN_MAX else d
    normal = float(np.arctan2(v[1], v[0]))
    pusher = None
    for closing in (normal, normal + np.pi / 2):
        for g in (gap, (gap + MIN_GAP) / 2, MIN_GAP):
            reach = box.extent(d) + Box(box.center, closing, FINGERS_HALF).extent(d) + g
            pusher = Pusher(normal, closing, box.center - d * reach)
            if rear_clear(env, pusher.start, closing):
                return pusher
    return Pusher(normal, normal, box.center - d * (box.extent(d) + FINGERS_HALF[0] + gap))


def turned_by_push(box: Box, direction) -> Box:
    """The block as it ends up after a push along ``direction`` has turned it flat against the fingers."""
    n, alpha = push_face(box, direction)
    if alpha <= ALIGN_MAX:
        return box
    d = _unit(direction)
    turn = float(np.arctan2(n[0] * d[1] - n[1] * d[0], n @ d))
    return Box(box.center, box.yaw + turn, box.half)


def pusher_ok(env, box: Box, direction, others: list[Box]) -> bool:
    """Whether the closed fingers can come down behind the block for a push along ``direction``: clear of the
    other blocks and the button, in reach, and in front of the door."""
    pusher = plan_pusher(env, box, direction)
    return (not any(boxes_overlap(pusher.fingers(grow=0.008), o) for o in others)
            and abs(pusher.start[0]) < TABLE_HALF_X + 0.02 and reachable(pusher.start)
            and rear_clear(env, pusher.start, pusher.closing))


def on_table(env, b: Box, front: float = TABLE_FRONT_Y + FRONT_MARGIN) -> bool:
    """A pushed block's footprint stays on the table top: its centre well inside the left / right edges (it may
    overhang them), its front face behind ``front``, its back in front of the door and walls."""
    x, y = b.center
    back = y + b.extent((0, 1))
    limit = DOOR_FRONT_Y if under_cabinet_front(env, x) else SWITCH_COLUMN_Y
    return abs(x) < TABLE_HALF_X - EDGE_CENTER_MARGIN and y - b.extent((0, 1)) > front and back < limit - 0.001


def front_limit(box: Box) -> float:
    """How close to the table's front edge a push may bring the block's front face: FRONT_MARGIN, or no closer
    than it already is."""
    return min(TABLE_FRONT_Y + FRONT_MARGIN, box.center[1] - box.extent((0, 1)) - 0.003)


def overlap_depth(a: Box, b: Box) -> float:
    """How deep two rectangles overlap (the least overlap over the separating axes; <= 0: apart)."""
    delta = b.center - a.center
    return min(a.extent(axis) + b.extent(axis) - abs(delta @ axis) for axis in np.vstack([a.axes(), b.axes()]))


def path_clear(env, box: Box, path: Sequence[np.ndarray], others: list[Box], inside: Callable[[Box], bool],
               pushed: bool = True) -> bool:
    """The block's footprint (grown by 2 mm, as it is and as a corner push turns it) stays ``inside`` and clear
    of ``others`` along each leg of ``path``, and the pusher can come down behind it for each leg. An obstacle
    the block already overlaps at the start (a block resting against the button's plate) must be left behind
    on the first leg, the overlap never more than 5 mm deeper; it counts from the first point where the block is
    clear."""
    start_depth = {id(o): overlap_depth(box.moved(path[0], grow=0.002), o) for o in others}
    escaping = {k: d for k, d in start_depth.items() if d > 0}
    for leg, (start, end) in enumerate(zip(path[:-1], path[1:])):
        start, end = np.asarray(start, float), np.asarray(end, float)
        shapes = (box.moved(start), turned_by_push(box.moved(start), end - start) if pushed else box.moved(start))
        for t in np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(end - start) / 0.005) + 1)):
            here = [s.moved(start + t * (end - start), grow=0.002) for s in shapes]
            if not all(inside(b) for b in here):
                return False
            for o in others:
                d = max(overlap_depth(b, o) for b in here)
                if id(o) in escaping:
                    if d > start_depth[id(o)] + 0.005:
                        return False  # pushed deeper into it
                    if d <= 0:
                        del escaping[id(o)]
                elif d > 0:
                    return False
        if escaping:
            return False  # still against it after the first leg
        if pushed and not pusher_ok(env, shapes[0], end - start,
                                    others if leg else [o for o in others if start_depth[id(o)] <= 0]):
            return False
    return True


def plan_push_x(env, color: str, sign: float, distance: float) -> list[np.ndarray] | None:
    """Waypoints of the block's centre for pushing it by ``distance`` along ``sign`` * x: straight if that is
    clear, else slanted, else sideways first; None if none is clear."""
    box = footprint(env, color)
    others = obstacles(env, color)
    c = box.center
    candidates = []
    for dy in (0.0, 0.025, -0.025, 0.05, -0.05):  # away from the front edge first
        for length in (distance, distance - 0.012, distance - 0.022):
            candidates.append([c, c + [sign * length, dy]])
    for dy in (0.04, -0.04, 0.06, -0.06, 0.07, 0.08, 0.09, 0.1):
        candidates.append([c, c + [0.0, dy], c + [sign * distance, dy]])
    for path in candidates:
        if path_clear(env, box, path, others, lambda b: on_table(env, b, front_limit(box))):
            return path
    return None


def push_leg(env, color: str, start, end, let_go: Callable[[], bool] | None = None,
             speed: Callable[[], float] = lambda: PUSH_SPEED) -> Actions:
    """Push the block's centre from ``start`` to ``end`` (xy) with the closed fingers.

    The pusher comes down behind the block, then moves at ``speed()`` (action units) along the leg, with a
    lateral term that keeps it on the line through the block's centre (pushed off centre, a block spins: it is a
    1 kg box with its geometric inertia, ~3e-4 kg m^2 about z) and a gentle one that steers the block back onto
    the leg (a block pushed with sticking friction moves with the pusher). The leg ends when the block is past
    ``end``, when ``let_go()`` says so (the pusher then backs off at once and leaves the block sliding), when the
    block stops moving, or when the pusher has lost it.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    d = _unit(end - start)
    normal = np.array([-d[1], d[0]])
    length = float(np.linalg.norm(end - start))
    plan = plan_pusher(env, footprint(env, color), d)
    psi = safe_yaw(env, [plan.closing + np.pi / 2, plan.closing - np.pi / 2], plan.start)
    euler = down_euler(psi)

    def down_point():
        return np.append(plan_pusher(env, footprint(env, color), d).start, PUSH_Z)

    yield from transit(env, lambda: down_point()[:2], euler, CLOSE)
    yield from track(env, lambda: down_point() + [0, 0, APPROACH], euler, CLOSE, tolerance=0.006, max_bias=IK_BIAS,
                     patience=PATIENCE)
    yield from track(env, down_point, euler, CLOSE, tolerance=0.004, max_steps=40, max_bias=LANDING_BIAS,
                     patience=PATIENCE)
    history = []
    for _ in range(150):
        b = footprint(env, color)
        tcp = tcp_position(env)
        progress = float((b.center - start) @ d)
        if progress >= length or (let_go is not None and let_go()):
            break
        history.append(progress)
        if len(history) > 12 and history[-1] - history[-12] < 0.002:
            break  # the block does not move (blocked): back off, the caller re-plans
        side = float((tcp[:2] - b.center) @ normal)
        behind = float((b.center - tcp[:2]) @ d) - b.extent(d) - plan.fingers(tcp[:2]).extent(d)
        if abs(side) > b.extent(normal) + 0.005 or behind > 0.05:
            break  # lost the block (it slid off the fingers): the caller re-plans
        forward = speed() * MAX_REL_POS
        if let_go is None:  # brake toward the leg's end so that the block does not slide on past it
            forward = min(forward, max(0.002, 0.35 * (length - progress)))
        off_line = float((b.center - start) @ normal)
        lateral = float(np.clip(-0.5 * side, -0.006, 0.006) + np.clip(-0.3 * off_line, -0.2 * forward, 0.2 * forward))
        goal = commanded_pose(env)[0] + np.append(forward * d + lateral * normal, 0.6 * (PUSH_Z - tcp[2]))
        if np.linalg.norm(goal[:2] - tcp[:2]) > 0.06:  # the target ran away (blocked): do not wind it up further
            goal[:2] = commanded_pose(env)[0][:2]
        yield servo_action(env, goal, euler, CLOSE)
    # back off along the leg and up, fast, so that a sliding block leaves the fingers
    away = tcp_position(env) + np.append(-0.03 * d, 0.03)
    yield from track(env, away, euler, CLOSE, tolerance=0.01, max_steps=8, patience=PATIENCE)


def push_block_x(color: str, sign: float):
    """Skill: push a block by more than 0.1 m along ``sign`` * x (right = +1) on the table top."""

    def skill(env):
        x0 = block_position(env, color)[0]
        xs = []  # the block's x at each let-go check, for a velocity estimate steadier than the contact's

        def moved():
            return sign * (block_position(env, color)[0] - x0)

        def enough():
            """Let go once the block, sliding on its own (v^2 / 2 mu g further), would pass the threshold."""
            xs.append(moved())
            v = (xs[-1] - xs[-3]) / (2 * STEP_TIME) if len(xs) >= 3 else 0.0
            return xs[-1] + max(v, 0.0) ** 2 / (2 * SLIDE_DECEL) > PUSH_NEEDED + SLIDE_MARGIN

        def speed():  # faster for the last part, so that the block slides the last ~2.5 cm on its own
            return PUSH_SPEED if moved() < PUSH_NEEDED - 0.08 else FINAL_PUSH_SPEED

        repositioned = False
        for _ in range(PUSH_TRIES):
            if moved() > PUSH_NEEDED + 0.002:
                break
            rest = max(PUSH_DISTANCE - moved(), 0.04)
            path = plan_push_x(env, color, sign, rest)
            if path is None:
                box = footprint(env, color)
                if not pusher_ok(env, box, (sign, 0.0), obstacles(env, color)) and moved() < 0.02:
                    # the fingers cannot get behind the block (out of reach, or a neighbour there): slide it part
                    # of the way held in the hand, on the table top, then push the rest
                    yield from drag_block(env, color, box.center + [sign * SLIDE_PART, 0.0])
                    continue
                spot = reposition_for_push(env, color, sign, rest)
                if spot is not None and not repositioned:
                    repositioned = True
                    yield from drag_block(env, color, *spot)
                    continue
                path = [box.center, box.center + [sign * rest, 0.0]]  # nothing clear: straight
            for k, (a, b) in enumerate(zip(path[:-1], path[1:])):
                xs.clear()
                last = k == len(path) - 2
                yield from push_leg(env, color, a, b, let_go=enough if last else None, speed=speed)
            yield from hold(env, 20, CLOSE, until=lambda: np.linalg.norm(landmarks.block_velocity(env, color)) < 0.005)
        yield from lift_off(env, CLOSE, 0.05)

    return skill


# ================================================================================================================
# push into the drawer
# ================================================================================================================
def drawer_candidate(env) -> str:
    """The block to push: one touching only the table top (the oracle's start condition), preferring the one
    nearest the drawer's x range and the front edge."""
    table = {(env.table.uid, -1)}
    best = None
    for color in COLORS:
        if set(env.table.info()["movable_objects"][f"block_{color}"]["contacts"]) != table:
            continue
        pos = block_position(env, color)
        cost = max(0.0, abs(pos[0] - env.cfg.drawer_x) - 0.15) + 0.1 * (pos[1] - TABLE_FRONT_Y)
        if best is None or cost < best[0]:
            best = (cost, color)
    return best[1] if best else "red"


def drawer_x_range(env, box: Box) -> tuple[float, float]:
    """Block-centre x for which the falling block lands between the drawer tray's side walls."""
    ex = box.extent((1, 0))
    x = env.cfg.drawer_x
    return x - DRAWER_INNER_HALF + ex + DRAWER_X_MARGIN, x + DRAWER_INNER_HALF - ex - DRAWER_X_MARGIN


def drawer_staging(env, box: Box) -> np.ndarray:
    """Where to slide a block so that it can be pushed straight into the drawer: in front of the tray, near
    the front edge, with the fingers in reach behind it."""
    lo, hi = drawer_x_range(env, box)
    xs = sorted(np.linspace(lo, hi, 12), key=lambda x: abs(x - box.center[0]))
    for x in xs:
        for y in DRAG_TO_Y:
            spot = np.array([x, y])
            pusher = plan_pusher(env, box.moved(spot), (0.0, -1.0))
            if reachable(pusher.start) and rear_clear(env, pusher.start, pusher.closing):
                return spot
    return np.array([float(np.clip(box.center[0], lo, hi)), DRAG_TO_Y[0]])


def plan_push_drawer(env, color: str) -> list[np.ndarray] | None:
    """Waypoints for pushing a block over the front edge into the open drawer: straight toward -y when the
    block is in front of the tray, else sideways first; None if no path is clear."""
    box = footprint(env, color)
    others = obstacles(env, color)
    c = box.center
    lo, hi = drawer_x_range(env, box)

    def inside(b):  # as on_table, but the front edge may be crossed
        x, y = b.center
        limit = DOOR_FRONT_Y if under_cabinet_front(env, x) else SWITCH_COLUMN_Y
        return abs(x) + b.extent((1, 0)) < TABLE_HALF_X - 0.01 and y + b.extent((0, 1)) < limit - 0.005

    xs = sorted({float(np.clip(c[0], lo, hi)), *np.arange(lo, hi + 1e-9, 0.02)}, key=lambda x: abs(x - c[0]))
    for x in xs:
        goal = np.array([x, DRAWER_GOAL_Y])
        paths = [[c, goal]] if abs(x - c[0]) < 0.02 else []
        if abs(x - c[0]) > 0.005:
            paths.append([c, np.array([x, c[1]]), goal])
        for path in paths:
            if path_clear(env, box, path, others, inside):
                return path
    return None


def push_into_drawer(env):
    """Skill: push a block over the table's front edge so that it falls into the open drawer."""
    if env.table.articulation()["base__drawer"] < DRAWER_MIN_OPEN:
        return  # the drawer is (nearly) shut: a block pushed over the edge would fall to the floor
    color = drawer_candidate(env)

    def fallen():
        return block_position(env, color)[2] < TABLE_TOP - 0.01

    for _ in range(PUSH_TRIES):
        if fallen():
            break
        box = footprint(env, color)
        lo, hi = drawer_x_range(env, box)
        path = plan_push_drawer(env, color)
        far = not lo - MAX_SIDE_PUSH < box.center[0] < hi + MAX_SIDE_PUSH
        if path is None or far:
            # against the door, out of reach, or far to the side: slide it, held in the hand on the table top,
            # in front of the tray first
            yield from drag_block(env, color, drawer_staging(env, box))
            continue
        for a, b in zip(path[:-1], path[1:]):
            yield from push_leg(env, color, a, b, let_go=fallen)
            if fallen():
                break
    yield from lift_off(env, CLOSE)


SKILLS = {"push_into_drawer": push_into_drawer}
for _c in COLORS:
    SKILLS[f"rotate_{_c}_block_right"] = rotate_block(_c, -ROTATE_ANGLE)
    SKILLS[f"rotate_{_c}_block_left"] = rotate_block(_c, ROTATE_ANGLE)
    SKILLS[f"push_{_c}_block_right"] = push_block_x(_c, 1.0)
    SKILLS[f"push_{_c}_block_left"] = push_block_x(_c, -1.0)
