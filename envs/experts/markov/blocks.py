"""Markov skills for blocks on the table: push a block left / right, rotate it left / right.

The geometry is the scripted expert's (``envs/experts/blocks.py``: the push height, the closed fingers' footprint,
the face-square pusher, the travel heights); what differs is that nothing is planned or remembered.

Push: the closed fingers come down behind the block's face on the line through its centre along +-x, at
``PUSH_Z`` (fingertips 5 mm over the table), and push on. The contact point is recomputed from the block's pose
every frame, so the pusher is re-aimed through the block's centre (a block pushed off centre turns away) and the
fingers stay square to the face it presses. The oracle ends the subtask at 0.1 m, so the push needs no stop.

Rotate: a top-down grasp low on the block where it rests (it keeps touching the table), then the hand turns the
asked way at a steady rate for as long as it holds the block: the oracle fires once the block has turned 60 deg,
with no start yaw to remember. The grasp yaw is picked among the equivalent ones (yaw + k pi, + pi/2 for a side of the
block shorter than the opening) so that wrist joint 7 has room for the turn and the open fingers come down clear of
the neighbours; a hand that runs out of room lets go and grasps anew. While it turns, the block is also carried
away from whatever its corners would sweep into (a neighbour, the button's plate, an edge, the door). A block whose
every grasp lands a finger on a neighbour or the button is first pushed along its long side, clear of it.
"""

from __future__ import annotations

import numpy as np

from envs.experts.blocks import (ALIGN_MAX, APPROACH, BACK_WALL_Y, BUTTON_PLATE_HALF, DOOR_FRONT_Y, FINGER_OPEN_HALF_GAP,
                                 FINGERS_HALF, HAND_HALF, PUSH_GAP, PUSH_Z, ROTATE_CLEARANCE, SAFE_Z, TABLE_FRONT_Y,
                                 TABLE_HALF_X, Box, boxes_overlap, closing_angle, push_face)
from envs.experts.markov.moves import approach, block_in_fingers, engaged, get_clear, push_along
from envs.experts.markov.view import CLOSE, OPEN, View, move_toward, stay
from envs.experts.motion import J7_LIMIT, down_euler
from envs.robot import BASE_POSITION, wrap_angle
from envs.scene import TABLE_TOP

COLORS = ("red", "blue", "pink")
EMPTY = 0.01  # finger gap below which closed fingers hold nothing
ROTATE_Z = TABLE_TOP + 0.025  # TCP height of the rotate grasp: fingertips 1.2 cm over the table, the block on it
GRASP_REACH = 0.006  # m from the grasp point at which the fingers close
TURN_ROOM = 1.4  # rad joint 7 must have left the asked way at the grasp (the oracle needs 1.05)
RESTING = 0.0003  # m above its resting height at which a held block no longer touches the table
PRESS = 0.003  # m past its resting height that a lifted block is pressed down
FLOOR = TABLE_TOP + 0.018  # the TCP no lower: fingertips 5 mm over the table
BUTTON_HALF = 0.025  # the button's cylinder (radius 2.2 cm), as a square, for the fingers coming down
J7_STOP = 2.8  # joint 7 this near its limit (2.8973): the turn cannot go on, let go


# --- reading the view ------------------------------------------------------------------------------------------
def _azimuth(xy) -> float:
    return float(np.arctan2(xy[1] - BASE_POSITION[1], xy[0] - BASE_POSITION[0]))


def predicted_j7(view: View, yaw: float, xy) -> float:
    """Wrist joint 7 once the TCP points down at ``yaw`` over ``xy`` (``motion.predicted_j7`` from the view)."""
    return float(view.joints[6] - wrap_angle(yaw - view.euler[2]) + _azimuth(xy) - _azimuth(view.tcp))


def footprint(view: View, color: str) -> Box:
    pos, euler = view.block(color)
    return Box(np.asarray(pos[:2], float), float(euler[2]), view.block_size(color)[:2] / 2)


def under_cabinet(view: View, x: float) -> bool:
    """Whether ``x`` is in front of the sliding cabinet (``blocks.under_cabinet_front`` from the view)."""
    return (view.cfg.compartment_center("slider_left") - 0.15 < x
            < view.cfg.compartment_center("slider_right") + 0.15)


def hand_clear(view: View, xy, closing: float) -> bool:
    """Whether the hand (20 cm along the fingers' closing axis), low at TCP ``xy``, stays in front of the sliding
    door and the back wall."""
    hand = Box(np.asarray(xy, float), closing, HAND_HALF + 0.01)
    corners = hand.center + np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * hand.half @ hand.axes()
    return all(y < (DOOR_FRONT_Y if under_cabinet(view, x) else BACK_WALL_Y) for x, y in corners)


def turn_to(view: View, yaw: float) -> float:
    return abs(float(wrap_angle(yaw - view.euler[2])))


def let_go(view: View) -> np.ndarray | None:
    """Closed on something (a block a previous subtask left in the hand, low or, after an unstack, lifted): open on
    the spot; None otherwise. A held block is dropped where it is rather than carried, so that no plan is kept."""
    if view.gripper < 0 and view.width > EMPTY and (view.tcp[2] < SAFE_Z - 0.02 or block_in_fingers(view)):
        return stay(view, view.euler, OPEN)
    return None


# --- push -------------------------------------------------------------------------------------------------------
def push_block(view: View, color: str, d, speed: float = 0.6) -> np.ndarray:
    """Push the block along the table-plane unit vector ``d`` with the closed fingers."""
    d = np.asarray(d, float)
    box = footprint(view, color)
    normal, alpha = push_face(box, d)
    square = normal if alpha <= ALIGN_MAX else d  # square to the face, or to the push when a corner leads
    closing = float(np.arctan2(square[1], square[0]))  # fingers close along it: their 2 cm face pushes
    reach = box.extent(d) + Box(box.center, closing, FINGERS_HALF).extent(d)
    if not hand_clear(view, box.center - d * reach, closing):  # the hand's length would reach into the door
        closing += np.pi / 2
        reach = box.extent(d) + Box(box.center, closing, FINGERS_HALF).extent(d)
    contact = np.append(box.center - d * reach, PUSH_Z)  # on the line through the block's centre: re-aimed
    yaws = [closing + np.pi / 2, closing - np.pi / 2]
    yaw = min(yaws, key=lambda y: turn_to(view, y) + (10.0 if abs(predicted_j7(view, y, contact)) > J7_LIMIT else 0))
    euler = down_euler(yaw)
    direction = np.append(d, 0.0)

    release = let_go(view)
    if release is not None:  # a block in the hand: let go of it first
        return release
    clear = get_clear(view, SAFE_Z, view.euler, OPEN) if view.gripper > 0 else None
    if clear is not None:  # open and low (beside a block): up before the fingers close
        return clear
    if engaged(view, contact, direction, across=0.012, behind=PUSH_GAP + 0.008, ahead=0.015):
        return push_along(view, contact, direction, euler, CLOSE, lead=0.03, speed=speed)
    start = contact - PUSH_GAP * direction  # down PUSH_GAP behind the face, then on
    return approach(view, start, euler, CLOSE, entry=(0, 0, APPROACH), travel_z=SAFE_Z, leg=0.012)


def _push(view: View, color: str, sign: float) -> np.ndarray:
    """sign +1: toward +x (right); -1: toward -x (left)."""
    return push_block(view, color, (sign, 0.0))


# --- rotate -----------------------------------------------------------------------------------------------------
def obstacles(view: View, color: str) -> list[Box]:
    """What the open fingers must not come down on: the other blocks on the table top, the button."""
    boxes = [footprint(view, other) for other in COLORS
             if other != color and view.block(other)[0][2] < TABLE_TOP + 0.07]
    return boxes + [Box(np.asarray(view.cfg.button[:2], float), 0.0, np.full(2, BUTTON_HALF))]


def finger_boxes(view: View, color: str, psi: float) -> list[Box]:
    """The open fingers' footprints around the block at TCP yaw ``psi`` (grown by 4 mm)."""
    center, closing = footprint(view, color).center, closing_angle(psi)
    axis = np.array([np.cos(closing), np.sin(closing)])
    half = np.array([FINGERS_HALF[0] / 2, FINGERS_HALF[1]]) + 0.004
    return [Box(center + side * (FINGER_OPEN_HALF_GAP + FINGERS_HALF[0] / 2) * axis, closing, half) for side in (-1, 1)]


def blocker(view: View, color: str, psi: float) -> Box | None:
    """What the fingers would land on at grasp yaw ``psi``; None if they come down clear."""
    for obstacle in obstacles(view, color):
        if any(boxes_overlap(f, obstacle) for f in finger_boxes(view, color, psi)):
            return obstacle
    return None


def grasp_yaw(view: View, color: str, sign: float) -> float:
    """The grasp yaw across a side of the block shorter than the opening: joint 7 with room for the turn, the
    fingers clear of neighbours, across the short side, then the nearest to the hand's yaw."""
    pos, euler = view.block(color)
    size = view.block_size(color)
    step = np.pi / 2 if size[0] < 0.065 else np.pi
    options = [float(wrap_angle(euler[2] + k * step)) for k in range(int(round(2 * np.pi / step)))]

    def cost(psi):
        j0 = predicted_j7(view, psi, pos)
        room = j0 + J7_LIMIT if sign > 0 else J7_LIMIT - j0  # turning left (+yaw) winds joint 7 down
        across_long = abs(np.sin(psi - euler[2])) > 0.5
        return ((10.0 if room < TURN_ROOM or abs(j0) > J7_LIMIT else 0.0) + (3.0 if blocker(view, color, psi) else 0)
                + (0.5 if across_long else 0.0) + turn_to(view, psi))

    return min(options, key=cost)


def turning_room(view: View, color: str) -> np.ndarray:
    """How far (xy) to move the block so that the disc its corners sweep is clear of the other blocks on the
    table, the button's base plate and the table's edges: the sum of the overlaps, each straight away from it."""
    box = footprint(view, color)
    c, radius = box.center, float(np.linalg.norm(box.half)) + ROTATE_CLEARANCE
    shift = np.zeros(2)
    plate = np.asarray(view.cfg.button[:2], float)
    near = [np.clip(c, plate - BUTTON_PLATE_HALF, plate + BUTTON_PLATE_HALF)]  # the plate's point nearest the block
    for other in COLORS:
        pos, _ = view.block(other)
        if other != color and pos[2] < TABLE_TOP + 0.07:  # on the table: the nearest point of its disc
            away = c - pos[:2]
            near.append(pos[:2] + away / max(np.linalg.norm(away), 1e-6) * np.linalg.norm(view.block_size(other)[:2]) / 2)
    for point in near:
        away = c - point
        gap = float(np.linalg.norm(away))
        if gap < radius:
            shift += (radius - gap) * (away / gap if gap > 1e-6 else (c - plate) / np.linalg.norm(c - plate))
    shift[0] += np.clip(TABLE_HALF_X - radius - c[0], None, 0) + np.clip(-TABLE_HALF_X + radius - c[0], 0, None)
    shift[1] += np.clip(TABLE_FRONT_Y + radius - c[1], 0, None)
    if under_cabinet(view, c[0]):  # and the sliding door
        shift[1] += np.clip(DOOR_FRONT_Y - radius - c[1], None, 0)
    return shift


def holding(view: View, color: str) -> bool:
    """The closed fingers are around the block (a gap of one of its sides), the block at the TCP."""
    pos, _ = view.block(color)
    return bool(view.gripper < 0 and 0.03 < view.width < 0.065 and view.xy_distance(pos) < 0.02
                and abs(view.tcp[2] - pos[2]) < 0.03)


def _rotate(view: View, color: str, sign: float) -> np.ndarray:
    """sign +1: turn left (+z); -1: right."""
    pos, _ = view.block(color)
    if holding(view, color):
        j7 = view.joints[6]
        if -sign * j7 > J7_STOP:  # the wrist has no room left: let go (and grasp again with room)
            return stay(view, view.euler, OPEN)
        # turn on; a block lifted off the table (even by a mm it touches only the robot) is pressed back onto it
        lifted = pos[2] - (TABLE_TOP + view.block_size(color)[2] / 2)
        z = max(view.tcp[2] - lifted - PRESS, FLOOR) if lifted > RESTING else view.tcp[2]
        xy = view.tcp[:2] + turning_room(view, color)  # and carried away from whatever its corners would hit
        turned = view.euler + np.array([0.0, 0.0, sign * 0.1])
        return move_toward(view, (xy[0], xy[1], z), turned, CLOSE, speed=0.3)
    yaw = grasp_yaw(view, color, sign)
    euler = down_euler(yaw)
    grasp = np.array([pos[0], pos[1], ROTATE_Z])
    obstacle = blocker(view, color, yaw)
    if obstacle is not None and view.gripper > 0 and view.width < 0.07 and view.distance(grasp) < 0.02:
        obstacle = None  # the fingers opening round the block, landed: go on
    if obstacle is not None and not (view.gripper < 0 and view.distance(grasp) < 0.02):
        # a neighbour (or the button) where a finger would land, on every grasp: slide the block clear of it
        # first, pushed along its long side away from the neighbour (the oracle allows 10 cm)
        yaw_long = view.block(color)[1][2]
        axis = np.array([np.cos(yaw_long), np.sin(yaw_long)])
        box = footprint(view, color)
        side = 1.0 if (box.center - obstacle.center) @ axis >= 0 else -1.0  # away from the neighbour
        ahead = box.center[1] + np.sign(side * axis[1]) * box.extent((0, 1))
        if abs(axis[1]) > 0.5 and not TABLE_FRONT_Y + 0.03 < ahead < DOOR_FRONT_Y - 0.015:
            side = -side  # unless that runs the block toward the table's front edge or the door
        return push_block(view, color, side * axis, speed=0.3)
    if view.gripper < 0 and view.distance(grasp) < 0.02:
        return stay(view, euler, CLOSE if view.width > 0.03 else OPEN)  # closing; closed on nothing: open
    release = let_go(view)
    if release is not None:  # closed on something else: let go of it first
        return release
    if view.distance(grasp) < GRASP_REACH and view.turned_to(euler, 0.08) and view.width > 0.07:
        return stay(view, euler, CLOSE)
    return approach(view, grasp, euler, OPEN, entry=(0, 0, APPROACH), travel_z=SAFE_Z, leg=0.012)


def _skill(verb, color: str, sign: float):
    def skill(view: View) -> np.ndarray:
        return verb(view, color, sign)

    skill.__name__ = f"{verb.__name__[1:]}_{color}_block_{'right' if sign > 0 else 'left'}"
    return skill


SKILLS = {}
for _c in COLORS:
    SKILLS[f"push_{_c}_block_left"] = _skill(_push, _c, -1.0)
    SKILLS[f"push_{_c}_block_right"] = _skill(_push, _c, +1.0)
    SKILLS[f"rotate_{_c}_block_left"] = _skill(_rotate, _c, +1.0)
    SKILLS[f"rotate_{_c}_block_right"] = _skill(_rotate, _c, -1.0)
