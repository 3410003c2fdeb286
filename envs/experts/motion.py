"""Motion primitives for the scripted experts: generators of CALVIN 7-D relative actions.

A skill is a generator that reads privileged state from the env each step and yields actions; it ends when its
goal is reached. Everything goes through the env's own relative-action interface (the target pose moves by at
most 0.02 m and 0.05 rad a step): no teleporting, no state writes. Because each step re-reads the state, a
perturbed expert corrects itself, which is what the demonstration recorder's noise injection relies on.

**The reference an action is computed from.** CALVIN's relative actions accumulate on a commanded target pose
(``use_target_pose``) that the arm follows a step or more behind, and that ``robot_obs`` does not hold. By default
(``reference="target"``) the primitives compute each action from that target: the recorded actions then depend on
something the policy cannot see. With ``reference="tcp"`` (``ScriptedExpert(env, reference="tcp")``) they compute
from the measured TCP pose instead, the pose in ``robot_obs``, as CALVIN's own ``rel_actions`` are labelled
(target − TCP): a servo toward a goal is then a function of the observation, and since the target integrates
the actions, it still settles the TCP exactly on the goal (asking for ``TCP_GAIN`` of the error each step, so as
not to overshoot it). Two things still read the target: a guard that lets no action put it more than ``MAX_LEAD``
ahead of the TCP (a goal the arm cannot reach would otherwise wind it up without bound), and unstack_block's slide,
a force law on the target's offset below the TCP (``pick_place.unstack_block``).

The one closed-loop move is ``track``: it servos the commanded target toward a goal (fixed, or re-read every step)
and ends on the *real* TCP, never on the commanded target (with noise injected into the actions the target never
sits exactly on the goal, and near the edge of the reach, or with a 1 kg block in the fingers, the IK leaves the
TCP up to a few cm off it). The skill families differ in how they want it to deal with that offset and with a
goal it cannot reach, so those are explicit parameters (``max_bias``, ``patience``) at their call sites.
"""

from __future__ import annotations

import contextlib
import contextvars
from typing import Callable, Iterator

import numpy as np

from envs.experts import landmarks
from envs.robot import BASE_POSITION, MAX_REL_ORN, MAX_REL_POS, WORKSPACE_HIGH, WORKSPACE_LOW, wrap_angle
from envs.scene import CABINET_TOP, CABINET_Y, TABLE_TOP

OPEN, CLOSE = 1.0, -1.0
DOWN_ROLL, DOWN_PITCH = np.pi, 0.0  # TCP pointing straight down (CALVIN's home orientation is close to it)
HOME_YAW = 1.5  # CALVIN's home TCP yaw; grasp yaws are chosen near it to keep joint 7 in range
J7_LIMIT = 2.65  # keep wrist joint 7 (limits +-2.8973) this far inside, with the IK's slack
SAFE_HEIGHT = TABLE_TOP + 0.08  # TCP z (0.52) from which the hand clears the table top, the drawer and the blocks
OPEN_WIDTH = 0.075  # finger gap (m) of a hand that has let go (fully open: 0.08)

# ``track``'s test that the commanded target has caught up with the command and the TCP has come to rest there
SETTLED_POS, SETTLED_ORN, STILL = 2e-3, 0.02, 1e-3  # m, rad, m a step
BIAS_GAIN = 0.8  # fraction of the settled error added to the integral term each settled step
MIN_GAIN = 5e-4  # m: what counts as getting closer, for ``patience``

REFERENCES = ("target", "tcp")
MAX_LEAD, MAX_LEAD_ORN = 0.03, 0.15  # m, rad: how far the "tcp" reference lets the commanded target lead the TCP
# "tcp" reference: the fraction of the TCP's remaining error one step of a move to a goal (``track``, ``hold_pose``)
# asks for, before the speed limit. The target integrates the actions and leads the TCP by about a step of motion,
# so asking for all of it overshoots by up to a centimetre; a quarter arrives as fast as the "target" reference and
# within 2 mm (measured on free reaches). Steps that move the target by a set amount (pushes, slides) take it whole.
TCP_GAIN = 0.25

Actions = Iterator[np.ndarray]
_reference = contextvars.ContextVar("reference", default="target")


@contextlib.contextmanager
def reference_frame(reference: str):
    """Run the primitives (e.g. one ``next()`` of a skill) with actions computed from ``reference``."""
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {list(REFERENCES)}, got {reference!r}")
    token = _reference.set(reference)
    try:
        yield
    finally:
        _reference.reset(token)


def _from_tcp(reference: str | None = None) -> bool:
    """Whether actions are computed from the TCP: ``reference`` if given, else the current one."""
    return (reference or _reference.get()) == "tcp"


def reference_gain(reference: str | None = None) -> float:
    return TCP_GAIN if _from_tcp(reference) else 1.0


def commanded_pose(env, reference: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The pose the primitives plan from (copies): the commanded target, or under the "tcp" reference the TCP.
    ``reference`` overrides the current one."""
    if _from_tcp(reference):
        position, euler = env.robot.tcp_pose()
        return np.array(position, float), np.array(euler, float)
    return env.robot.target_pos.copy(), env.robot.target_orn.copy()


# --- reading the robot -----------------------------------------------------------------------------------------
def tcp_position(env) -> np.ndarray:
    return env.robot.tcp_pose()[0]


def gripper_width(env) -> float:
    """The gap between the fingers (m; 0.08 fully open)."""
    robot = env.robot
    return float(sum(s[0] for s in env.p.getJointStates(robot.uid, robot.finger_joints)))


# --- single actions ----------------------------------------------------------------------------------------------
def servo_action(env, position, euler, gripper: float, speed: float = 1.0, reference: str | None = None,
                 gain: float = 1.0) -> np.ndarray:
    """The relative action that moves the target pose toward (position, euler) as fast as allowed (the translation
    scaled by ``speed``), asking for ``gain`` of the remaining error; ``reference`` overrides the current one."""
    start, start_euler = commanded_pose(env, reference)
    delta_pos = gain * (np.asarray(position) - start) / MAX_REL_POS
    delta_orn = gain * wrap_angle(np.asarray(euler) - start_euler) / MAX_REL_ORN
    # Scale the translation as a vector so that the path stays straight.
    scale = max(1.0, float(np.max(np.abs(delta_pos))))
    return limit_lead(env, np.concatenate([speed * delta_pos / scale, np.clip(delta_orn, -1, 1), [gripper]]))


def synced_action(env, position, euler, gripper: float, speed: float = 1.0, gain: float = 1.0) -> np.ndarray:
    """Relative action toward (position, euler) with translation and rotation advancing by the same fraction (the
    hand swings round while it travels; ``servo_action`` turns each axis at its own pace and may finish a large
    turn on the spot)."""
    start, start_euler = commanded_pose(env)
    dpos = gain * (np.asarray(position) - start) / MAX_REL_POS
    dorn = gain * wrap_angle(np.asarray(euler) - start_euler) / MAX_REL_ORN
    n = max(1.0, float(np.max(np.abs(dpos))) / speed, float(np.max(np.abs(dorn))))
    return limit_lead(env, np.concatenate([dpos / n, dorn / n, [gripper]]))


def still_action(gripper: float) -> np.ndarray:
    """No motion: the commanded target stays where it is (the arm comes to rest on it)."""
    return np.array([0, 0, 0, 0, 0, 0, gripper], np.float32)


def limit_lead(env, action: np.ndarray) -> np.ndarray:
    """Under the "tcp" reference, shorten the motion so that the commanded target ends at most ``MAX_LEAD`` (and
    ``MAX_LEAD_ORN`` per angle) from the TCP, or no farther than it already was (then it may only close in)."""
    action = np.asarray(action, np.float64)
    if _from_tcp():
        robot = env.robot
        tcp, tcp_euler = robot.tcp_pose()
        lead = robot.target_pos - tcp
        radius = max(MAX_LEAD, float(np.linalg.norm(lead)))
        new_lead = lead + action[:3] * MAX_REL_POS
        if np.linalg.norm(new_lead) > radius:
            action[:3] = (new_lead * radius / np.linalg.norm(new_lead) - lead) / MAX_REL_POS
        lead_orn = wrap_angle(robot.target_orn - tcp_euler)
        bound = np.maximum(MAX_LEAD_ORN, np.abs(lead_orn))
        action[3:6] = (np.clip(lead_orn + action[3:6] * MAX_REL_ORN, -bound, bound) - lead_orn) / MAX_REL_ORN
    return action.astype(np.float32)


# --- closed-loop moves -------------------------------------------------------------------------------------------
class ScriptRunner:
    """Plays a script, a generator of 7-D actions (``self._script``, made by ``reset()``); once it has run out, it holds
    the pose with the last gripper command. Subclasses say in ``_stale()`` when the script must be made anew."""

    _script: Iterator[np.ndarray] | None = None
    _gripper: float = 1.0
    reference: str = "target"  # what the primitives compute actions from (see the module's docstring)

    def reset(self) -> None:
        raise NotImplementedError

    def _stale(self) -> bool:
        return self._script is None

    def __call__(self, obs=None) -> np.ndarray:
        if self._stale():
            self.reset()
        try:
            with reference_frame(self.reference):
                action = next(self._script)
        except StopIteration:
            return still_action(self._gripper)
        self._gripper = float(action[6])
        return action


class Progress:
    """Whether an error is still shrinking: False until it has not dropped by ``min_gain`` below its best for
    ``patience`` checks in a row."""

    def __init__(self, patience: int, min_gain: float = MIN_GAIN):
        self.best, self.stalled, self.patience, self.min_gain = np.inf, 0, patience, min_gain

    def stalls(self, error: float) -> bool:
        if error < self.best - self.min_gain:
            self.best, self.stalled = error, 0
        else:
            self.stalled += 1
        return self.stalled >= self.patience


def target_settled(env, position, euler, last_tcp) -> bool:
    """The commanded target is at (position, euler) and the real TCP no longer moves (it is there, or as close as
    the IK, a load or an obstacle lets it get). Under the "tcp" reference the target goes wherever the TCP needs it
    (it integrates the error), so only the TCP's rest counts."""
    robot = env.robot
    if _from_tcp():
        return bool(np.linalg.norm(tcp_position(env) - last_tcp) < STILL)
    return bool(np.linalg.norm(np.asarray(position) - robot.target_pos) < SETTLED_POS
                and np.all(np.abs(wrap_angle(np.asarray(euler) - robot.target_orn)) < SETTLED_ORN)
                and np.linalg.norm(tcp_position(env) - last_tcp) < STILL)


def track(env, goal, euler=None, gripper: float = OPEN, *, tolerance: float = 0.004, orn_tolerance: float = 0.05,
          max_steps: int = 80, speed: float = 1.0, max_bias: float = 0.0, patience: int | None = None,
          synced: bool = False, clip_to_workspace: bool = False) -> Actions:
    """Servo the TCP to ``goal`` (a position, or a callable re-evaluated every step: a moving or perturbed goal)
    at orientation ``euler`` (default: the commanded one at the start). Ends when the *real* TCP is within
    ``tolerance`` of the goal and its orientation within ``orn_tolerance`` of ``euler``, or after ``max_steps``.

    - ``speed`` scales the translation (action units).
    - ``max_bias`` > 0: integral term. Each step the target has settled short of the goal, the commanded target is
      shifted by ``BIAS_GAIN`` of the remaining error (at most ``max_bias`` per axis), so that the real TCP gets
      there despite the IK's steady offset near the edge of the reach or a held block's sag.
    - ``patience``: end early once the TCP, with the target settled, has not got closer for ``patience`` settled
      steps (the goal is out of reach or blocked, or the integral term is used up); None: never.
    - ``synced``: translation and rotation advance together (``synced_action``).
    - ``clip_to_workspace``: clip the goal itself into the env's workspace box (the commanded target always is:
      the env clips it anyway), so that an outside goal is reached where the box lets it be.
    """
    target = goal if callable(goal) else (lambda fixed=np.asarray(goal, dtype=float): fixed)
    euler = commanded_pose(env)[1] if euler is None else np.asarray(euler, dtype=float)
    if _from_tcp():
        max_bias = 0.0  # the target integrates the error by itself
        # Under "target" the commanded target sits on the goal when the move ends, and the arm carries on to it;
        # under "tcp" nothing does, so the move ends closer.
        tolerance, orn_tolerance = tolerance / 2, orn_tolerance / 2
    bias = np.zeros(3)
    progress = Progress(patience) if patience else None
    last_tcp = tcp_position(env)
    for _ in range(max_steps):
        position = np.asarray(target(), dtype=float)
        if clip_to_workspace:
            position = np.clip(position, WORKSPACE_LOW, WORKSPACE_HIGH)
        tcp, orn = env.robot.tcp_pose()
        error = position - tcp
        distance = float(np.linalg.norm(error))
        if distance < tolerance and np.all(np.abs(wrap_angle(euler - orn)) < orn_tolerance):
            return
        command = np.clip(position + bias, WORKSPACE_LOW, WORKSPACE_HIGH)
        if target_settled(env, command, euler, last_tcp):
            if progress is not None and progress.stalls(distance):
                return
            if max_bias > 0:
                bias = np.clip(bias + BIAS_GAIN * error, -max_bias, max_bias)
                command = np.clip(position + bias, WORKSPACE_LOW, WORKSPACE_HIGH)
        last_tcp = tcp
        yield (synced_action if synced else servo_action)(env, command, euler, gripper, speed, gain=reference_gain())


def carry_block(env, color: str, block_goal, euler=None, gripper: float = CLOSE, **kwargs) -> Actions:
    """``track`` for the centre of the HELD block: each step the TCP goal is ``block_goal`` (a position or a callable)
    minus the block's current offset from the TCP, so that a block that slipped or turned in the fingers (or turns
    with the hand) still arrives; ``tolerance`` then applies to the block. ``kwargs``: ``track``'s."""
    goal = block_goal if callable(block_goal) else (lambda fixed=np.asarray(block_goal, dtype=float): fixed)

    def tcp_goal():
        return np.asarray(goal(), dtype=float) - (landmarks.block_pose(env, color)[0] - tcp_position(env))

    yield from track(env, tcp_goal, euler, gripper, **kwargs)


def hold(env, steps: int, gripper: float, until: Callable[[], bool] | None = None) -> Actions:
    """Keep the target pose where it is (zero motion) for ``steps`` steps, or until ``until()``: e.g. while the
    fingers close."""
    for _ in range(steps):
        if until is not None and until():
            return
        yield still_action(gripper)


def hold_pose(env, steps: int, gripper: float, position=None, euler=None) -> Actions:
    """Hold a fixed pose (by default the commanded one at the start) while the fingers move: unlike ``hold``, it
    pulls the target back when injected noise pushes it away, instead of keeping the perturbed target."""
    start, start_euler = commanded_pose(env)
    position = start if position is None else np.asarray(position, float)
    euler = start_euler if euler is None else np.asarray(euler, float)
    for _ in range(steps):
        yield servo_action(env, position, euler, gripper, gain=reference_gain())


def close_gripper(env, steps: int = 12) -> Actions:
    yield from hold(env, steps, CLOSE)


def open_gripper(env, steps: int = 10) -> Actions:
    yield from hold(env, steps, OPEN)


def rise_clear(env, height: float = SAFE_HEIGHT) -> Actions:
    """Let go and get clear, for a skill that starts with an empty hand: open the fingers if they are closed (and let
    a block they held come to rest: unstack_block ends with the block still in the hand, 4 cm up), back
    out of the sliding cabinet toward the robot if the hand is in it, and rise straight up to ``height`` if the TCP
    is below it (a subtask may have ended with the hand on the drawer's knob below the table top, or low beside a
    block it just stacked or placed, where a skill that starts by closing would grab it again); then
    ``unwind_wrist``."""
    held = landmarks.held_block(env)
    if env.robot.gripper_action < 0 or gripper_width(env) < OPEN_WIDTH:  # closed, or open but not yet let go
        yield from hold(env, 10, OPEN, until=lambda: gripper_width(env) > OPEN_WIDTH)
    if held is not None:  # let a dropped block come to rest before the skill plans around it
        yield from hold(env, 15, OPEN, until=lambda: np.linalg.norm(landmarks.block_velocity(env, held)) < 0.01)
    tcp = tcp_position(env)
    if tcp[1] > CABINET_Y[0] - 0.02 and tcp[2] < CABINET_TOP + 0.05:
        out = np.array([tcp[0], CABINET_Y[0] - 0.06, tcp[2]])
        yield from track(env, out, None, OPEN, tolerance=0.02, max_steps=40, patience=3)
    tcp = tcp_position(env)
    if tcp[2] < height:
        # It ends within 1 cm of ``up``: at ``height`` at least. Under "target" the arm then carries on to it (the
        # target is there); under "tcp" it stays, and a hand beside a stack of two would still catch the top block
        # when a skill closes the fingers, so it aims 1 cm higher.
        up = np.array([tcp[0], tcp[1], height + (0.02 if _from_tcp() else 0.01)])
        yield from track(env, up, None, OPEN, tolerance=0.01, max_steps=40, max_bias=0.02, patience=3)
    yield from unwind_wrist(env, OPEN)


def unwind_wrist(env, gripper: float) -> Actions:
    """If wrist joint 7 is wound so far from CALVIN's home that the hand cannot turn to ``HOME_YAW`` the short way
    round (``servo_action``'s way) without leaving its range, turn it in place halfway back the long way round.

    The articulated and cabinet skills turn the hand to about the home yaw; blocks and pick_place choose their yaws
    with ``safe_yaw``, but a push can end at a yaw that leaves joint 7 near a limit. Turning the short way from there
    the IK runs into the limit and the arm flails.
    """
    if abs(predicted_j7(env, HOME_YAW, tcp_position(env)[:2])) <= J7_LIMIT:
        return
    position, euler = commanded_pose(env)
    short = float(wrap_angle(HOME_YAW - euler[2]))
    euler[2] = wrap_angle(euler[2] + (short - np.sign(short) * 2 * np.pi) / 2)
    yield from track(env, position, euler, gripper, tolerance=0.02, orn_tolerance=0.1,
                     max_steps=45, patience=3)


# --- orientations ------------------------------------------------------------------------------------------------
def down_euler(yaw: float) -> np.ndarray:
    return np.array([DOWN_ROLL, DOWN_PITCH, yaw])


def _azimuth(xy) -> float:
    return float(np.arctan2(xy[1] - BASE_POSITION[1], xy[0] - BASE_POSITION[0]))


def predicted_j7(env, yaw: float, xy) -> float:
    """Joint 7 once the TCP points down at ``yaw`` over ``xy``, turned from the current pose the short way round
    (as ``servo_action`` turns it).

    With the hand pointing down, joint 7 turns against the TCP yaw and with the arm's azimuth about its base
    (measured over the table: j7 ~ azimuth - 0.15 - (yaw - 1.5), within 0.1 rad).
    """
    robot = env.robot
    j7 = env.p.getJointState(robot.uid, robot.arm_joints[6])[0]
    tcp, euler = robot.tcp_pose()
    return j7 - float(wrap_angle(yaw - euler[2])) + _azimuth(xy) - _azimuth(tcp)


def near_home(yaw: float) -> float:
    """Of the TCP yaws ``yaw`` and ``yaw + pi`` (the same top-down grasp), the one nearer CALVIN's home yaw, so
    that wrist joint 7 stays in range."""
    options = wrap_angle(np.array([yaw, yaw + np.pi]))
    return float(options[np.argmin(np.abs(wrap_angle(options - HOME_YAW)))])


def grasp_yaw(block_yaw: float) -> float:
    """TCP yaw whose finger axis lies across the block's short (y) side, the one of the two nearest home.

    With the TCP pointing down at yaw psi the fingers close along world (sin psi, -cos psi); a block of yaw theta
    has its y side along (-sin theta, cos theta): they are parallel for psi = theta (mod pi).
    """
    return near_home(block_yaw)


def turn_cost(env, yaw: float) -> float:
    """How far the commanded TCP yaw has to turn to ``yaw`` (the short way round)."""
    return abs(float(wrap_angle(yaw - commanded_pose(env)[1][2])))


def safe_yaw(env, options, xy) -> float:
    """Of equivalent TCP yaws (e.g. ``yaw`` and ``yaw + pi`` for a top-down grasp over ``xy``), the one reached with
    the least wrist travel that keeps joint 7 in range."""
    return float(min(options, key=lambda yaw: turn_cost(env, yaw)
                     + (10.0 if abs(predicted_j7(env, yaw, xy)) > J7_LIMIT else 0.0)))
