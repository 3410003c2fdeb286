"""Markov skills for the sliding cabinet (lift a block out of it, place the held block in it) and the drawer push.

The geometry is the scripted expert's (``envs/experts/cabinet.py``: the hand tilted 55 deg toward the back wall to
reach under the roof, the grasp on the block's front half, the pre-grasp point back along the approach axis, the
place spot and tilt; ``envs/experts/blocks.py``: the push height and the drawer's x range). Nothing is planned:
each frame the skill reads where the block is, whether the hand holds it (the last gripper command closed, the
finger gap about the block's width, the block next to the TCP) and where the hand is, and acts on that alone.

- ``lift_{c}_block_slider``: held, the block is raised 1.5 cm, pulled out of the compartment toward the robot and
  raised outside (the oracle, > 3 cm, fires there). Not held: a hand closed at the grasp point either is still
  closing (gap wider than the block) or missed (let go, grasp again); a door that covers the grasping hand's room
  is pushed away by its handle (the door skill of ``articulated.py``); else the tilted approach onto the grasp.
- ``place_in_slider``: the held block is carried in front of the open compartment's place spot (back and up,
  then sideways, in front of the door), the hand tilts there, the block goes down to the mouth, in over the floor
  (the hand kept in front of the compartment), down to 6 mm above the floor, and the fingers open.
- ``push_into_drawer``: the block resting on the table top nearest the drawer is pushed by the closed fingers
  sideways into the tray's x range if it is outside it, then toward the robot over the table's front edge (a
  push under way goes on while the block stays near the range). Near the table's right end, where the arm cannot
  reach down from the travel height, the fingers come down beside the contact, toward the robot's base, and slant
  onto it.
"""

from __future__ import annotations

import numpy as np

from envs.experts.articulated import FINGER_HALF_DEPTH, FINGER_HALF_THICK, PUSH_YAW
from envs.experts.blocks import DRAWER_INNER_HALF, DRAWER_X_MARGIN, PUSH_Z, TABLE_FRONT_Y, TABLE_HALF_X
from envs.experts.cabinet import (BLOCK_GAP, DOOR_CLEARANCE, DOOR_EXTRA, DOOR_HALF_WIDTH, DOOR_STOP, FINGER,
                                  FRONT_AZIMUTH, GRASP_DZ, GRASP_FRONT, HAND_FIT, HAND_HALF_LENGTH, HAND_HALF_THICK,
                                  LIFT_HEIGHT, LIFT_IN_CABINET, OUT_Y, PLACE_CLEARANCE, PLACE_TILTS, PREGRASP,
                                  SLIDER_TILT, SLOT_Y, STAGE_Y, STAGE_Z, TRAVEL_Y, VIA_TILT, VIA_Y, VIA_Z, WALL, WALL_OFFSET,
                                  approach_axis, grasp_azimuth, hand_out_y, long_axis_slope, tilted_euler)
from envs.experts.markov.articulated import FINGERS_OPEN, let_go, move_slider_left, move_slider_right
from envs.experts.markov.moves import approach, engaged, euler_rotation, get_clear, on_segment, push_along
from envs.experts.markov.view import CLOSE, OPEN, View, move_toward, stay
from envs.experts.motion import down_euler
from envs.robot import BASE_POSITION
from envs.scene import BLOCK_Z, CABINET_Y, PLANK_TOP, SLIDER_BLOCK_Z, TABLE_TOP

GRASP_REACH = 0.006  # m from the grasp point at which the fingers close
HELD_SLACK = 0.005  # closed on the block the gap is at most this much wider than the block's gripped side
NEAR_BLOCK = 0.06  # a held block's centre is this close to the TCP
PUSH_SAFE_Z = 0.56  # travel height for the drawer push (blocks.SAFE_Z)
HIGH_REACH = 0.73  # m from the robot base's axis the TCP reaches, pointing down at PUSH_SAFE_Z (measured)


# --- what the view says ---------------------------------------------------------------------------------------
def lowest_z(view: View, color: str) -> float:
    """World z of the block's lowest corner (a held block may be tilted)."""
    pos, euler = view.block(color)
    half = view.block_size(color) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return float(pos[2] + np.min(corners @ euler_rotation(euler)[2]))


def footprint_half(view: View, color: str) -> np.ndarray:
    """Half the x and y extent of a block's footprint."""
    yaw = view.block(color)[1][2]
    sx, sy, _ = view.block_size(color)
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    return 0.5 * np.array([c * sx + s * sy, s * sx + c * sy])


def gripped_side(view: View, color: str, closing: float) -> float:
    """The block's side the fingers end up across, closing along world angle ``closing``: the nearer in angle
    (closing fingers turn the block into line)."""
    sx, sy, _ = view.block_size(color)
    return float(sx if abs(np.cos(view.block(color)[1][2] - closing)) > 0.7071 else sy)


def holds(view: View, color: str, closing: float | None = None) -> bool:
    """The last command closed the fingers, the gap is (about) the block's width and the block is at the TCP."""
    if view.gripper > 0 or view.width < 0.015 or view.distance(view.block(color)[0]) > NEAR_BLOCK:
        return False
    return closing is None or view.width < gripped_side(view, color, closing) + HELD_SLACK


def held_block(view: View) -> str | None:
    near = [c for c in view.blocks if holds(view, c) and view.width < 0.075]
    return min(near, key=lambda c: view.distance(view.block(c)[0])) if near else None


def compartment_bounds(view: View, side: str) -> tuple[float, float]:
    """Inner x extent of a compartment (between its outer wall and the divider)."""
    left, right = view.cfg.compartment_center("slider_left"), view.cfg.compartment_center("slider_right")
    middle = (left + right) / 2
    if side == "slider_left":
        return left - WALL_OFFSET + WALL, middle - WALL / 2
    return middle + WALL / 2, right + WALL_OFFSET - WALL


def open_compartment(view: View) -> str:
    return "slider_left" if view.slide < view.cfg.slide_max / 2 else "slider_right"


def in_compartments(pos) -> bool:
    return bool(CABINET_Y[0] < pos[1] < CABINET_Y[1] and pos[2] < 0.6)


def clear_or_stay(view: View, travel_z: float, euler, gripper: float) -> np.ndarray:
    """Out of the cabinet and up to ``travel_z`` (moves.get_clear), then hold there."""
    clear = get_clear(view, travel_z, euler, gripper)
    return stay(view, euler, gripper) if clear is None else clear


def move_block(view: View, color: str, goal, euler, gripper: float = CLOSE, speed: float = 1.0) -> np.ndarray:
    """Move the held block's centre toward ``goal`` (the TCP by the same offset)."""
    return move_toward(view, view.tcp + np.asarray(goal, float) - view.block(color)[0], euler, gripper, speed)


# --- lift a block out of the cabinet --------------------------------------------------------------------------
def grasp_offset(view: View, color: str, azimuth: float) -> np.ndarray:
    """TCP minus block centre for the tilted grasp (cabinet.grasp_offset): up, and toward the block's front."""
    pos, euler = view.block(color)
    sx, sy, _ = view.block_size(color)
    depth = abs(np.cos(euler[2] - azimuth)) * sx + abs(np.sin(euler[2] - azimuth)) * sy
    front = GRASP_FRONT
    if abs(pos[0] - np.mean(compartment_bounds(view, open_compartment(view)))) > HAND_FIT:
        front = max(front, pos[1] - hand_out_y(SLIDER_TILT))  # the hand does not fit in: it stays out
    front = min(front, depth / 2 - 0.004)
    return np.array([-front * np.cos(azimuth), -front * np.sin(azimuth), GRASP_DZ])


def door_push(view: View, color: str, azimuth: float, grasp_x: float) -> int:
    """+1 (door toward -x) or -1 (toward +x) if the door covers the room the grasping hand needs beside the block
    (cabinet.door_target, with DOOR_EXTRA in the margin, so the push ends that far clear), else 0."""
    if not in_compartments(view.block(color)[0]):
        return 0
    half = HAND_HALF_LENGTH * abs(np.sin(azimuth)) + HAND_HALF_THICK * abs(np.cos(azimuth))
    half += DOOR_CLEARANCE + DOOR_EXTRA
    door = view.parts["slide_handle"][0]  # the handle is at the door's middle
    left, right = view.cfg.compartment_center("slider_left"), view.cfg.compartment_center("slider_right")
    if grasp_x > (left + right) / 2:  # right compartment: the door must go left (q up)
        return 1 if door + DOOR_HALF_WIDTH > grasp_x - half and view.slide < view.cfg.slide_max - DOOR_STOP else 0
    return -1 if door - DOOR_HALF_WIDTH < grasp_x + half and view.slide > DOOR_STOP else 0


def carry_out(view: View, color: str, euler) -> np.ndarray:
    """The held block: up 1.5 cm off the floor, out toward the robot at that height, then up outside."""
    pos = view.block(color)[0]
    low = SLIDER_BLOCK_Z + LIFT_IN_CABINET
    if view.tcp[1] > OUT_Y + 0.01:  # still in (or at) the compartment
        if pos[2] < low - 0.005:  # first off the floor, straight up
            return move_block(view, color, (pos[0], pos[1], low), euler, speed=0.5)
        return move_block(view, color, (pos[0], pos[1] + OUT_Y - view.tcp[1], low), euler, speed=0.6)
    return move_block(view, color, (pos[0], pos[1], SLIDER_BLOCK_Z + LIFT_HEIGHT + 0.01), euler, speed=0.6)


def lift_block_slider(view: View, color: str) -> np.ndarray:
    pos, block_euler = view.block(color)
    azimuth = grasp_azimuth(block_euler[2], view.block_size(color))
    euler = tilted_euler(azimuth)
    closing = azimuth - np.pi / 2  # the fingers close along (sin az, -cos az)
    if holds(view, color, closing):
        return carry_out(view, color, euler)
    grasp = pos + grasp_offset(view, color, azimuth)
    if view.gripper < 0 and view.distance(grasp) < 0.02:
        if view.width > gripped_side(view, color, closing) + HELD_SLACK and view.width > 0.015:
            return stay(view, euler, CLOSE)  # still closing on it
        return stay(view, euler, OPEN)  # closed on nothing: let go, then grasp again
    sign = door_push(view, color, azimuth, grasp[0])
    if sign:  # the door would catch the hand: push it out of the way by its handle
        return move_slider_left(view) if sign > 0 else move_slider_right(view)
    if view.distance(grasp) < GRASP_REACH and view.turned_to(euler, 0.08):
        return stay(view, euler, CLOSE if view.width > FINGERS_OPEN else OPEN)
    return tilted_approach(view, grasp, azimuth, OPEN)


def tilted_approach(view: View, grasp, azimuth: float, gripper: float) -> np.ndarray:
    """Onto ``grasp`` along the tilted approach axis (cabinet._grasp_in_cabinet): from the pre-grasp point PREGRASP
    back along it, reached from the via point in front of the compartment, reached half tilted (straight at a
    point this near the robot's base, fully tilted, the arm cannot reach)."""
    euler = tilted_euler(azimuth)
    pregrasp = grasp - PREGRASP * approach_axis(azimuth)
    via = np.array([grasp[0], VIA_Y, VIA_Z])
    if on_segment(view.tcp, pregrasp, grasp) < 0.015:  # on the last leg: turned fully first, then along it
        if not view.turned_to(euler, 0.1):
            return stay(view, euler, gripper)
        return move_toward(view, grasp, euler, gripper, speed=0.6)
    if on_segment(view.tcp, via, pregrasp) < 0.025:  # in front of the compartment: tilting on to the pre-grasp
        return move_toward(view, pregrasp, euler, gripper)
    clear = get_clear(view, VIA_Z, view.euler, gripper)
    if clear is not None:
        return clear
    return move_toward(view, via, tilted_euler(azimuth, SLIDER_TILT * VIA_TILT), gripper)


def _lift(color: str):
    def skill(view: View) -> np.ndarray:
        return lift_block_slider(view, color)
    skill.__name__ = f"lift_{color}_block_slider"
    return skill


# --- place the held block in the cabinet ----------------------------------------------------------------------
def place_spot(view: View, color: str) -> float:
    """x for the held block in the open compartment (cabinet.place_spot): its middle when empty, else the free x
    nearest to it with the fingers BLOCK_GAP clear of walls and blocks and the hand clear of the door."""
    side = open_compartment(view)
    lo, hi = compartment_bounds(view, side)
    slot = view.cfg.compartment_center(side)
    others = [(view.block(c)[0][0], footprint_half(view, c)[0]) for c in view.blocks
              if c != color and lo < view.block(c)[0][0] < hi and in_compartments(view.block(c)[0])]
    if not others:
        return slot
    reach = view.width / 2 + FINGER
    door = view.parts["slide_handle"][0]

    def room(x: float) -> float:
        return min([x - reach - lo, hi - x - reach] + [abs(x - bx) - reach - bh for bx, bh in others])

    def hand_clear(x: float) -> bool:
        return x + HAND_HALF_LENGTH < door - DOOR_HALF_WIDTH or x - HAND_HALF_LENGTH > door + DOOR_HALF_WIDTH

    xs = np.arange(lo, hi, 0.005)
    ok = [x for x in xs if room(x) >= BLOCK_GAP and hand_clear(x)]
    return float(min(ok, key=lambda x: abs(x - slot))) if ok else float(max(xs, key=room))


def place_tilt(view: View, color: str) -> float:
    """The one of PLACE_TILTS that holds the block nearest flat (cabinet.place_tilt); a cube: the most tilt."""
    if np.ptp(view.block_size(color)) < 1e-6:
        return SLIDER_TILT
    relative = euler_rotation(view.euler).T @ euler_rotation(view.block(color)[1])  # the block in the hand's frame
    return min(PLACE_TILTS, key=lambda t: long_axis_slope(euler_rotation(tilted_euler(FRONT_AZIMUTH, t)) @ relative))


def place_in_slider(view: View) -> np.ndarray:
    color = held_block(view)
    if color is None:  # let go (fingers opening round a block: wait), then back out of the cabinet and up
        near = [c for c in view.blocks if view.distance(view.block(c)[0]) < NEAR_BLOCK]
        if near and view.width < FINGERS_OPEN:
            return stay(view, view.euler, OPEN)
        return clear_or_stay(view, VIA_Z, view.euler, OPEN)
    x, tilt = place_spot(view, color), place_tilt(view, color)
    euler = tilted_euler(FRONT_AZIMUTH, tilt)
    pos, low = view.block(color)[0], lowest_z(view, color)
    lift = pos[2] - low  # the block's centre above its lowest corner
    if abs(pos[0] - x) < 0.03 and pos[1] > CABINET_Y[0] - 0.06 and low < PLANK_TOP + 0.03:
        # at the mouth, low: in over the floor (the hand stays in front), down, let go
        in_y = min(SLOT_Y, hand_out_y(tilt) + pos[1] - view.tcp[1])
        if pos[1] < in_y - 0.01:
            return move_block(view, color, (x, in_y, PLANK_TOP + 0.015 + lift), euler, speed=0.6)
        if low > PLANK_TOP + PLACE_CLEARANCE:
            return move_block(view, color, (x, in_y, PLANK_TOP + PLACE_CLEARANCE - 0.004 + lift), euler, speed=0.3)
        return stay(view, euler, OPEN)
    if abs(pos[0] - x) < 0.03:
        if view.turned_to(euler, 0.1):  # tilted in front of the spot: down to the mouth
            return move_block(view, color, (x, CABINET_Y[0] - 0.05, PLANK_TOP + 0.02 + lift), euler)
        return move_block(view, color, (x, STAGE_Y, STAGE_Z), euler)  # stage there and tilt
    if view.tcp[1] > TRAVEL_Y + 0.02 or pos[2] < STAGE_Z - 0.03:  # back and up first
        return move_block(view, color, (pos[0], min(pos[1], TRAVEL_Y), STAGE_Z), view.euler)
    return move_block(view, color, (x, TRAVEL_Y, STAGE_Z), view.euler)  # sideways in front of the door


# --- push a block into the open drawer ------------------------------------------------------------------------
def drawer_candidate(view: View) -> str | None:
    """The block resting on the table top (in front of the cabinet, not stacked) nearest the tray's x range and
    the table's front edge (blocks.drawer_candidate)."""
    best = None
    for color, (pos, _) in view.blocks.items():
        if not (TABLE_TOP < pos[2] < BLOCK_Z + 0.01 and TABLE_FRONT_Y - 0.03 < pos[1] < CABINET_Y[0] - 0.02
                and abs(pos[0]) < TABLE_HALF_X):
            continue
        cost = max(0.0, abs(pos[0] - view.cfg.drawer_x) - 0.15) + 0.1 * (pos[1] - TABLE_FRONT_Y)
        if best is None or cost < best[0]:
            best = (cost, color)
    return best[1] if best else None


def push_into_drawer(view: View) -> np.ndarray:
    euler = down_euler(PUSH_YAW)  # fingers closing along x: 2.4 cm wide along x, 2 cm deep along y
    release = let_go(view)  # a block left between the fingers (a rotation ends holding it): let go first
    if release is not None:
        return release
    color = drawer_candidate(view)
    if color is None:  # nothing left on the table top (the block is falling): up and out of the way
        return clear_or_stay(view, PUSH_SAFE_Z, euler, CLOSE)
    pos = view.block(color)[0]
    half = footprint_half(view, color)
    lo = view.cfg.drawer_x - DRAWER_INNER_HALF + half[0] + DRAWER_X_MARGIN
    hi = view.cfg.drawer_x + DRAWER_INNER_HALF - half[0] - DRAWER_X_MARGIN
    toward = np.array([0.0, -1.0, 0.0])  # toward the robot, over the front edge
    contact = np.array([pos[0], pos[1] + half[1] + FINGER_HALF_DEPTH + 0.002, PUSH_Z])
    # pushing it already: on while the block stays near the tray's range (the range keeps a 3 cm margin; a
    # block turning under the fingers widens its footprint and moves its back face)
    if lo - 0.02 <= pos[0] <= hi + 0.02 and engaged(view, contact, toward, across=0.02, behind=0.025, ahead=0.03):
        return push_along(view, contact, toward, euler, CLOSE, lead=0.03, speed=0.6)
    direction = toward
    if not lo <= pos[0] <= hi:  # beside the tray: push it sideways into the range first
        direction = np.array([1.0 if pos[0] < lo else -1.0, 0.0, 0.0])
        contact = np.array([pos[0] - direction[0] * (half[0] + FINGER_HALF_THICK + 0.002), pos[1], PUSH_Z])
        if engaged(view, contact, direction, across=0.012, behind=0.025, ahead=0.015):
            return push_along(view, contact, direction, euler, CLOSE, lead=0.03, speed=0.6)
    # down behind the face; straight down, or (near the table's right end, out of the arm's reach at the travel
    # height) down beside the contact, toward the robot's base, then slanting onto it
    target = contact - 0.012 * direction
    room = HIGH_REACH ** 2 - (target[1] - BASE_POSITION[1]) ** 2
    shift = max(0.0, target[0] - BASE_POSITION[0] - np.sqrt(max(room, 0.0))) if direction[1] < 0 else 0.0
    return approach(view, target, euler, CLOSE, entry=(-shift, 0, 0.05), travel_z=PUSH_SAFE_Z, leg=0.01)


SKILLS = {
    **{f"lift_{c}_block_slider": _lift(c) for c in ("red", "blue", "pink")},
    "place_in_slider": place_in_slider,
    "push_into_drawer": push_into_drawer,
}
