"""The 34 CALVIN oracles, in the real PyBullet simulation of the replica.

Each task gets two physical state changes built by setting joint states and object poses directly (no scripted
motion): one that meets its condition ("fires") and one just short of it ("short"), e.g. a door moved by
threshold +- 1 mm, a block turned by 61 vs 59 degrees, lifted 6 vs 4 cm, a button pressed to 0.011 vs 0.009.
The infos the oracles compare are the env's own ``get_info()``, so the contacts are PyBullet's: every builder
asserts the contact sets it relies on (a block resting on the table top touches exactly ``(table, base_link)``, a
held block touches only the robot, ...) before the oracle is asked.

Beyond the single task, a "fires" change must fire that task and no other of the 34, and a "short" change must
fire none of them.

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
from scipy.spatial.transform import Rotation

from envs.calvin import CalvinReplicaEnv
from envs.robot import JOINT_LOWER, JOINT_UPPER
from envs.scene import PLANK_TOP, TABLE_TOP
from envs.scene_configs import BLOCK_SIZES
from envs.tasks import CALVIN_TASKS, completed_tasks, is_task_success

from envs.chains import EVAL_ROBOT_OBS

HOME = np.asarray(EVAL_ROBOT_OBS, dtype=np.float64)
BLOCKS = ("block_red", "block_blue", "block_pink")
COLOURS = {"red": "block_red", "blue": "block_blue", "pink": "block_pink"}
EPS = 1e-5  # how far a resting block is put into its support
GRIP_SQUEEZE = 2e-4  # how far each finger is put into a held block
SETTLE_STEPS = 40  # 1/6 s of physics at 240 Hz
HALF = 0.02  # every block is 4 cm high and 4 cm across its narrow side
DOWN_YAW = math.pi / 2  # block yaw (and the gripper's) in the table states: the long side along world y
SLOT_Y = 0.0924  # compartment y of CALVIN's slider slots
SLIDER_TILT = math.radians(60)  # grasps inside the cabinet come in 30 deg below horizontal (see module doc)
DRAWER_Y = -0.29  # y of a block lying in the open drawer, in front of the table top's edge (y = -0.18)
SUBSET_SCENES = ("A", "B", "C")
SUBSET_TASKS = ("open_drawer", "lift_red_block_table", "turn_on_led", "stack_block")


# ----------------------------------------------------------------------------------------------------------------
# envs (one per scene and test module) and state helpers
# ----------------------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def make_env():
    envs = {}

    def get(scene: str) -> CalvinReplicaEnv:
        if scene not in envs:
            envs[scene] = CalvinReplicaEnv(scene=scene, obs_mode="state")  # no reset(): set_state is enough
        return envs[scene]

    yield get
    for env in envs.values():
        env.close()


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


def on_table(env, xy, yaw=DOWN_YAW) -> np.ndarray:
    return np.array([xy[0], xy[1], TABLE_TOP + HALF - EPS, 0.0, 0.0, yaw])


def in_slot(env, side: str, yaw=DOWN_YAW) -> np.ndarray:
    return np.array([env.cfg.compartment_center(side), SLOT_Y, PLANK_TOP + HALF - EPS, 0.0, 0.0, yaw])


def in_drawer(env, yaw=DOWN_YAW) -> np.ndarray:
    """Just above the open drawer's floor; settle() lets it drop onto it."""
    return np.array([env.cfg.drawer_x, DRAWER_Y, 0.318, 0.0, 0.0, yaw])


def scene_obs(env, poses: dict, slide=0.0, drawer=0.0, button=0.0, switch=0.0, bulb=0, led=0) -> np.ndarray:
    """CALVIN scene_obs; blocks not in ``poses`` are parked in free cabinet compartments or at the table's end."""
    _, hi = env.cfg.spawn_x["table"]
    parking = [in_slot(env, "slider_left"), in_slot(env, "slider_right"), on_table(env, (hi, -0.15))]
    taken = [np.asarray(p) for p in poses.values()]
    free = [p for p in parking if all(np.linalg.norm(p[:2] - t[:2]) > 0.12 for t in taken)]
    obs = np.zeros(24)
    obs[:6] = slide, drawer, button, switch, bulb, led
    for k, name in enumerate(BLOCKS):
        obs[6 + 6 * k: 12 + 6 * k] = poses[name] if name in poses else free.pop(0)
    return obs


def settle(env, steps: int = SETTLE_STEPS) -> None:
    for _ in range(steps):
        env.p.stepSimulation()
    env.p.performCollisionDetection()


def put(env, scene: np.ndarray, robot_obs: np.ndarray | None = HOME, steps: int = SETTLE_STEPS) -> dict:
    """Set the whole state (robot at home), let it settle, return get_info()."""
    env.set_state(robot_obs, scene)
    if steps:
        settle(env, steps)
    return env.get_info()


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

def _door(joint: str, start_q: float, threshold: float):
    def build(env, fires):
        slide = start_q if joint == "base__slide" else 0.0
        drawer = start_q if joint == "base__drawer" else 0.0
        start = put(env, scene_obs(env, {}, slide=slide, drawer=drawer))
        delta = threshold + math.copysign(1.0, threshold) * (0.001 if fires else -0.001)  # 1 mm past / short
        env.p.resetJointState(env.table.uid, env.table.joints[joint], start_q + delta)
        env.p.performCollisionDetection()
        end = env.get_info()
        got = end["scene_info"]["doors"][joint]["current_state"] - start["scene_info"]["doors"][joint]["current_state"]
        assert got == pytest.approx(delta, abs=1e-9)
        return start, end
    return build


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


def _press_button(env, start_led: int, fires: bool):
    start = put(env, scene_obs(env, {}, led=start_led), steps=0)
    assert start["scene_info"]["lights"]["led"]["logical_state"] == start_led
    env.p.resetJointState(env.table.uid, env.table.joints["base__button"], 0.011 if fires else 0.009)
    env.table.update_lights()
    env.p.performCollisionDetection()
    return start, env.get_info()


def _move_switch(env, start_on: int, fires: bool):
    start_q = 0.088 if start_on else 0.0
    start = put(env, scene_obs(env, {}, switch=start_q, bulb=start_on), steps=0)
    env.table.update_lights()
    assert env.get_info()["scene_info"]["lights"]["lightbulb"]["logical_state"] == start_on
    # on: 0 -> 0.046 (fires) / 0.040 (short); off: 0.088 -> 0.040 (fires) / 0.046 (short)
    end_q = {(0, True): 0.046, (0, False): 0.040, (1, True): 0.040, (1, False): 0.046}[start_on, fires]
    env.p.resetJointState(env.table.uid, env.table.joints["base__switch"], end_q)
    env.table.update_lights()
    env.p.performCollisionDetection()
    return start, env.get_info()


def _build_cases() -> dict:
    cases = {}
    for colour, name in COLOURS.items():
        cases[f"rotate_{colour}_block_right"] = _rotate(name, -1)
        cases[f"rotate_{colour}_block_left"] = _rotate(name, +1)
        cases[f"push_{colour}_block_right"] = _push(name, +1)
        cases[f"push_{colour}_block_left"] = _push(name, -1)
        for surface in ("table", "slider", "drawer"):
            cases[f"lift_{colour}_block_{surface}"] = _lift(name, surface)
    cases["move_slider_left"] = lambda env, fires: _door("base__slide", 0.0, 0.15)(env, fires)
    cases["move_slider_right"] = lambda env, fires: _door("base__slide", env.cfg.slide_max, -0.15)(env, fires)
    cases["open_drawer"] = _door("base__drawer", 0.0, 0.12)
    cases["close_drawer"] = _door("base__drawer", 0.22, -0.12)
    cases["place_in_slider"] = _place("slider")
    cases["place_in_drawer"] = _place("drawer")
    cases["stack_block"] = _stack
    cases["unstack_block"] = _unstack
    cases["turn_on_lightbulb"] = lambda env, fires: _move_switch(env, 0, fires)
    cases["turn_off_lightbulb"] = lambda env, fires: _move_switch(env, 1, fires)
    cases["turn_on_led"] = lambda env, fires: _press_button(env, 0, fires)
    cases["turn_off_led"] = lambda env, fires: _press_button(env, 1, fires)
    cases["push_into_drawer"] = _push_into_drawer
    return cases


CASES = _build_cases()


def check(task: str, start: dict, end: dict, fires: bool) -> None:
    done = completed_tasks(start, end)
    if fires:
        assert is_task_success(task, start, end)
        assert done == {task}, f"{task}: expected only it to fire, got {sorted(done)}"
    else:
        assert not is_task_success(task, start, end)
        assert done == set(), f"{task} (just short): expected nothing to fire, got {sorted(done)}"


# ----------------------------------------------------------------------------------------------------------------
# tests
# ----------------------------------------------------------------------------------------------------------------

def test_cases_cover_all_34_tasks():
    assert len(CALVIN_TASKS) == 34
    assert set(CASES) == set(CALVIN_TASKS)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task", CALVIN_TASKS)
def test_oracle_in_sim_scene_d(make_env, task, fires):
    env = make_env("D")
    start, end = CASES[task](env, fires)
    check(task, start, end, fires)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task", SUBSET_TASKS)
@pytest.mark.parametrize("scene", SUBSET_SCENES)
def test_oracle_in_sim_other_scenes(make_env, scene, task, fires):
    env = make_env(scene)
    start, end = CASES[task](env, fires)
    check(task, start, end, fires)


@pytest.mark.parametrize("fires", [True, False], ids=["fires", "short"])
@pytest.mark.parametrize("task,light,before,after", [
    ("turn_on_lightbulb", 4, 0, 1), ("turn_off_lightbulb", 4, 1, 0),
    ("turn_on_led", 5, 0, 1), ("turn_off_led", 5, 1, 0),
])
def test_light_oracles_via_set_state(make_env, task, light, before, after, fires):
    """The lights' logical state written through scene_obs[4] / [5] (switch and button left where they are)."""
    env = make_env("D")
    scene = scene_obs(env, {})
    scene[light] = before
    start = put(env, scene, steps=0)
    scene[light] = after if fires else before
    env.set_state(None, scene)
    end = env.get_info()
    check(task, start, end, fires)


def test_led_toggles_on_each_rising_edge_of_the_button(make_env):
    env = make_env("D")
    button = env.table.joints["base__button"]
    infos = [put(env, scene_obs(env, {}), steps=0)]

    def led_after(q):
        env.p.resetJointState(env.table.uid, button, q)
        env.table.update_lights()
        infos.append(env.get_info())
        return infos[-1]["scene_info"]["lights"]["led"]["logical_state"]

    assert led_after(0.011) == 1  # press: on
    assert led_after(0.02) == 1  # still pressed: no second toggle
    assert led_after(0.009) == 1  # released below the midpoint: no change
    assert led_after(0.011) == 0  # pressed again: off
    assert is_task_success("turn_on_led", infos[0], infos[1])
    assert is_task_success("turn_on_led", infos[0], infos[3]) and not is_task_success("turn_on_led", infos[0], infos[4])
    assert is_task_success("turn_off_led", infos[1], infos[4])


def test_set_state_with_pressed_button_does_not_toggle(make_env):
    """A state restored with the button already pressed is synced, not counted as a new press (CALVIN HEAD)."""
    env = make_env("D")
    start = put(env, scene_obs(env, {}, button=0.015), steps=0)
    env.table.update_lights()
    assert env.get_info()["scene_info"]["lights"]["led"]["logical_state"] == 0
    assert not is_task_success("turn_on_led", start, env.get_info())


def test_physics_keeps_a_settled_stack_and_a_block_in_the_drawer(make_env):
    """Half a second more of physics leaves the resting states the tests rely on unchanged."""
    env = make_env("D")
    for builder in (_stack, _push_into_drawer):
        start, end = builder(env, True)
        before = {n: pos(end, n) for n in BLOCKS}
        settle(env, 120)
        after = env.get_info()
        for n in BLOCKS:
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
