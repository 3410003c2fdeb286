"""Scripted skills for grasping: lift a block from the table or the open drawer, place it in the drawer, stack and
unstack blocks.

Grasps are top-down: the TCP points down (possibly tilted about the closing axis so that the hand leans toward
the robot, away from the table top over the drawer), the fingers close across a vertical pair of the block's faces
at most 6 cm apart (the 4 cm y side first). A small planner picks the grasp whose open hand and fingers stay clear
of the table's own collision boxes and of the other blocks, at the grasp pose and on the way down
(``plan_grasp``). Targets are re-read from the simulator at every step (``motion.track`` with a callable goal), so
a perturbed expert keeps aiming at where the block really is, and a grasp that failed (the block is not held after
lifting) is retried. Moves carry an integral term (``IK_BIAS``) against the IK's offset away from home and a held
block's sag, and give up after ``PATIENCE`` settled steps without progress. The collision checks use oriented 3-D
boxes (``Box``), unlike blocks.py's footprints in the table plane.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from envs.experts import landmarks
from envs.experts.motion import (CLOSE, HOME_YAW, OPEN, Actions, carry_block, commanded_pose, down_euler,
                                 gripper_width, hold, rise_clear, safe_yaw, servo_action, tcp_position, track)
from envs.robot import wrap_angle
from envs.scene import CABINET_Y, DRAWER_SIZE, TABLE_TOP, contacts

APPROACH = 0.08  # metres above the grasp point where the descent starts
SAFE_Z = TABLE_TOP + 0.08  # TCP height that clears the table top, the drawer walls and the blocks on the table
LIFT = 0.10  # lift height above the grasp point (the oracles need > 0.05)
HALF_HEIGHT = 0.02  # every block is 4 cm high when lying flat
TABLE_EDGE_Y = -0.18  # front edge of the table top; its slab (z 0.40-0.44) covers the drawer behind it
DRAWER_WALL = 0.01
GRASP_TRIES = 3
MAX_GRASP_WIDTH = 0.06  # the open fingers are 8 cm apart; wider faces leave no room to come down around them
# The open hand in the TCP frame (x: across the fingers, y: closing axis, z: pointing down), as boxes (centre,
# half size): the hand body 7.4-16.6 cm above the TCP, 6.4 x 20 cm; the fingers 2 x 1.2 cm, 4 cm from the middle,
# reaching 1.3 cm below the TCP.
HAND_BOXES = (
    (np.array([0.0, 0.0, -0.12]), np.array([0.032, 0.10, 0.046])),
    (np.array([0.0, 0.046, -0.0345]), np.array([0.01, 0.006, 0.0475])),
    (np.array([0.0, -0.046, -0.0345]), np.array([0.01, 0.006, 0.0475])),
)
CLEARANCE = 0.003  # obstacles are grown by this much in the collision checks
TILTS = (0.0, 0.25, 0.45, 0.65)  # radians about the closing axis, hand leaning toward -y
UNSTACK_LOAD = 5.0  # newtons the top block keeps pressing on the bottom one while it is slid off (half its weight)
ARM_STIFFNESS = 5e4  # newtons per metre the position-controlled arm presses with per metre of target below the TCP
IK_BIAS = 0.03  # m per axis the integral term may shift a move's target by (motion.track's max_bias)
PATIENCE = 10  # settled steps without getting closer before a move gives up (blocked, or the IK's orientation error)


# --- reading the state -----------------------------------------------------------------------------------------
def tcp_velocity(env) -> np.ndarray:
    state = env.p.getLinkState(env.robot.uid, env.robot.tcp_link, computeLinkVelocity=True)
    return np.array(state[6])


def block_contacts(env, color: str) -> set[int]:
    """Uids of the bodies touching a block."""
    return {uid for uid, _ in contacts(env.p, env.table.blocks[f"block_{color}"])}


def is_held(env, color: str) -> bool:
    return block_contacts(env, color) == {env.robot.uid}


# --- geometry: oriented boxes -----------------------------------------------------------------------------------
@dataclass
class Box:
    center: np.ndarray
    rot: np.ndarray  # columns: the box axes in world
    half: np.ndarray


def boxes_overlap(a: Box, b: Box) -> bool:
    """Separating-axis test for two oriented boxes (after the cheap test of their world AABBs)."""
    d = b.center - a.center
    if np.any(np.abs(d) > np.abs(a.rot) @ a.half + np.abs(b.rot) @ b.half):
        return False
    axes = np.vstack([a.rot.T, b.rot.T, np.cross(a.rot.T[:, None, :], b.rot.T[None, :, :]).reshape(9, 3)])
    norms = np.linalg.norm(axes, axis=1)
    axes = axes[norms > 1e-6] / norms[norms > 1e-6, None]
    reach = np.abs(axes @ a.rot) @ a.half + np.abs(axes @ b.rot) @ b.half
    return not bool(np.any(np.abs(axes @ d) > reach))


_TABLE_SHAPES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # PlayTable -> its box shapes


def table_boxes(env) -> list[Box]:
    """The table's collision boxes (top, cabinet, drawer tray, ...) where they are now."""
    p, uid = env.p, env.table.uid
    if env.table not in _TABLE_SHAPES:  # the shapes never change; only the link poses do
        _TABLE_SHAPES[env.table] = [(link, np.array(d[3]) / 2, d[5], d[6])
                                    for link in [-1, *range(p.getNumJoints(uid))]
                                    for d in p.getCollisionShapeData(uid, link) if d[2] == p.GEOM_BOX]
    boxes = []
    for link, half, local_pos, local_orn in _TABLE_SHAPES[env.table]:
        if link == -1:
            frame = p.getBasePositionAndOrientation(uid)
        else:
            frame = p.getLinkState(uid, link, computeForwardKinematics=True)[:2]
        pos, orn = p.multiplyTransforms(frame[0], frame[1], local_pos, local_orn)
        boxes.append(Box(np.array(pos), np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3), half))
    return boxes


def block_box(env, color: str) -> Box:
    pos, orn = env.p.getBasePositionAndOrientation(env.table.blocks[f"block_{color}"])
    rot = np.array(env.p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    return Box(np.array(pos), rot, landmarks.block_size(env, color) / 2)


def obstacles(env, ignore: tuple[str, ...], near: np.ndarray, radius: float = 0.3) -> list[Box]:
    """Table boxes and blocks (other than ``ignore``) within ``radius`` of ``near``, grown by CLEARANCE."""
    boxes = table_boxes(env) + [block_box(env, c) for c in landmarks.BLOCK_COLORS if c not in ignore]
    near_boxes = []
    for box in boxes:
        reach = np.abs(box.rot) @ box.half  # half extents of the box's world AABB
        if np.all(np.abs(box.center - near) <= reach + radius):
            near_boxes.append(Box(box.center, box.rot, box.half + CLEARANCE))
    return near_boxes


def tcp_rotation(yaw: float, tilt: float) -> Rotation:
    """TCP pointing down at ``yaw``, then turned by ``tilt`` about its own closing (y) axis."""
    return Rotation.from_euler("xyz", down_euler(yaw)) * Rotation.from_euler("y", tilt)


def hand_collides(positions, rot: Rotation, boxes: list[Box]) -> bool:
    """Whether the open hand, at any of the TCP ``positions`` with orientation ``rot``, overlaps one of ``boxes``.
    (World AABBs first, all pairs at once; the exact test only for the pairs whose AABBs overlap.)"""
    if not boxes:
        return False
    matrix = rot.as_matrix()
    positions = np.atleast_2d(positions)
    centers = np.array([c for c, _ in HAND_BOXES]) @ matrix.T  # (parts, 3), relative to the TCP
    halves = [h for _, h in HAND_BOXES]
    part_reach = np.array([np.abs(matrix) @ h for h in halves])  # (parts, 3)
    box_centers = np.array([b.center for b in boxes])
    box_reach = np.array([np.abs(b.rot) @ b.half for b in boxes])
    world = positions[:, None, :] + centers[None]  # (positions, parts, 3)
    gap = np.abs(world[:, :, None, :] - box_centers[None, None]) <= part_reach[None, :, None] + box_reach[None, None]
    for i, j, k in zip(*np.nonzero(np.all(gap, axis=-1))):
        if boxes_overlap(Box(world[i, j], matrix, halves[j]), boxes[k]):
            return True
    return False


# --- grasp planning ---------------------------------------------------------------------------------------------
@dataclass
class GraspPlan:
    """A grasp relative to the block: the TCP at block centre + R_block @ offset (+ ``lift`` in world z)."""
    color: str
    offset: np.ndarray  # block frame
    yaw: float
    tilt: float
    width: float  # block extent across the fingers
    lift: float = 0.0

    def point(self, env) -> np.ndarray:
        pos, orn = env.p.getBasePositionAndOrientation(env.table.blocks[f"block_{self.color}"])
        rot = np.array(env.p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(pos) + rot @ self.offset + [0.0, 0.0, self.lift]

    def euler(self) -> np.ndarray:
        return tcp_rotation(self.yaw, self.tilt).as_euler("xyz")

    def pregrasp(self, env, back: float = APPROACH) -> np.ndarray:
        """``back`` metres back along the TCP's approach axis (straight up unless tilted)."""
        return self.point(env) - back * tcp_rotation(self.yaw, self.tilt).apply([0.0, 0.0, 1.0])

    def above(self, env) -> np.ndarray:
        """Above the pre-grasp point, at SAFE_Z at least (a block in the drawer is approached from above the table
        top's level, not through the drawer's walls)."""
        pre = self.pregrasp(env)
        return pre + [0.0, 0.0, max(0.0, SAFE_Z - pre[2])]


def grasp_candidates(env, color: str) -> list[tuple[float, GraspPlan]]:
    """(cost, plan) for every closing axis, slide along the block and tilt; cheapest first."""
    box = block_box(env, color)
    vertical = int(np.argmax(np.abs(box.rot[2])))
    size = 2 * box.half
    out = []
    for axis in range(3):
        if axis == vertical or size[axis] > MAX_GRASP_WIDTH:
            continue
        closing = box.rot[:, axis].copy()
        closing[2] = 0.0
        closing /= np.linalg.norm(closing)
        yaw = np.arctan2(closing[0], -closing[1])
        yaw = safe_yaw(env, wrap_angle(np.array([yaw, yaw + np.pi])), box.center)
        along = 3 - axis - vertical  # the other horizontal block axis: the fingers may sit anywhere along it
        slack = max(0.0, box.half[along] - 0.012)
        for tilt in TILTS:
            rot = tcp_rotation(yaw, tilt)
            lean = -rot.as_matrix()[:, 2]  # from the TCP toward the hand
            signed_tilt = tilt if lean[1] <= 0 else -tilt
            for slide in np.unique(np.round(np.linspace(-slack, slack, 5), 4)):
                for squeeze in (0.0, -0.012, 0.012):  # off-centre along the closing axis (one finger nearer)
                    for high in (0.0, 0.012):  # higher on the block: the hand clears the drawer's walls
                        offset = np.zeros(3)
                        offset[along], offset[axis] = slide, squeeze
                        cost = (abs(wrap_angle(yaw - HOME_YAW)) * 0.1 + tilt * 0.5 + abs(slide) * 3
                                + abs(squeeze) * 3 + high * 5 + (0.05 if size[axis] > 0.045 else 0.0))
                        lift = high + (0.006 if tilt else 0.0)  # a tilted finger reaches lower
                        out.append((cost, GraspPlan(color, offset, yaw, signed_tilt, float(size[axis]), lift)))
    out.sort(key=lambda c: c[0])
    return out


def plan_grasp(env, color: str) -> GraspPlan:
    """The cheapest grasp whose open hand is clear of the table and the other blocks, at the grasp and on the
    way to it (down to the pre-grasp point, then along the approach axis); if there is none, the cheapest that
    merely touches them; else the plain one."""
    candidates = grasp_candidates(env, color)
    block = block_box(env, color)
    rotations: dict = {}
    backs = np.array([0.0, 0.02, 0.04, 0.06, APPROACH])
    for clearance in (CLEARANCE, -0.001):
        boxes = [Box(b.center, b.rot, b.half - CLEARANCE + clearance)
                 for b in obstacles(env, ignore=(color,), near=block.center, radius=0.2)]
        for _, plan in candidates:
            key = (plan.yaw, plan.tilt)
            if key not in rotations:
                rotations[key] = tcp_rotation(*key)
            rot = rotations[key]
            point = block.center + block.rot @ plan.offset + [0.0, 0.0, plan.lift]
            path = point - backs[:, None] * rot.as_matrix()[:, 2]
            path = np.vstack([path, path[-1] + [0, 0, 0.04], path[-1] + [0, 0, 0.10]])
            if not hand_collides(path, rot, boxes):
                return plan
    return candidates[0][1]


def grasp(env, color: str) -> Actions:
    """Come down over a block with the fingers open, along the TCP's approach axis, and close them on it."""
    plan = plan_grasp(env, color)
    yield from track(env, lambda: plan.above(env), plan.euler(), OPEN, tolerance=0.01, max_steps=60, max_bias=IK_BIAS,
                     patience=PATIENCE)
    plan = plan_grasp(env, color)  # re-plan from above: the block may have been nudged
    yield from track(env, lambda: plan.above(env), plan.euler(), OPEN, tolerance=0.008, max_steps=30,
                     max_bias=IK_BIAS, patience=PATIENCE)
    yield from track(env, lambda: plan.pregrasp(env), plan.euler(), OPEN, tolerance=0.006, max_steps=30,
                     max_bias=IK_BIAS, patience=PATIENCE)
    yield from track(env, lambda: plan.point(env), plan.euler(), OPEN, tolerance=0.004, max_steps=50, speed=0.7,
                     max_bias=IK_BIAS, patience=PATIENCE)
    # Let the arm settle first: fingers closing on a block while the arm still sinks press it down hard.
    yield from hold(env, 4, OPEN, until=lambda: np.linalg.norm(tcp_velocity(env)) < 0.01)
    yield from hold(env, 15, CLOSE, until=lambda: gripper_width(env) < plan.width + 0.002)
    yield from hold(env, 3, CLOSE)


def _slab_overlap(env, color: str) -> float:
    """How far (along -y) the block still reaches under the table top's front edge (plus a margin)."""
    box = block_box(env, color)
    if box.center[2] > TABLE_TOP - 0.04:  # on the table or higher: no table top above it
        return 0.0
    reach_y = (np.abs(box.rot) @ box.half)[1]
    return max(0.0, box.center[1] + reach_y - (TABLE_EDGE_Y - 0.01))


def pick(env, color: str, lift: float = LIFT) -> Actions:
    """Grasp a block from above and lift it by ``lift``; retried while the block does not end up held.

    A block in the drawer that reaches under the table top is first drawn out toward the robot, 1 cm up."""
    for _ in range(GRASP_TRIES):
        yield from grasp(env, color)
        start, euler = commanded_pose(env)
        out = _slab_overlap(env, color)
        if out > 0:
            goal = start + [0.0, -out, 0.01]
            yield from track(env, goal, euler, CLOSE, tolerance=0.006, max_steps=20, speed=0.5, max_bias=IK_BIAS,
                             patience=PATIENCE)
        top = commanded_pose(env)[0][:2]
        yield from track(env, np.r_[top, start[2] + lift], euler, CLOSE, tolerance=0.01, max_steps=30, speed=0.6,
                         max_bias=IK_BIAS, patience=PATIENCE)
        if is_held(env, color):
            return
        yield from hold(env, 6, OPEN)  # missed: open and try again from above


def lift_block(color: str, surface: str):
    def skill(env) -> Actions:
        yield from rise_clear(env)
        yield from pick(env, color)
        yield from hold(env, 5, CLOSE)
    skill.__name__ = f"lift_{color}_block_{surface}"
    return skill


# --- carrying a held block ---------------------------------------------------------------------------------------
def held_offset(env, color: str) -> np.ndarray:
    """Block centre minus TCP position (constant while the block is held and the TCP keeps its orientation)."""
    return landmarks.block_pose(env, color)[0] - tcp_position(env)


def carry(env, color: str, block_goal: Callable[[], np.ndarray], euler, tolerance: float = 0.006,
          max_steps: int = 80, speed: float = 1.0) -> Actions:
    """Move the held block's centre to ``block_goal()`` (re-read every step), keeping the grip closed."""
    yield from carry_block(env, color, block_goal, euler, CLOSE, tolerance=tolerance, max_steps=max_steps,
                           speed=speed, max_bias=IK_BIAS, patience=PATIENCE)


def release(env, color: str, retreat: float = APPROACH) -> Actions:
    """Open the fingers until they let go of the block, then move straight up."""
    yield from hold(env, 15, OPEN, until=lambda: gripper_width(env) > 0.075)
    top = commanded_pose(env)[0] + [0, 0, retreat]
    yield from track(env, top, None, OPEN, tolerance=0.01, max_steps=30, max_bias=IK_BIAS, patience=PATIENCE)


def _carry_euler(env, color: str, turn: float = 0.0) -> np.ndarray:
    """The TCP orientation that holds the block level (its most vertical axis straight up), from the current one,
    then turned by ``turn`` about world z. Keeps a tilted grasp tilted and undoes a block that slipped askew."""
    box = block_box(env, color)
    up = box.rot[:, int(np.argmax(np.abs(box.rot[2])))]
    up = up * np.sign(up[2])
    level, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [up])
    tcp = Rotation.from_quat(env.p.getLinkState(env.robot.uid, env.robot.tcp_link)[5])
    return (Rotation.from_euler("z", turn) * level * tcp).as_euler("xyz")


def _half_z(env, color: str) -> float:
    """Half the block's vertical extent."""
    box = block_box(env, color)
    return float((np.abs(box.rot) @ box.half)[2])


def _bottom(env, color: str) -> float:
    return float(block_box(env, color).center[2]) - _half_z(env, color)


def _hop(env, color: str, goal_xy: Callable[[], np.ndarray], clear_z: float, euler) -> Actions:
    """Raise the held block until its bottom is at ``clear_z`` at least (above the blocks on the table), then travel
    level to above ``goal_xy``."""
    rise = max(0.0, clear_z - _bottom(env, color))
    start = landmarks.block_pose(env, color)[0] + [0, 0, rise]
    yield from carry(env, color, lambda: start, euler, tolerance=0.01, max_steps=20)
    yield from carry(env, color, lambda: np.r_[goal_xy(), start[2]], euler, tolerance=0.01, max_steps=60)


# --- place in the drawer ---------------------------------------------------------------------------------------
def drawer_drop_point(env, color: str) -> np.ndarray:
    """Where the held block's centre goes down in the open drawer: in the tray's exposed part, midway between its
    front wall and the table top's edge (each with the block's extent and a margin), 1 cm above the floor."""
    floor = landmarks.table_link_point(env, "drawer_link", (0.0, 0.0, DRAWER_WALL))  # floor top, tray centre
    front = landmarks.table_link_point(env, "drawer_link", (0.0, -DRAWER_SIZE[1] / 2 + DRAWER_WALL, 0.0))[1]
    box = block_box(env, color)
    reach = np.abs(box.rot) @ box.half
    # The hand must stay in front of the table top too (it is 6.4 cm thick across the fingers).
    yaw = commanded_pose(env)[1][2]
    hand_y = abs(np.sin(yaw)) * 0.032 + abs(np.cos(yaw)) * 0.10
    tcp_to_block = box.center[1] - tcp_position(env)[1]
    lo = front + reach[1] + 0.01
    hi = min(TABLE_EDGE_Y - reach[1] - 0.01, TABLE_EDGE_Y - hand_y - 0.01 + tcp_to_block)
    y = (lo + hi) / 2 if lo < hi else lo
    return np.array([floor[0], y, floor[2] + reach[2] + 0.01])


def place_in_drawer(env) -> Actions:
    color = landmarks.held_block(env)
    if color is None:
        return
    for _ in range(GRASP_TRIES):
        if not is_held(env, color):  # dropped on the way (e.g. knocked by a perturbation): pick it up again
            yield from pick(env, color)
            continue
        euler = _carry_euler(env, color)
        yield from _hop(env, color, lambda: drawer_drop_point(env, color)[:2], TABLE_TOP + 0.07, euler)
        yield from carry(env, color, lambda: drawer_drop_point(env, color), euler, tolerance=0.006, max_steps=60)
        yield from release(env, color)
        yield from hold(env, 5, OPEN)  # the oracle fires once the block lies in the drawer


# --- stack and unstack ------------------------------------------------------------------------------------------
def _on_table(env, color: str) -> bool:
    """The block rests on the table top (touches its base link) and on nothing movable or the robot."""
    table = env.table.uid
    touching = contacts(env.p, env.table.blocks[f"block_{color}"])
    return (table, -1) in touching and {uid for uid, _ in touching} == {table}


def _reachable_from_above(env, color: str) -> bool:
    """Not under the cabinet roof or the table top, not fallen off the table, not touching the robot."""
    pos = landmarks.block_pose(env, color)[0]
    under_table = pos[2] < TABLE_TOP - 0.04 and pos[1] > TABLE_EDGE_Y
    return (pos[1] < CABINET_Y[0] - 0.01 and not under_table and pos[2] > 0.30
            and env.robot.uid not in block_contacts(env, color))


def stack_target(env, held: str) -> str | None:
    """The block to stack on: the nearest other block lying on the table top; else any other block reachable from
    above (on the button, in the drawer: the oracle only wants the held block to end on a block)."""
    here = landmarks.block_pose(env, held)[0]
    options = [c for c in landmarks.BLOCK_COLORS if c != held and _reachable_from_above(env, c)]
    if not options:
        return None
    return min(options, key=lambda c: (not _on_table(env, c),
                                       np.linalg.norm(landmarks.block_pose(env, c)[0][:2] - here[:2])))


def _alignment_turn(env, held: str, base: str, resting: np.ndarray) -> float:
    """Turn about z that makes the held block parallel to the base block (mod pi) by the smaller rotation; crosswise
    instead when the hand would then hit something (e.g. the cabinet front behind a block turned along y)."""
    parallel = wrap_angle(landmarks.block_pose(env, base)[1][2] - landmarks.block_pose(env, held)[1][2])
    parallel = float((parallel + np.pi / 2) % np.pi - np.pi / 2)
    crosswise = parallel - np.sign(parallel) * np.pi / 2 if parallel else np.pi / 2
    boxes = obstacles(env, ignore=(held,), near=resting)
    offset = held_offset(env, held)
    for turn in (parallel, crosswise):
        rot = Rotation.from_euler("xyz", _carry_euler(env, held, turn))
        tcp = resting - Rotation.from_euler("z", turn).apply(offset)
        if not hand_collides([tcp + [0, 0, 0.003], tcp + [0, 0, 0.03]], rot, boxes):
            return turn
    return parallel


def _normal_force(env, a: str, b: str) -> float:
    """Total contact normal force between two blocks (N)."""
    blocks = env.table.blocks
    return float(sum(c[9] for c in env.p.getContactPoints(blocks[f"block_{a}"], blocks[f"block_{b}"])))


def _touching(env, a: str, b: str) -> bool:
    return env.table.blocks[f"block_{b}"] in block_contacts(env, a)


def stack_block(env) -> Actions:
    held = landmarks.held_block(env)
    if held is None:
        return
    for _ in range(GRASP_TRIES):
        if not is_held(env, held):  # dropped, or let go off the base block: pick it up again
            yield from pick(env, held)
            continue
        base = stack_target(env, held)
        if base is None:
            return
        yield from _stack_on(env, held, base)
        yield from hold(env, 5, OPEN)  # the oracle fires once the block rests on the base block only


def _stack_on(env, held: str, base: str) -> Actions:
    # Where the held block's centre is when it rests on the base block (both flat: centres 4 cm apart).
    resting = lambda: landmarks.block_pose(env, base)[0] + [0, 0, _half_z(env, base) + _half_z(env, held)]  # noqa
    euler = _carry_euler(env, held)
    yield from _hop(env, held, lambda: resting()[:2], resting()[2] - _half_z(env, held) + 0.03, euler)
    euler = _carry_euler(env, held, _alignment_turn(env, held, base, resting()))
    yield from carry(env, held, lambda: resting() + [0, 0, 0.02], euler, tolerance=0.005, max_steps=40)
    # Lower slowly until the blocks touch.
    for _ in range(30):
        if _touching(env, held, base):
            yield from hold(env, 2, CLOSE)  # let it come to rest on the base before letting go
            break
        action = servo_action(env, resting() - [0, 0, 0.005] - held_offset(env, held), euler, CLOSE)
        action[:3] = np.clip(action[:3], -0.3, 0.3)
        yield action
    yield from release(env, held)


def stacked_pair(env) -> tuple[str, str] | None:
    """(top, bottom) of a stack: the top block touches only blocks (as unstack's oracle wants) and lies higher."""
    blocks = {env.table.blocks[f"block_{c}"]: c for c in landmarks.BLOCK_COLORS}
    for color in landmarks.BLOCK_COLORS:
        touching = block_contacts(env, color)
        if touching and touching <= set(blocks):
            below = [blocks[u] for u in touching
                     if landmarks.block_pose(env, blocks[u])[0][2] < landmarks.block_pose(env, color)[0][2]]
            if below:
                return color, below[0]
    return None


def _support(env, color: str, direction: np.ndarray) -> float:
    """Half extent of a block's footprint along a horizontal direction."""
    box = block_box(env, color)
    return float(np.abs(box.rot.T @ direction) @ box.half)


def _free_space(env, xy: np.ndarray, ignore: tuple[str, ...]) -> float:
    """Clearance of a spot on the table top: distance to the table's edges, the cabinet front, the button and
    the other blocks."""
    clear = [xy[0] + 0.40, 0.40 - xy[0], xy[1] - (TABLE_EDGE_Y + 0.03), 0.0 - xy[1]]
    clear.append(np.linalg.norm(xy - np.asarray(env.cfg.button[:2])) - 0.06)
    for c in landmarks.BLOCK_COLORS:
        if c not in ignore:
            clear.append(np.linalg.norm(xy - landmarks.block_pose(env, c)[0][:2]) - 0.07)
    return min(clear)


def unstack_slide(env, top: str, bottom: str) -> np.ndarray:
    """Horizontal displacement that moves the top block just clear of the bottom one, along one of the bottom
    block's axes: the shortest that lands in free table space, else the roomiest."""
    top_pos, bottom_pos = landmarks.block_pose(env, top)[0], landmarks.block_pose(env, bottom)[0]
    rot = block_box(env, bottom).rot
    options = []
    for axis in (rot[:, 1], rot[:, 0]):
        axis = np.array([axis[0], axis[1], 0.0]) / np.linalg.norm(axis[:2])
        for direction in (axis, -axis):
            gap = _support(env, top, direction) + _support(env, bottom, direction) + 0.012
            move = max(0.0, gap - (top_pos - bottom_pos) @ direction) * direction
            options.append((_free_space(env, top_pos[:2] + move[:2], ignore=(top, bottom)), move))
    free = [move for clearance, move in options if clearance > 0.03]
    if free:
        return min(free, key=np.linalg.norm)
    return max(options, key=lambda o: o[0])[1]


def unstack_block(env) -> Actions:
    pair = stacked_pair(env)
    if pair is None:
        return
    top, bottom = pair
    yield from rise_clear(env)
    yield from grasp(env, top)
    # Slide the top block sideways off the bottom one instead of lifting it: it then leaves the bottom block above
    # free table (the oracle fires there), not over the stack, where letting go would stack it again. The arm
    # carries about half the block's weight meanwhile: pressing it down would drag the bottom block along by
    # friction, carrying all of it would lift it off (restacked as soon as it is let go).
    # The press is a force law on how far the commanded target sits below the TCP (the arm's stiffness), so its
    # actions move the target under either reference (``motion.reference_frame``). Under "tcp" the slide starts from
    # the TCP: a grasp that ended pressing on the block may have left the target up to MAX_LEAD below it.
    start, euler = commanded_pose(env)
    slide = unstack_slide(env, top, bottom)
    z = start[2]
    for step in range(60):
        if not _touching(env, top, bottom):
            break
        z += np.clip(0.5 * (_normal_force(env, top, bottom) - UNSTACK_LOAD) / ARM_STIFFNESS, -0.001, 0.001)
        progress = min(1.0, max(0, step - 3) * 0.006 / max(np.linalg.norm(slide), 1e-6))  # unload first
        goal = np.r_[(start + progress * slide)[:2], z]
        yield servo_action(env, goal, euler, CLOSE, reference="target")
    # Put it down on the table and let go.
    down = np.r_[landmarks.block_pose(env, top)[0][:2], TABLE_TOP + HALF_HEIGHT + 0.003]
    yield from carry(env, top, lambda: down, _carry_euler(env, top), tolerance=0.006, max_steps=30, speed=0.5)
    yield from release(env, top)


SKILLS = {
    **{f"lift_{c}_block_table": lift_block(c, "table") for c in landmarks.BLOCK_COLORS},
    **{f"lift_{c}_block_drawer": lift_block(c, "drawer") for c in landmarks.BLOCK_COLORS},
    "place_in_drawer": place_in_drawer,
    "stack_block": stack_block,
    "unstack_block": unstack_block,
}
