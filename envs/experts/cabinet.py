"""Scripted skills for the sliding cabinet: lift a block out of the open compartment, place the held block in it.

Geometry that shapes every motion here (envs/scene.py): the compartments are y 0.03-0.16 deep, 25 cm wide and
roofed at z 0.62, the floor (``plank_link``) is at z 0.441. A TCP pointing straight down cannot reach the floor:
the hand (7.4-16.6 cm above the TCP) and the wrist would pass through the roof. Inside the cabinet the TCP is
therefore *tilted*: the approach axis (hand z) turned ``SLIDER_TILT`` = 55 deg from vertical toward the back wall,
about the horizontal closing axis. The fingers then come in from the front under the roof while the hand stays
(almost) in front of the compartment. More tilt brings the elbow onto the table's front edge (the left
compartments are close to the robot's base); less puts the hand against the roof and walls. In Euler terms the
tilted TCP is (pi, -tilt, azimuth), the approach pointing along (cos az, sin az) horizontally; the fingers close
along (sin az, -cos az, 0), as for ``down_euler(az)``. The approach stays near straight in (az = pi/2): the hand
is 20 cm long along the closing axis, which leaves 2.5 cm each side in a compartment, so the hand may not turn.

- ``lift_{red,blue,pink}_block_slider``: tilted grasp of the block's front half across its 4 cm side (closing
  fingers turn a block up to ~30 deg off into line), raise 1.5 cm, pull the block out of the compartment, then
  raise it. The oracle (> 3 cm) fires only outside, so the episode ends with the block held flat by the tilted hand
  in front of the cabinet, not inside it, for whatever skill comes next (place_in_slider, place_in_drawer,
  stack_block).
  A door left half open (move_slider_X's oracle fires after 15 of its 28 cm) may cover part of the block's
  compartment: the hand, level with the door at the grasp, would catch its edge. The skill then first slides the
  door away from the block until it clears the hand (``door_target``, ``slide_door``: move_slider's handle push).
- ``place_in_slider``: the held block (held tilted, as lift_*_slider leaves it, or from above, as a table or drawer
  lift leaves it; then it turns with the hand) is carried in front of the open compartment, the hand tilts there,
  the block is servoed on its own pose (slip in the fingers is corrected) in over the floor, lowered until its
  lowest corner is 6 mm above it and released. A third of CALVIN's place_in_slider instances find a block already
  in that compartment: the block then goes beside it, where the hand clears the door. The whole hand always stays
  in front of the compartment (only the fingers and the block go in). The hand tilt is the one of 45 / 55 deg
  that holds the block nearest flat (a block gripped from above is tilted with the hand, and released at 55 deg a
  5.6 cm block would tip back onto its end). The oracle fires on release, so the gripper is then still at the
  compartment's mouth, fingertips up to 5 cm inside and 10 cm under the roof: a following skill should back out
  along -y before rising.
"""

from __future__ import annotations

import numpy as np

from envs.experts import articulated, landmarks
from envs.experts.motion import CLOSE, OPEN, carry_block, commanded_pose, hold_pose, servo_action, track
from envs.robot import wrap_angle
from envs.scene import CABINET_Y, PLANK_TOP, SLIDE_HANDLE_SIZE, TABLE_TOP, slide_handle_center

SLIDER_TILT = np.radians(55)  # approach this far from vertical (see the module doc)
FRONT_AZIMUTH = np.pi / 2  # approach straight in from the robot's side, toward +y
ALIGN_TOLERANCE = 0.5  # rad: a big block this far off is still turned into line by the closing fingers
MAX_AZIMUTH_DEV = 0.25  # rad: beyond ALIGN_TOLERANCE the approach turns, at most this far (walls)
GRASP_DZ = 0.004  # TCP this far above the block centre: the tilted fingertips clear the floor by ~8 mm
GRASP_FRONT = 0.018  # TCP this far in front of the block centre: the hand stays out of a centred block's slot
HAND_NEAR, HAND_HALF_THICK = 0.074, 0.032  # the hand starts this far behind the TCP; half its thickness
HAND_OUT_MARGIN = 0.004  # the hand's front face this far in front of the compartment when it must stay out
HAND_FIT = 0.015  # TCP this far off the compartment's middle still lets the hand in between its walls
PREGRASP = 0.09  # metres back along the approach axis before sliding the fingers onto the block
VIA_Y, VIA_Z, VIA_TILT = -0.06, 0.57, 0.5  # via point in front of the compartment, reached half tilted
LIFT_IN_CABINET = 0.015  # raise inside the compartment: below the oracle's 3 cm, so it fires outside
OUT_Y = -0.06  # TCP y once the block is out of the compartment (front at y = 0.03)
LIFT_HEIGHT = 0.05  # final raise above the start (the oracle needs > 0.03)
GRASP_ATTEMPTS = 3  # a missed or dropped grasp is retried from where the block lies
CLOSE_STEPS, OPEN_STEPS = 12, 8
STAGE_Y, STAGE_Z = -0.06, 0.52  # where place_in_slider tilts the hand, in front of the compartment
TRAVEL_Y = -0.10  # sideways moves pass this far in front: clear of the door (y >= -0.011) and its handle (-0.03)
SLOT_Y = 0.0924  # y of CALVIN's slider slots: how far in a placed block goes at most
PLACE_TILTS = (np.radians(45), SLIDER_TILT)  # hand tilts for placing (see place_tilt)
PLACE_CLEARANCE = 0.006  # lowest corner of the held block above the floor at release
# Cabinet walls as envs/scene.py builds them: outer walls 14 cm outside the compartment centres, a divider midway,
# all 2 cm thick; the door is 26 cm wide.
WALL_OFFSET, WALL = 0.14, 0.02
DOOR_HALF_WIDTH = 0.13
HAND_HALF_LENGTH = 0.105  # the hand along the closing axis, from the TCP
FINGER = 0.012  # finger thickness along the closing axis
BLOCK_GAP = 0.01  # free space kept between a placed block's fingers and a neighbour or a wall
DOOR_CLEARANCE = 0.01  # the door's edge kept this far beside the grasping hand (along x)
DOOR_EXTRA = 0.02  # a door in the way is slid this much further than the hand needs
DOOR_STOP = 0.004  # ... but no closer than this to the ends of its travel


# --- where things are ---------------------------------------------------------------------------------------------
def tilted_euler(azimuth: float, tilt: float | None = None) -> np.ndarray:
    """TCP Euler for an approach tilted ``tilt`` (default SLIDER_TILT) from vertical toward (cos az, sin az, 0)."""
    tilt = SLIDER_TILT if tilt is None else tilt
    return np.array([np.pi, -tilt, azimuth])


def approach_axis(azimuth: float, tilt: float | None = None) -> np.ndarray:
    tilt = SLIDER_TILT if tilt is None else tilt
    return np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])


def open_compartment(env) -> str:
    """The compartment the door leaves open: the left one at q = 0 ("right"), the right one at full travel."""
    q = env.table.articulation()["base__slide"]
    return "slider_left" if q < env.cfg.slide_max / 2 else "slider_right"


def compartment_bounds(env, side: str) -> tuple[float, float]:
    """Inner x extent of a compartment (between its outer wall and the divider)."""
    left, right = env.cfg.compartment_center("slider_left"), env.cfg.compartment_center("slider_right")
    middle = (left + right) / 2
    if side == "slider_left":
        return left - WALL_OFFSET + WALL, middle - WALL / 2
    return middle + WALL / 2, right + WALL_OFFSET - WALL


def door_x_range(env) -> tuple[float, float]:
    dx = slide_handle_center(env.cfg)[0]
    lo = landmarks.table_link_point(env, "slide_link", (dx - DOOR_HALF_WIDTH, 0.0, 0.0))[0]
    hi = landmarks.table_link_point(env, "slide_link", (dx + DOOR_HALF_WIDTH, 0.0, 0.0))[0]
    return min(lo, hi), max(lo, hi)


def block_side(env, color: str) -> str:
    """The compartment whose x range holds the block (the one beside the divider it is on)."""
    left, right = env.cfg.compartment_center("slider_left"), env.cfg.compartment_center("slider_right")
    return "slider_left" if landmarks.block_pose(env, color)[0][0] < (left + right) / 2 else "slider_right"


def door_target(env, color: str) -> float | None:
    """Slide joint q at which the door leaves room for the tilted grasp of ``color``, or None if it already does.

    The tilted hand reaches the block through the door's plane (y 0.015-0.025, its top at z 0.555): at the grasp
    the hand, 2 x HAND_HALF_LENGTH along the closing axis, is level with the door. Left by move_slider_X half way
    (CALVIN's oracle fires after 15 cm of the 28 cm travel), the door covers part of the compartment the block is
    in and the hand catches its edge: it is pushed sideways, the closing fingers shove the block against the back
    wall, out of reach. The door is then slid away from the block (toward -x, q up, for the right compartment;
    toward +x for the left one) far enough to clear the hand, by DOOR_EXTRA more, within its travel.
    """
    pos, euler = landmarks.block_pose(env, color)
    if not CABINET_Y[0] < pos[1] < CABINET_Y[1]:
        return None  # not in a compartment: the door is not in the way
    azimuth = grasp_azimuth(euler[2], landmarks.block_size(env, color))
    x = pos[0] + grasp_offset(env, color, azimuth)[0]
    half = HAND_HALF_LENGTH * abs(np.sin(azimuth)) + HAND_HALF_THICK * abs(np.cos(azimuth)) + DOOR_CLEARANCE
    q = env.table.articulation()["base__slide"]
    lo, hi = door_x_range(env)  # the door moves toward -x as q grows
    if block_side(env, color) == "slider_right":
        if hi <= x - half:
            return None
        target = q + hi - (x - half) + DOOR_EXTRA
    else:
        if lo >= x + half:
            return None
        target = q - ((x + half) - lo) - DOOR_EXTRA
    target = float(np.clip(target, DOOR_STOP, env.cfg.slide_max - DOOR_STOP))
    return target if abs(target - q) > DOOR_STOP else None


def slide_door(env, target_q: float):
    """Slide the door to ``target_q``: ``articulated``'s move_slider push of the handle's trailing side, to a given
    q instead of 19 cm on."""
    sign = 1 if target_q > env.table.articulation()["base__slide"] else -1  # +1: toward -x
    euler = articulated.tilted_euler(articulated.PUSH_YAW, articulated.SLIDER_TILT)
    done = lambda: sign * (env.table.articulation()["base__slide"] - target_q) >= 0
    front_edge, _ = articulated.fingertip_edges(articulated.SLIDER_TILT)

    def contact():
        handle = landmarks.slide_handle(env)
        side = SLIDE_HANDLE_SIZE[0] / 2 + articulated.FINGER_HALF_THICK + 0.003
        y = handle[1] + SLIDE_HANDLE_SIZE[1] / 2 - 0.003 - front_edge[1]
        return np.array([handle[0] + sign * side, y,
                         handle[2] - SLIDE_HANDLE_SIZE[2] / 2 + 0.01 + articulated.FINGER_TIP])

    yield from articulated._clear(env, euler, CLOSE)
    for _ in range(articulated.ATTEMPTS):
        yield from articulated._approach(env, contact() + [sign * 0.01, 0, 0], euler, CLOSE, travel_z=0.62,
                                         tolerance=0.008)
        if (yield from articulated.push(env, contact, np.array([-sign, 0.0, 0.0]), done, euler, lead=0.03,
                                        speed=0.7, max_steps=150)):
            break
        yield from articulated._retreat(env, (sign * 0.03, -0.03, 0.0), euler)
    yield from articulated._retreat(env, (sign * 0.02, -0.05, 0.0), euler)


def hand_out_y(tilt: float) -> float:
    """Largest TCP y (straight-in approach at ``tilt``) that keeps the whole hand in front of the compartments."""
    return CABINET_Y[0] + HAND_NEAR * np.sin(tilt) - HAND_HALF_THICK * np.cos(tilt) - HAND_OUT_MARGIN


def euler_rotation(env, euler) -> np.ndarray:
    return np.array(env.p.getMatrixFromQuaternion(env.p.getQuaternionFromEuler(euler))).reshape(3, 3)


def long_axis_slope(rotation: np.ndarray) -> float:
    """Angle of a block's long (x) axis from horizontal: 0 when it lies on a long face."""
    return float(np.arcsin(min(1.0, abs(rotation[2, 0]))))


def half_width_x(env, color: str) -> float:
    """Half the x extent of a block's footprint."""
    _, euler = landmarks.block_pose(env, color)
    sx, sy, _ = landmarks.block_size(env, color)
    return 0.5 * (abs(np.cos(euler[2])) * sx + abs(np.sin(euler[2])) * sy)


def blocks_in(env, side: str, exclude: str) -> list[str]:
    lo, hi = compartment_bounds(env, side)
    found = []
    for color in landmarks.BLOCK_COLORS:
        pos, _ = landmarks.block_pose(env, color)
        if color != exclude and lo < pos[0] < hi and CABINET_Y[0] < pos[1] < CABINET_Y[1] and pos[2] < 0.6:
            found.append(color)
    return found


def block_lowest_z(env, color: str) -> float:
    """World z of the block's lowest corner (a held block may be tilted)."""
    pos, euler = landmarks.block_pose(env, color)
    rot = euler_rotation(env, euler)
    half = landmarks.block_size(env, color) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return float(pos[2] + np.min(corners @ rot.T[:, 2]))


# --- plans --------------------------------------------------------------------------------------------------------
def grasp_azimuth(block_yaw: float, size) -> float:
    """Approach azimuth for a tilted grasp of a block of this yaw: straight in (+y) unless that cannot work.

    Straight in, the fingers close along world x. Closing fingers turn a block into line with them (the grasp
    pivots it on the floor), so blocks up to 5.6 cm long are grasped at any yaw: across the 4 cm side, or across
    the long side, whichever is nearer (at most 45 deg off). A big (8 cm) block only fits across its 4 cm side
    and is turned in only up to ALIGN_TOLERANCE; beyond, the approach turns toward the block's long axis, at most
    MAX_AZIMUTH_DEV (further, the hand hits the compartment's walls).
    """
    if size[0] <= 0.06:
        return FRONT_AZIMUTH
    dev = float(wrap_angle(block_yaw - FRONT_AZIMUTH))
    dev = float(wrap_angle(dev + np.pi)) if abs(dev) > np.pi / 2 else dev  # the 4 cm side's two directions
    excess = np.sign(dev) * max(0.0, abs(dev) - ALIGN_TOLERANCE)
    return float(FRONT_AZIMUTH + np.clip(excess, -MAX_AZIMUTH_DEV, MAX_AZIMUTH_DEV))


def grasp_offset(env, color: str, azimuth: float) -> np.ndarray:
    """TCP minus block centre for the tilted grasp: up GRASP_DZ, and toward the front of the block.

    Gripping the block's front half keeps the hand (almost) in front of the compartment: fully (TCP at y <=
    hand_out_y) when the block is too far off the compartment's middle for the hand to fit between the walls, as
    far as the fingertips can stay 4 mm inside the block's front face.
    """
    pos, euler = landmarks.block_pose(env, color)
    size = landmarks.block_size(env, color)
    depth = abs(np.cos(euler[2] - azimuth)) * size[0] + abs(np.sin(euler[2] - azimuth)) * size[1]
    front = GRASP_FRONT
    if abs(pos[0] - np.mean(compartment_bounds(env, open_compartment(env)))) > HAND_FIT:
        front = max(front, pos[1] - hand_out_y(SLIDER_TILT))
    front = min(front, depth / 2 - 0.004)
    return np.array([-front * np.cos(azimuth), -front * np.sin(azimuth), GRASP_DZ])


def place_spot(env, color: str) -> float:
    """x for the held block in the open compartment.

    The slot's x (CALVIN's, the compartment's middle) when the compartment is empty. Otherwise the free x nearest
    to it that leaves the fingers BLOCK_GAP from walls and other blocks, with the hand (outside the compartment)
    clear of the door; if there is none, the x with the most room.
    """
    side = open_compartment(env)
    lo, hi = compartment_bounds(env, side)
    slot = env.cfg.compartment_center(side)
    reach = env.robot.observation()[6] / 2 + FINGER  # fingers' half extent, closed on the held block
    others = [(landmarks.block_pose(env, c)[0][0], half_width_x(env, c)) for c in blocks_in(env, side, color)]
    door_lo, door_hi = door_x_range(env)

    def room(x: float) -> float:  # free space around the fingers at x (negative: a collision)
        gaps = [x - reach - lo, hi - x - reach] + [abs(x - bx) - reach - bh for bx, bh in others]
        return min(gaps)

    def hand_clear(x: float) -> bool:
        return x + HAND_HALF_LENGTH < door_lo or x - HAND_HALF_LENGTH > door_hi

    if not others:
        return slot
    xs = np.arange(lo, hi, 0.005)
    ok = [x for x in xs if room(x) >= BLOCK_GAP and hand_clear(x)]
    if ok:
        return float(min(ok, key=lambda x: abs(x - slot)))
    return float(max(xs, key=room))


def place_tilt(env, color: str) -> float:
    """Hand tilt for carrying the held block in: the one of PLACE_TILTS that holds it closest to flat.

    The block turns with the hand. Gripped tilted (by lift_*_slider) it is flat at SLIDER_TILT. Gripped from above
    it is tilted as much as the hand; released so, it must tip forward onto its bottom, which needs its centre in
    front of its lowest edge: tilt < atan(length / height), 54.5 deg for the 5.6 cm block (at 55 it stands up on
    its end). 45 deg is the least tilt at which the hand still stays in front of the compartment.
    """
    if np.ptp(landmarks.block_size(env, color)) < 1e-6:
        return SLIDER_TILT  # a cube lies flat whichever way it tips: tilt most, the hand furthest out
    hand = euler_rotation(env, env.robot.tcp_pose()[1])
    relative = hand.T @ euler_rotation(env, landmarks.block_pose(env, color)[1])  # the block in the hand's frame

    def slope(tilt: float) -> float:
        return long_axis_slope(euler_rotation(env, tilted_euler(FRONT_AZIMUTH, tilt)) @ relative)

    return min(PLACE_TILTS, key=slope)


# --- moves --------------------------------------------------------------------------------------------------------
# ``motion.track`` without an integral term: the moves end on the real TCP (or block) within tolerance, or once the
# target is at the goal and the TCP has stopped getting closer for PATIENCE steps (with a 1 kg block in the fingers
# the arm sags ~1 cm below its target; the next move, or the guarded descent, takes it from where it is).
PATIENCE = 4


def move_block_to(env, color: str, goal, euler, gripper: float = CLOSE, max_steps: int = 80, speed: float = 1.0,
                  tolerance: float = 0.004, lowest_z: float | None = None, max_tcp_y: float | None = None):
    """Carry the HELD block so that its centre reaches ``goal`` (``motion.carry_block``), with the TCP at ``euler``.

    With ``lowest_z`` the goal's z is chosen so that the block's lowest corner ends at ``lowest_z`` (for a tilted
    block); ``max_tcp_y`` caps how far in the TCP goes.
    """
    def block_goal():
        pos, _ = landmarks.block_pose(env, color)
        target = np.array(goal, dtype=float)
        if lowest_z is not None:
            target[2] = lowest_z + pos[2] - block_lowest_z(env, color)
        if max_tcp_y is not None:  # the TCP sits (pos - tcp) behind the block's centre
            target[1] = min(target[1], max_tcp_y + pos[1] - env.robot.tcp_pose()[0][1])
        return target

    yield from carry_block(env, color, block_goal, euler, gripper, tolerance=tolerance, max_steps=max_steps,
                           speed=speed, patience=PATIENCE)


def lower_block_until(env, color: str, lowest_z: float, step: float = 0.003, max_steps: int = 30):
    """Guarded descent: lower the held block until its lowest corner is at ``lowest_z`` (the arm's sag under the
    block's weight makes a computed TCP height unreliable by ~1 cm)."""
    position, euler = commanded_pose(env)
    for _ in range(max_steps):
        if block_lowest_z(env, color) <= lowest_z:
            return
        position[2] -= step
        yield servo_action(env, position, euler, CLOSE)


# --- skills -------------------------------------------------------------------------------------------------------
def holds(env, color: str) -> bool:
    """Both fingers on the block (it may still touch the floor)."""
    block = env.table.blocks[f"block_{color}"]
    fingers = {c[4] for c in env.p.getContactPoints(bodyA=block, bodyB=env.robot.uid)}
    return set(env.robot.finger_joints) <= fingers  # a finger joint's index is its link's


def lift_block_slider(env, color: str):
    target_q = door_target(env, color)
    if target_q is not None:  # a half-open door would catch the hand: slide it out of the way first
        yield from slide_door(env, target_q)
    for _ in range(GRASP_ATTEMPTS):
        yield from _grasp_in_cabinet(env, color)
        if not holds(env, color):  # missed: open and back off along the approach, then try again
            yield from hold_pose(env, 6, OPEN)
            continue
        # Out of the compartment low (the oracle needs > 3 cm, so it fires only once the block is outside).
        start, euler = commanded_pose(env)
        yield from track(env, start + [0.0, 0.0, LIFT_IN_CABINET], euler, CLOSE, tolerance=0.005, speed=0.5,
                         patience=PATIENCE)
        yield from track(env, [start[0], OUT_Y, start[2] + LIFT_IN_CABINET], euler, CLOSE, tolerance=0.005,
                         speed=0.6, patience=PATIENCE)
        yield from track(env, [start[0], OUT_Y, start[2] + LIFT_HEIGHT + 0.01], euler, CLOSE, tolerance=0.005,
                         speed=0.6, patience=PATIENCE)
        if holds(env, color):
            return
        yield from hold_pose(env, 6, OPEN)  # dropped on the way: open and start again from where it lies


def _grasp_in_cabinet(env, color: str):
    """Tilted approach and grasp of a block lying in (or in front of) the open compartment."""
    pos, euler = landmarks.block_pose(env, color)
    tcp, orn = env.robot.tcp_pose()
    if tcp[1] > TRAVEL_Y + 0.01 and abs(tcp[0] - pos[0]) > 0.03:  # e.g. at the door's handle: back off first
        yield from track(env, [tcp[0], TRAVEL_Y, max(tcp[2], VIA_Z)], orn, OPEN, tolerance=0.02, patience=PATIENCE)
    azimuth = grasp_azimuth(euler[2], landmarks.block_size(env, color))
    grip_euler, approach = tilted_euler(azimuth), approach_axis(azimuth)
    # In front of the compartment, half tilted (the hand clears the roof's front edge), tilting fully on the way
    # to the pre-grasp point on the approach axis, then along the axis onto the block's front half.
    yield from track(env, [pos[0], VIA_Y, VIA_Z], tilted_euler(azimuth, SLIDER_TILT * VIA_TILT), OPEN,
                     tolerance=0.02, patience=PATIENCE, synced=True)
    offset = grasp_offset(env, color, azimuth)
    pos, _ = landmarks.block_pose(env, color)
    yield from track(env, pos + offset - PREGRASP * approach, grip_euler, OPEN, tolerance=0.006, patience=PATIENCE,
                     synced=True)
    pos, _ = landmarks.block_pose(env, color)
    yield from track(env, pos + offset, grip_euler, OPEN, tolerance=0.004, speed=0.6, patience=PATIENCE)
    yield from hold_pose(env, CLOSE_STEPS, CLOSE)


def place_in_slider(env):
    # The held block; failing that (it also touches something), one that both fingers grip.
    color = landmarks.held_block(env) or next((c for c in landmarks.BLOCK_COLORS if holds(env, c)), None)
    if color is None:
        return
    x = place_spot(env, color)
    # Straight in (a yawed hand brings one end of its 20 cm forward onto the walls); the block turns with it.
    tilt = place_tilt(env, color)
    euler = tilted_euler(FRONT_AZIMUTH, tilt)
    # 1. the block in front of the open compartment, high enough to pass over anything on the table; tilt there
    #    (a block held from above turns with the hand).
    pos, _ = landmarks.block_pose(env, color)
    z, carry = max(pos[2], STAGE_Z), commanded_pose(env)[1]
    if abs(pos[0] - x) > 0.03 or pos[2] < TABLE_TOP + 0.02:
        # back (and up: e.g. out of the drawer, clear of the table's edge), then sideways in front of the door
        yield from move_block_to(env, color, [pos[0], min(pos[1], TRAVEL_Y), z], carry, tolerance=0.01)
        yield from move_block_to(env, color, [x, TRAVEL_Y, z], carry, tolerance=0.01)
    yield from move_block_to(env, color, [x, STAGE_Y, z], carry, tolerance=0.01)
    yield from track(env, commanded_pose(env)[0], euler, CLOSE, tolerance=0.01, max_steps=40, patience=PATIENCE)
    # 2. to the compartment's mouth, low; straight in over the floor, with the whole hand kept in front of the
    #    compartment (the block, ahead of the TCP, is then well inside); a guarded descent to just above the floor;
    #    let go.
    yield from move_block_to(env, color, [x, CABINET_Y[0] - 0.05, 0.0], euler, lowest_z=PLANK_TOP + 0.02,
                             tolerance=0.008)
    yield from move_block_to(env, color, [x, SLOT_Y, 0.0], euler, lowest_z=PLANK_TOP + 0.015, speed=0.6,
                             max_tcp_y=hand_out_y(tilt))
    yield from lower_block_until(env, color, PLANK_TOP + PLACE_CLEARANCE)
    yield from hold_pose(env, OPEN_STEPS, OPEN)
    # 3. back out along the approach axis, then out of the cabinet (the oracle has usually fired by now)
    yield from track(env, commanded_pose(env)[0] - 0.06 * approach_axis(euler[2], tilt), euler, OPEN, tolerance=0.01,
                     patience=PATIENCE)
    yield from track(env, [x, VIA_Y, VIA_Z], euler, OPEN, tolerance=0.02, patience=PATIENCE)


def _lift(color: str):
    def skill(env):
        yield from lift_block_slider(env, color)
    skill.__name__ = f"lift_{color}_block_slider"
    return skill


SKILLS = {
    **{f"lift_{c}_block_slider": _lift(c) for c in landmarks.BLOCK_COLORS},
    "place_in_slider": place_in_slider,
}
