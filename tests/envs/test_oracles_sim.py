"""The 34 CALVIN oracles, in the real PyBullet simulation of the replica.

Each task gets two physical state changes built by setting joint states and object poses directly (no scripted
motion): one that meets its condition ("fires") and one just short of it ("short"), e.g. a door moved by
threshold +- 1 mm, a block turned by 61 vs 59 degrees, lifted 6 vs 4 cm, a button pressed to 0.011 vs 0.009.
The infos the oracles compare are the env's own ``get_info()``, so the contacts are PyBullet's: every builder
asserts the contact sets it relies on (a block resting on the table top touches exactly ``(table, base_link)``, a
held block touches only the robot, ...) before the oracle is asked.

Beyond the single task, a "fires" change must fire that task and no other of the 34, and a "short" change must
fire none of them. This module holds the tasks that move a block (rotate, push, lift, place, stack, unstack,
push_into_drawer); the doors and lights are tests/envs/test_oracles_sim_doors_lights.py. The scene states both set
(``put``, ``oracle_scene_obs``, ...) and their shared check are in tests/conftest.py.

Notes on the replica's geometry that shape the states below:
- a block resting on a surface must penetrate it slightly (PyBullet reports contacts at distance <= 0 only), so
  resting blocks are put 1e-5 m into their support and left to settle for a few physics steps;
- a held block is put flat at the TCP that IK reached (TCP pointing down, closing across the block's 4 cm side),
  both fingers 0.2 mm into it; nothing is stepped while a block is held in the air (it would fall);
- blocks inside the sliding cabinet cannot be grasped from above: with the TCP pointing down, the fingers and
  hand pass through the cabinet roof (``CABINET_TOP`` = 0.56 in envs/scene.py; the compartment is 11.9 cm high).
  The slider states therefore grasp with the approach tilted 30 deg below horizontal, into the compartment,
  which IK reaches without the robot touching the table (asserted).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import (
    BLOCK_NAMES,
    DOOR_LIGHT_PREFIXES,
    DOWN_YAW,
    EPS,
    HALF,
    check_oracles,
    in_slot,
    on_table,
    put,
    settle,
)
from conftest import oracle_scene_obs as scene_obs  # conftest's own scene_obs is the experts' one
from scipy.spatial.transform import Rotation

from envs.robot import JOINT_LOWER, JOINT_UPPER
from envs.scene import TABLE_TOP
from envs.scene_configs import BLOCK_SIZES
from envs.tasks import CALVIN_TASKS, completed_tasks, is_task_success

BLOCK_TASKS = tuple(t for t in CALVIN_TASKS if not t.startswith(DOOR_LIGHT_PREFIXES))
COLOURS = {"red": "block_red", "blue": "block_blue", "pink": "block_pink"}
GRIP_SQUEEZE = 2e-4  # how far each finger is put into a held block
SLIDER_TILT = math.radians(60)  # grasps inside the cabinet come in 30 deg below horizontal (see module doc)
DRAWER_Y = -0.29  # y of a block lying in the open drawer, in front of the table top's edge (y = -0.18)
SUBSET_SCENES = ("A", "B", "C")
SUBSET_TASKS = ("lift_red_block_table", "stack_block")


# ----------------------------------------------------------------------------------------------------------------
# state helpers (the envs: conftest's ``make_env``, one per scene and test module)
# ----------------------------------------------------------------------------------------------------------------

def table_uid(env) -> int:
    return env.table.uid


def link(env, name: str) -> int:
    return env.table.links[name]


def on_top(env):
    return (table_uid(env), link(env, "base_link"))


def on_plank(env):
    return (table_uid(env), link(env, "plank_link"))


def on_drawer(env):
    return (table_uid(env), link(env, "drawer_link"))


def table_spot(env, dx: float = 0.0, y: float = -0.09) -> tuple:
    """A spot on the table top, in the middle of the scene's spawn range (clear of button and cabinet)."""
    lo, hi = env.cfg.spawn_x["table"]
    return ((lo + hi) / 2 + dx, y)


def in_drawer(env, yaw=DOWN_YAW) -> np.ndarray:
    """Just above the open drawer's floor; settle() lets it drop onto it."""
    return np.array([env.cfg.drawer_x, DRAWER_Y, 0.318, 0.0, 0.0, yaw])


def block_pose(env, name: str) -> tuple[np.ndarray, float]:
    pos, orn = env.p.getBasePositionAndOrientation(env.table.blocks[name])
    return np.array(pos), env.p.getEulerFromQuaternion(orn)[2]


def gripper_quat(yaw: float, tilt: float = 0.0) -> np.ndarray:
    """TCP orientation: fingers closing along (sin yaw, -cos yaw, 0), the world y of a block with that yaw.

    ``tilt`` = 0 points the TCP straight down (CALVIN's home orientation); a tilt turns the approach from down
    toward the horizontal direction (cos yaw, sin yaw, 0), about the closing axis.
    """
    close = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    approach = math.cos(tilt) * np.array([0.0, 0.0, -1.0]) + math.sin(tilt) * np.array(
        [math.cos(yaw), math.sin(yaw), 0.0])
    return Rotation.from_matrix(np.column_stack([np.cross(close, approach), close, approach])).as_quat()


def tcp_to(env, pos, quat) -> np.ndarray:
    """Arm joints by IK so that the TCP is at ``pos`` with orientation ``quat``; returns the reached position."""
    p, robot = env.p, env.robot
    pos = np.asarray(pos, float)
    for _ in range(50):
        solution = p.calculateInverseKinematics(robot.uid, robot.tcp_link, pos, quat, maxNumIterations=200,
                                                residualThreshold=1e-10)
        for j, q in zip(robot.arm_joints, solution[:7]):
            p.resetJointState(robot.uid, j, q)
        state = p.getLinkState(robot.uid, robot.tcp_link, computeForwardKinematics=True)
        if np.linalg.norm(np.array(state[4]) - pos) < 1e-7:
            break
    tcp_pos = np.array(state[4])
    assert np.linalg.norm(tcp_pos - pos) < 1e-5, f"IK did not reach {pos}: {tcp_pos}"
    turn = (Rotation.from_quat(state[5]) * Rotation.from_quat(quat).inv()).magnitude()
    assert turn < 1e-4, f"IK did not reach the orientation (off by {turn} rad)"
    arm = np.array([s[0] for s in p.getJointStates(robot.uid, robot.arm_joints)])
    assert np.all(arm >= JOINT_LOWER) and np.all(arm <= JOINT_UPPER), f"IK left the joint limits: {arm}"
    return tcp_pos


def grip(env, name: str, pos=None, yaw: float | None = None, dz: float = 0.0, opened: bool = False,
         tilt: float = 0.0) -> dict:
    """Gripper around block ``name`` at ``pos`` (default: where the block is now, raised by ``dz``).

    The block is kept flat with its yaw (default: its current yaw), the fingers close across its 4 cm side.
    Closed (default): both fingers squeeze it by GRIP_SQUEEZE and the block is moved to the TCP, so it is held
    there (in the air when raised). ``opened``: fingers fully open, block left where it is. Nothing is stepped.
    Returns get_info().
    """
    p, robot = env.p, env.robot
    cur_pos, cur_yaw = block_pose(env, name)
    pos = (cur_pos if pos is None else np.asarray(pos, float)) + (0.0, 0.0, dz)
    yaw = cur_yaw if yaw is None else yaw
    tcp_pos = tcp_to(env, pos, gripper_quat(yaw, tilt))
    width = BLOCK_SIZES[env.cfg.block_sizes[name.split("_")[1]]][1]
    for j in robot.finger_joints:
        p.resetJointState(robot.uid, j, 0.04 if opened else width / 2 - GRIP_SQUEEZE)
    if not opened:
        uid = env.table.blocks[name]
        p.resetBasePositionAndOrientation(uid, tcp_pos, p.getQuaternionFromEuler((0.0, 0.0, yaw)))
        p.resetBaseVelocity(uid, (0, 0, 0), (0, 0, 0))
    p.performCollisionDetection()
    return env.get_info()


def contacts(info: dict, name: str) -> set:
    return set(info["scene_info"]["movable_objects"][name]["contacts"])


def uids(info: dict, name: str) -> set:
    return {c[0] for c in contacts(info, name)}


def robot_uid(info: dict) -> int:
    return info["robot_info"]["uid"]


def robot_touches(info: dict) -> set:
    return {c[0] for c in info["robot_info"]["contacts"]}


def pos(info: dict, name: str) -> np.ndarray:
    return np.asarray(info["scene_info"]["movable_objects"][name]["current_pos"])


def assert_held(info: dict, name: str) -> None:
    """The block touches the robot (both fingers) and nothing else."""
    c = contacts(info, name)
    assert {u for u, _ in c} == {robot_uid(info)}, f"{name} should be held in the air, contacts {c}"
    assert len(c) == 2, f"both fingers should touch {name}: {c}"


def assert_rests_on(env, info: dict, name: str, *supports) -> None:
    c = contacts(info, name)
    assert c == set(supports), f"{name} should rest on exactly {set(supports)}, contacts {c}"


# ----------------------------------------------------------------------------------------------------------------
# the state changes, one builder per task: builder(env, fires) -> (start_info, end_info)
# ----------------------------------------------------------------------------------------------------------------

def _rotate(name: str, sign: int):
    def build(env, fires):
        xy = table_spot(env)
        start = put(env, scene_obs(env, {name: on_table(env, xy)}))
        assert_rests_on(env, start, name, on_top(env))
        turn = math.radians(61 if fires else 59) * sign
        end = put(env, scene_obs(env, {name: on_table(env, xy, DOWN_YAW + turn)}))
        assert_rests_on(env, end, name, on_top(env))
        return start, end
    return build


def _push(name: str, sign: int):
    def build(env, fires):
        xy = table_spot(env)
        start = put(env, scene_obs(env, {name: on_table(env, xy)}))
        dx = sign * (0.11 if fires else 0.09)
        end = put(env, scene_obs(env, {name: on_table(env, (xy[0] + dx, xy[1]))}))
        for info in (start, end):
            assert_rests_on(env, info, name, on_top(env))
        assert pos(end, name)[0] - pos(start, name)[0] == pytest.approx(dx, abs=1e-3)
        return start, end
    return build


def _lift(name: str, surface: str):
    def build(env, fires):
        if surface == "table":
            scene, support, dz = scene_obs(env, {name: on_table(env, table_spot(env))}), on_top(env), (0.06, 0.04)
        elif surface == "slider":  # right compartment, open when the door is left (q = max)
            scene = scene_obs(env, {name: in_slot(env, "slider_right")}, slide=env.cfg.slide_max)
            support, dz = on_plank(env), (0.035, 0.025)
        else:
            scene, support, dz = scene_obs(env, {name: in_drawer(env)}, drawer=0.22), on_drawer(env), (0.06, 0.04)
        start = put(env, scene)
        assert_rests_on(env, start, name, support)
        assert robot_touches(start) == set()
        end = grip(env, name, dz=dz[0] if fires else dz[1], tilt=SLIDER_TILT if surface == "slider" else 0.0)
        assert_held(end, name)
        assert robot_touches(end) == {env.table.blocks[name]}, end["robot_info"]["contacts"]
        assert pos(end, name)[2] - pos(start, name)[2] == pytest.approx(dz[0] if fires else dz[1], abs=1e-4)
        return start, end
    return build


def _place(dest: str):
    def build(env, fires):
        name = "block_red"
        if dest == "slider":
            target, support = in_slot(env, "slider_right"), on_plank(env)
            kw = dict(slide=env.cfg.slide_max)
            hold = (*table_spot(env), 0.52)  # over the table, in front of the cabinet
        else:
            target, support = in_drawer(env), on_drawer(env)
            kw = dict(drawer=0.22)
            hold = (env.cfg.drawer_x, DRAWER_Y, 0.42)  # over the open drawer
        put(env, scene_obs(env, {name: np.array([*hold, 0, 0, DOWN_YAW])}, **kw), steps=0)
        start = grip(env, name, pos=hold, yaw=DOWN_YAW)
        assert_held(start, name)
        assert robot_touches(start) == {env.table.blocks[name]}, start["robot_info"]["contacts"]
        # the end: the block has settled on the destination; the gripper is around it, opened or still closed
        put(env, scene_obs(env, {name: target}, **kw))
        end = grip(env, name, opened=fires, tilt=SLIDER_TILT if dest == "slider" else 0.0)
        assert support in contacts(end, name)
        assert robot_touches(end) == (set() if fires else {env.table.blocks[name]}), end["robot_info"]["contacts"]
        return start, end
    return build


def _stack(env, fires):
    top, bottom = "block_red", "block_blue"
    xy = table_spot(env)
    bottom_pose = on_table(env, xy)
    held = (xy[0], xy[1], TABLE_TOP + 0.04 + HALF + 0.01)  # 1 cm above the bottom block
    put(env, scene_obs(env, {bottom: bottom_pose, top: np.array([*held, 0, 0, DOWN_YAW])}), steps=0)
    start = grip(env, top, pos=held, yaw=DOWN_YAW)
    assert_held(start, top)
    if fires:  # released onto the bottom block, settled
        top_pose = np.array([xy[0], xy[1], TABLE_TOP + 0.04 + HALF - EPS, 0, 0, DOWN_YAW])
    else:  # released next to it, on the table
        top_pose = on_table(env, (xy[0] + 0.08, xy[1]))
    end = put(env, scene_obs(env, {bottom: bottom_pose, top: top_pose}))
    assert_rests_on(env, end, bottom, on_top(env), *([(env.table.blocks[top], -1)] if fires else []))
    if fires:
        assert_rests_on(env, end, top, (env.table.blocks[bottom], -1))
        vel = end["scene_info"]["movable_objects"][top]
        assert np.abs(vel["current_lin_vel"]).max() < 1 and np.abs(vel["current_ang_vel"]).max() < 1
    else:
        assert_rests_on(env, end, top, on_top(env))
    return start, end


def _unstack(env, fires):
    top, bottom = "block_red", "block_blue"
    xy = table_spot(env)
    top_pose = np.array([xy[0], xy[1], TABLE_TOP + 0.04 + HALF - EPS, 0, 0, DOWN_YAW])
    start = put(env, scene_obs(env, {bottom: on_table(env, xy), top: top_pose}))
    assert_rests_on(env, start, top, (env.table.blocks[bottom], -1))
    # the gripper closes on the top block and lifts it 5 mm off (fires) or not at all (short)
    end = grip(env, top, dz=0.005 if fires else 0.0)
    if fires:
        assert_held(end, top)
    else:
        assert uids(end, top) == {env.table.blocks[bottom], robot_uid(end)}, contacts(end, top)
    return start, end


def _push_into_drawer(env, fires):
    name = "block_red"
    edge = (env.cfg.drawer_x, -0.18 + 0.04)  # on the table top, 1.2 cm from its front edge
    start = put(env, scene_obs(env, {name: on_table(env, edge)}, drawer=0.22))
    assert_rests_on(env, start, name, on_top(env))
    if fires:  # fell off the edge into the open drawer
        end = put(env, scene_obs(env, {name: in_drawer(env)}, drawer=0.22))
        assert_rests_on(env, end, name, on_drawer(env))
    else:  # pushed 1 cm further, still on the table
        end = put(env, scene_obs(env, {name: on_table(env, (edge[0], edge[1] - 0.01))}, drawer=0.22))
        assert_rests_on(env, end, name, on_top(env))
    return start, end


def _build_cases() -> dict:
    cases = {}
    for colour, name in COLOURS.items():
        cases[f"rotate_{colour}_block_right"] = _rotate(name, -1)
        cases[f"rotate_{colour}_block_left"] = _rotate(name, +1)
        cases[f"push_{colour}_block_right"] = _push(name, +1)
        cases[f"push_{colour}_block_left"] = _push(name, -1)
        for surface in ("table", "slider", "drawer"):
            cases[f"lift_{colour}_block_{surface}"] = _lift(name, surface)
    cases["place_in_slider"] = _place("slider")
    cases["place_in_drawer"] = _place("drawer")
    cases["stack_block"] = _stack
    cases["unstack_block"] = _unstack
    cases["push_into_drawer"] = _push_into_drawer
    return cases


CASES = _build_cases()


# ----------------------------------------------------------------------------------------------------------------
# tests
# ----------------------------------------------------------------------------------------------------------------

def test_cases_cover_the_block_tasks():
    assert len(CALVIN_TASKS) == 34 and len(BLOCK_TASKS) == 26
    assert set(CASES) == set(BLOCK_TASKS)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task", BLOCK_TASKS)
def test_oracle_in_sim_scene_d(make_env, task, fires):
    env = make_env("D")
    start, end = CASES[task](env, fires)
    check_oracles(task, start, end, fires)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task", SUBSET_TASKS)
@pytest.mark.parametrize("scene", SUBSET_SCENES)
def test_oracle_in_sim_other_scenes(make_env, scene, task, fires):
    env = make_env(scene)
    start, end = CASES[task](env, fires)
    check_oracles(task, start, end, fires)


def test_physics_keeps_a_settled_stack_and_a_block_in_the_drawer(make_env):
    """Half a second more of physics leaves the resting states the tests rely on unchanged."""
    env = make_env("D")
    for builder in (_stack, _push_into_drawer):
        start, end = builder(env, True)
        before = {n: pos(end, n) for n in BLOCK_NAMES}
        settle(env, 120)
        after = env.get_info()
        for n in BLOCK_NAMES:
            assert np.linalg.norm(pos(after, n) - before[n]) < 1e-3, n
        assert completed_tasks(start, after) == completed_tasks(start, end)


def test_stack_block_needs_the_gripper_released(make_env):
    """A block set down on another but still in the closed gripper is not stacked; opening the fingers stacks it."""
    env = make_env("D")
    start, _ = _stack(env, True)  # the held start; the end is rebuilt below
    xy = table_spot(env)
    top_pose = np.array([xy[0], xy[1], TABLE_TOP + 0.04 + HALF - EPS, 0, 0, DOWN_YAW])
    put(env, scene_obs(env, {"block_blue": on_table(env, xy), "block_red": top_pose}))
    still_held = grip(env, "block_red")
    assert uids(still_held, "block_red") == {env.table.blocks["block_blue"], robot_uid(still_held)}
    assert not is_task_success("stack_block", start, still_held)
    released = grip(env, "block_red", opened=True)
    assert uids(released, "block_red") == {env.table.blocks["block_blue"]}
    assert is_task_success("stack_block", start, released)
