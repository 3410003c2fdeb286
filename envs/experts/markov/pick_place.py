"""Markov skills for grasping: lift a block from the table or the drawer, place it in the drawer, stack, unstack.

The geometry is the scripted expert's (``envs/experts/pick_place.py``): top-down grasps across a pair of the block's
vertical faces at most 6 cm apart, possibly tilted about the closing axis (the hand leaning toward the robot, away
from the table top over the drawer), chosen by the cheapest candidate whose open hand clears the table's boxes and
the other blocks (``HAND_BOXES``, ``hand_collides``). Here the obstacle boxes are built from the view (the layout
gives the drawer and the door where they are now) and the grasp is re-chosen every frame from the block's current
pose, so nothing is planned ahead.

Whether a block is held is read from the gripper: the last command closed, the finger gap between the closed-on-
nothing gap and the block's width, and the block within a few centimetres of the TCP. The phases of every skill:
  held           -> the task's leg (lift; carry over the drawer and lower; carry over the other block and lower),
                    then open once the block sits on the destination;
  closed, empty  -> open in place (let go of whatever the previous subtask held, or of a missed grasp);
  closing        -> at the grasp pose with the fingers between open and the block's width: wait;
  opening        -> the fingers not yet open round a block: wait (moving would drag a just-released block);
  open           -> at the grasp pose: close; else approach it (``moves.approach``: get clear, travel, descend).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from envs.experts.markov.moves import approach
from envs.experts.markov.view import CLOSE, OPEN, View, move_toward, stay
from envs.experts.motion import HOME_YAW, J7_LIMIT, _azimuth
from envs.experts.pick_place import (APPROACH, CLEARANCE, DRAWER_WALL, MAX_GRASP_WIDTH, TABLE_EDGE_Y, TILTS, Box,
                                     hand_collides, tcp_rotation)
from envs.robot import BASE_POSITION, wrap_angle
from envs.scene import CABINET_TOP, CABINET_Y, DRAWER_KNOB, DRAWER_SIZE, TABLE_TOP
from envs.scene_configs import BLOCKS

FINGERS_OPEN = 0.07  # a gap above this counts as open
EMPTY_GAP = 0.025  # closed on nothing the gap goes to ~0; on a block it stays at the block's 4 cm
HELD_REACH = 0.045  # m from the TCP within which a block between closed fingers counts as held
GRASP_REACH = 0.006  # m from the grasp point at which the fingers close
TRAVEL_Z = 0.56  # TCP height of travel over the table (clears blocks, a stack of two and the drawer's walls)
LIFT = 0.09  # m above its resting height the lifted block's centre goes (the oracle needs > 0.05)
CARRY_BOTTOM = TABLE_TOP + 0.07  # a carried block's bottom travels this high (clears the blocks on the table)
# The arm's reach: the wrist (WRIST m up the hand's axis from the TCP) within REACH of the shoulder (joint 2).
SHOULDER = np.asarray(BASE_POSITION) + [0.0, 0.0, 0.333]
WRIST, REACH = 0.25, 0.785
DROP_HIGH = 0.05  # m above the drawer's floor from which a block is let fall, at most (a leaning hand)


# --- reading the view -----------------------------------------------------------------------------------------
def _box(view: View, color: str) -> Box:
    pos, euler = view.block(color)
    return Box(np.asarray(pos, float), Rotation.from_euler("xyz", euler).as_matrix(), view.block_size(color) / 2)


def _half_z(view: View, color: str) -> float:
    box = _box(view, color)
    return float((np.abs(box.rot) @ box.half)[2])


def holding(view: View, color: str) -> bool:
    """Closed fingers stopped by a block (gap well above the empty one), and that block is at the TCP."""
    return bool(view.gripper < 0 and EMPTY_GAP < view.width < MAX_GRASP_WIDTH + 0.005
                and view.distance(view.block(color)[0]) < HELD_REACH)


def held_block(view: View) -> str | None:
    held = [c for c in BLOCKS if holding(view, c)]
    return min(held, key=lambda c: view.distance(view.block(c)[0])) if held else None


def _drawer_origin(view: View) -> np.ndarray:
    """The drawer link's frame (the tray's floor bottom, centre), from the knob that moves with it."""
    return view.parts["drawer_handle"] - np.asarray(DRAWER_KNOB[0])


def in_drawer(view: View, color: str) -> bool:
    pos, o = view.block(color)[0], _drawer_origin(view)
    return bool(abs(pos[0] - o[0]) < DRAWER_SIZE[0] / 2 and abs(pos[1] - o[1]) < DRAWER_SIZE[1] / 2
                and pos[2] < TABLE_TOP - 0.04)


def _boxes(view: View, ignore: str, floor: bool = True) -> list[Box]:
    """The table's collision boxes that a grasp can meet (as built by envs/scene.py: top, cabinet walls and roof,
    door, drawer tray, its floor unless not ``floor``), and the other blocks, grown by CLEARANCE."""
    eye, cfg = np.eye(3), view.cfg
    spans = [((-0.44, -0.18, TABLE_TOP - 0.04), (0.44, 0.18, TABLE_TOP))]  # table top
    lo, hi = cfg.compartment_center("slider_left") - 0.14, cfg.compartment_center("slider_right") + 0.14
    mid = (cfg.compartment_center("slider_left") + cfg.compartment_center("slider_right")) / 2
    y0, y1 = CABINET_Y
    for x in (lo + 0.01, hi - 0.01, mid):
        spans.append(((x - 0.01, y0, TABLE_TOP), (x + 0.01, y1, CABINET_TOP)))
    spans.append(((lo, y0, CABINET_TOP), (hi, y1, CABINET_TOP + 0.02)))
    door = view.parts["slide_handle"][0]
    spans.append(((door - 0.13, y0 - 0.015, 0.445), (door + 0.13, y0 - 0.005, 0.555)))
    o, (w, d, h), t = _drawer_origin(view), DRAWER_SIZE, DRAWER_WALL
    for a, b in [((-w / 2, -d / 2, 0), (w / 2, d / 2, t if floor else 0)),
                 ((-w / 2, -d / 2, 0), (w / 2, -d / 2 + t, h - t)),
                 ((-w / 2, d / 2 - t, 0), (w / 2, d / 2, h - t)), ((-w / 2, -d / 2, 0), (-w / 2 + t, d / 2, h - t)),
                 ((w / 2 - t, -d / 2, 0), (w / 2, d / 2, h - t))]:
        spans.append((o + a, o + b))
    boxes = [Box((np.add(a, b)) / 2, eye, (np.subtract(b, a)) / 2 + CLEARANCE) for a, b in spans]
    for c in BLOCKS:
        if c != ignore:
            box = _box(view, c)
            boxes.append(Box(box.center, box.rot, box.half + CLEARANCE))
    return boxes


def _j7_after(view: View, yaw: float, xy) -> float:
    """Wrist joint 7 once the hand points down at ``yaw`` over ``xy`` (``motion.predicted_j7`` from the view)."""
    return float(view.joints[6] - wrap_angle(yaw - view.euler[2]) + _azimuth(xy) - _azimuth(view.tcp))


def _safe_yaw(view: View, yaw: float, xy) -> float:
    """Of ``yaw`` and ``yaw + pi`` (the same grasp), the one turned to the least with joint 7 in range."""
    options = wrap_angle(np.array([yaw, yaw + np.pi]))
    return float(min(options, key=lambda y: abs(wrap_angle(y - view.euler[2]))
                     + (10.0 if abs(_j7_after(view, y, xy)) > J7_LIMIT else 0.0)))


def _reach(tcp, rot: Rotation) -> float:
    """How far the wrist is from the shoulder with the TCP at ``tcp`` turned ``rot``: the arm's IK stops short
    beyond REACH (measured: a hand pointing down gets no further than x 0.34-0.37 over the table's right end)."""
    wrist = np.asarray(tcp, float) - WRIST * rot.as_matrix()[:, 2]
    return float(np.linalg.norm(wrist - SHOULDER))


def grasp_pose(view: View, color: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(TCP point, Euler, entry offset) of the cheapest grasp whose open hand is clear of the obstacles at the grasp
    and on the way down to it: ``pick_place.grasp_candidates`` and ``plan_grasp`` computed from the view."""
    box = _box(view, color)
    vertical = int(np.argmax(np.abs(box.rot[2])))
    size = 2 * box.half
    boxes = [b for b in _boxes(view, color) if np.all(np.abs(b.center - box.center)
                                                       <= np.abs(b.rot) @ b.half + 0.25)]
    far = _reach(np.r_[box.center[:2], TRAVEL_Z], Rotation.from_euler("xyz", (np.pi, 0.0, 0.0))) > REACH
    candidates = []
    for axis in range(3):
        if axis == vertical or size[axis] > MAX_GRASP_WIDTH:
            continue
        closing = box.rot[:, axis].copy()
        yaw = _safe_yaw(view, float(np.arctan2(closing[0], -closing[1])), box.center)
        along = 3 - axis - vertical
        slack = max(0.0, box.half[along] - 0.012)
        for tilt in TILTS:
            rot = tcp_rotation(yaw, tilt)
            signed = tilt if -rot.as_matrix()[1, 2] <= 0 else -tilt  # lean toward -y (the robot)
            signs = [signed]
            if far and tilt:  # out at the arm's reach: also the lean that points the fingers away from its base
                outward = box.center[:2] - BASE_POSITION[:2]
                away = tilt if tcp_rotation(yaw, tilt).as_matrix()[:2, 2] @ outward > 0 else -tilt
                signs += [away] if away != signed else []
            for lean in signs:
                for slide in np.unique(np.round(np.linspace(-slack, slack, 5), 4)):
                    for squeeze in (0.0, -0.012, 0.012):
                        for high in (0.0, 0.012):
                            cost = (abs(wrap_angle(yaw - HOME_YAW)) * 0.1 + tilt * 0.5 + abs(slide) * 3
                                    + abs(squeeze) * 3 + high * 5 + (0.05 if size[axis] > 0.045 else 0.0))
                            offset = np.zeros(3)
                            offset[along], offset[axis] = slide, squeeze
                            lift = high + (0.006 if tilt else 0.0)
                            if far:  # beyond the reach at the grasp or over its entry: only if nothing else fits
                                rot = tcp_rotation(yaw, lean)
                                point = box.center + box.rot @ offset + [0.0, 0.0, lift]
                                over = point - APPROACH * rot.as_matrix()[:, 2]
                                over[2] = max(over[2], TRAVEL_Z)
                                cost += 1.0 if max(_reach(point, rot), _reach(over, rot)) > REACH else 0.0
                            candidates.append((cost, yaw, lean, offset, lift))
    candidates.sort(key=lambda c: c[0])
    backs = np.array([0.0, 0.02, 0.04, 0.06, APPROACH])[:, None]
    first = None
    for _, yaw, tilt, offset, lift in candidates:
        rot = tcp_rotation(yaw, tilt)
        point = box.center + box.rot @ offset + [0.0, 0.0, lift]
        axis_down = rot.as_matrix()[:, 2]
        pose = (point, rot.as_euler("xyz"), -APPROACH * axis_down)
        first = first or pose
        path = np.vstack([point - backs * axis_down, point - APPROACH * axis_down + [[0, 0, 0.04], [0, 0, 0.10]]])
        if not hand_collides(path, rot, boxes):
            return pose
    return first


# --- the shared phases ------------------------------------------------------------------------------------------
def get_block(view: View, color: str) -> np.ndarray:
    """Every phase but 'held': let go of anything else, come down onto the grasp pose open, close, wait."""
    point, euler, entry = grasp_pose(view, color)
    near = view.distance(point)
    if view.gripper < 0:
        if near < 0.02 and view.width > view.block_size(color)[1] + 0.002:  # still closing on it
            return stay(view, euler, CLOSE)
        return stay(view, view.euler, OPEN)  # closed on nothing, or on something else: let go in place
    if EMPTY_GAP < view.width < FINGERS_OPEN and any(view.distance(view.block(c)[0]) < HELD_REACH for c in BLOCKS):
        return stay(view, view.euler, OPEN)  # still opening round a block: a just-released block is left alone
    # (Fingers nearly shut are round no block: one jammed against a block's side (the previous subtask pushed it)
    # does not open until the hand moves off, so it goes on to the approach, which rises first.)
    if near < GRASP_REACH and view.turned_to(euler, 0.08):
        return stay(view, euler, CLOSE)
    return approach(view, point, euler, OPEN, entry=entry, travel_z=TRAVEL_Z, leg=0.012, orn_tolerance=0.1)


def level_euler(view: View, color: str) -> np.ndarray:
    """The TCP orientation that holds the held block level (its most vertical axis straight up), from the current
    one (``pick_place._carry_euler``): keeps a tilted grasp tilted, and turns back a hand the IK lets roll away."""
    box = _box(view, color)
    up = box.rot[:, int(np.argmax(np.abs(box.rot[2])))]
    level, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [up * np.sign(up[2])])
    return (level * Rotation.from_euler("xyz", view.euler)).as_euler("xyz")


def carry(view: View, color: str, goal, euler=None, speed: float = 1.0) -> np.ndarray:
    """Move the held block's centre toward ``goal`` (the TCP goal is offset by where the block sits in the hand)."""
    pos = view.block(color)[0]
    euler = view.euler if euler is None else euler
    return move_toward(view, view.tcp + np.asarray(goal, float) - pos, euler, CLOSE, speed)


def carry_over(view: View, color: str, goal, euler, bottom: float) -> np.ndarray | None:
    """Bring the held block over ``goal``: low and away, straight up until its bottom is at ``bottom``; then level
    (at ``bottom`` at least) toward above ``goal``, turning to ``euler``. None once it is over ``goal`` (within
    8 mm) and turned: the caller's descent."""
    pos = view.block(color)[0]
    low, half = pos[2] - _half_z(view, color), _half_z(view, color)
    off = float(np.linalg.norm(pos[:2] - np.asarray(goal)[:2]))
    if off < 0.008 and view.turned_to(euler, 0.06):
        return None
    if low < bottom - 0.01 and off > 0.02:  # rising first keeps it off the blocks and walls on the way
        return carry(view, color, (pos[0], pos[1], bottom + half))
    return carry(view, color, (goal[0], goal[1], max(low, bottom) + half), euler)


# --- lift ---------------------------------------------------------------------------------------------------------
def _surface(view: View, surface: str) -> float:
    return TABLE_TOP if surface == "table" else float(_drawer_origin(view)[2] + DRAWER_WALL)


def lift_block(color: str, surface: str):
    def skill(view: View) -> np.ndarray:
        if not holding(view, color):
            return get_block(view, color)
        pos = view.block(color)[0]
        # Under the table top (a block deep in the drawer): draw it out toward the robot first, 1 cm up.
        reach_y = (np.abs(_box(view, color).rot) @ _box(view, color).half)[1]
        under = pos[1] + reach_y - (TABLE_EDGE_Y - 0.01)
        if pos[2] < TABLE_TOP - 0.04 and under > 0:
            return carry(view, color, pos + [0.0, -under - 0.005, 0.01], speed=0.5)
        # Lift straight up to LIFT above its resting height on the surface (the oracle fires on the way).
        return carry(view, color, (pos[0], pos[1], _surface(view, surface) + _half_z(view, color) + LIFT), speed=0.6)
    skill.__name__ = f"lift_{color}_block_{surface}"
    return skill


# --- place in the drawer ------------------------------------------------------------------------------------------
def drawer_drop_point(view: View, color: str) -> np.ndarray:
    """``pick_place.drawer_drop_point`` from the view: the tray's exposed part, midway between its front wall and
    the table top's edge (with the block's extent, the hand's and a margin), 1 cm above the floor. A hand that leans
    (the 55 deg grasp from the sliding cabinet) would meet the front wall down there: then the spot along the tray
    and the height (up to DROP_HIGH above the floor) at which the hand, held as it is now, clears the walls and the
    table top (``hand_collides``), the lowest first."""
    o = _drawer_origin(view)
    box = _box(view, color)
    reach = np.abs(box.rot) @ box.half
    yaw = view.euler[2]
    hand_y = abs(np.sin(yaw)) * 0.032 + abs(np.cos(yaw)) * 0.10
    front = o[1] - DRAWER_SIZE[1] / 2 + DRAWER_WALL
    lo = front + reach[1] + 0.01
    hi = min(TABLE_EDGE_Y - reach[1] - 0.01, TABLE_EDGE_Y - hand_y - 0.01 + box.center[1] - view.tcp[1])
    y = (lo + hi) / 2 if lo < hi else lo
    floor_z = o[2] + DRAWER_WALL + reach[2]
    drop = np.array([o[0], y, floor_z + 0.01])
    if abs(wrap_angle(view.euler[0] - np.pi)) + abs(view.euler[1]) < 0.2:  # upright: the scripted expert's point
        return drop
    rot = Rotation.from_euler("xyz", view.euler)
    hand = view.tcp - box.center  # the TCP relative to the block, as it is held now
    boxes = _boxes(view, color, floor=False)
    top = min(TABLE_EDGE_Y - reach[1] - 0.01, y + 0.06)
    ys = [y] + ([] if top <= lo else list(np.linspace(top, lo, 7)))
    for above in np.arange(0.01, DROP_HIGH + 1e-6, 0.005):
        for spot in ys:
            point = np.array([o[0], spot, floor_z + above])
            if not hand_collides(point + hand + [[0.0, 0.0, 0.0], [0.0, 0.0, 0.03]], rot, boxes):
                return point
    return drop + [0.0, 0.0, DROP_HIGH - 0.01]


def _loose_block(view: View, exclude) -> str:
    """The block nearest the hand that is not ``exclude``d: the one a skill whose block fell picks up again."""
    return min((c for c in BLOCKS if not exclude(c)), key=lambda c: view.distance(view.block(c)[0]),
               default=BLOCKS[0])


def place_in_drawer(view: View) -> np.ndarray:
    color = held_block(view)
    if color is None:  # let go over the drawer (the oracle fires), or dropped on the way: pick it up again
        return get_block(view, _loose_block(view, lambda c: in_drawer(view, c)))
    drop = drawer_drop_point(view, color)
    euler = level_euler(view, color)
    move = carry_over(view, color, drop, euler, CARRY_BOTTOM)
    if move is not None:
        return move
    if view.block(color)[0][2] > drop[2] + 0.005:  # over the drop point: lower it
        return carry(view, color, drop - [0, 0, 0.01], euler, speed=0.7)
    return stay(view, view.euler, OPEN)  # on the floor, or 1 cm above it: let go


# --- stack and unstack --------------------------------------------------------------------------------------------
def _on_top(view: View, top: str, bottom: str) -> bool:
    a, b = view.block(top)[0], view.block(bottom)[0]
    return bool(a[2] - b[2] > 0.03 and np.linalg.norm(a[:2] - b[:2]) < 0.05)


def _reachable(view: View, color: str) -> bool:
    """Not under the cabinet roof or the table top, not fallen off the table."""
    pos = view.block(color)[0]
    return bool(pos[1] < CABINET_Y[0] - 0.01 and not (pos[2] < TABLE_TOP - 0.04 and pos[1] > TABLE_EDGE_Y)
                and pos[2] > 0.30)


def stack_base(view: View, held: str) -> str | None:
    """The nearest other block on the table top; else any other block reachable from above."""
    here = view.block(held)[0]
    options = [c for c in BLOCKS if c != held and _reachable(view, c)]
    return min(options, key=lambda c: (abs(view.block(c)[0][2] - (TABLE_TOP + 0.02)) > 0.01,
                                       np.linalg.norm(view.block(c)[0][:2] - here[:2])), default=None)


def stack_block(view: View) -> np.ndarray:
    held = held_block(view)
    if held is None:
        if any(_on_top(view, a, b) for a in BLOCKS for b in BLOCKS if a != b):  # let go on the base: get clear
            return move_toward(view, view.tcp + [0, 0, 0.04], view.euler, OPEN, speed=0.5)
        return get_block(view, _loose_block(view, lambda c: not _reachable(view, c)))
    base = stack_base(view, held)
    if base is None:
        return stay(view, view.euler, CLOSE)
    rest = view.block(base)[0] + [0.0, 0.0, _half_z(view, base) + _half_z(view, held)]
    # Turn the hand so that the held block lies parallel to the base one (mod 90 deg, the smaller turn).
    turn = wrap_angle(view.block(base)[1][2] - view.block(held)[1][2])
    turn = float((turn + np.pi / 4) % (np.pi / 2) - np.pi / 4)
    euler = view.euler + [0.0, 0.0, turn]
    move = carry_over(view, held, rest, euler, rest[2] - _half_z(view, held) + 0.03)
    if move is not None:
        return move
    if view.block(held)[0][2] > rest[2] + 0.003:  # over the base: lower it slowly until it sits on it
        return carry(view, held, rest - [0, 0, 0.005], euler, speed=0.4)
    return stay(view, view.euler, OPEN)


def unstack_block(view: View) -> np.ndarray:
    held = held_block(view)
    if held is not None:  # lift it off (the oracle fires as the blocks part), to the side the hand stands
        pos = view.block(held)[0]
        return carry(view, held, (pos[0], pos[1], TABLE_TOP + 0.02 + LIFT), speed=0.6)
    pairs = [(a, b) for a in BLOCKS for b in BLOCKS if a != b and _on_top(view, a, b)]
    if not pairs:
        return stay(view, view.euler, OPEN)
    top = max(pairs, key=lambda p: view.block(p[0])[0][2])[0]
    return get_block(view, top)


SKILLS = {
    **{f"lift_{c}_block_table": lift_block(c, "table") for c in BLOCKS},
    **{f"lift_{c}_block_drawer": lift_block(c, "drawer") for c in BLOCKS},
    "place_in_drawer": place_in_drawer,
    "stack_block": stack_block,
    "unstack_block": unstack_block,
}
