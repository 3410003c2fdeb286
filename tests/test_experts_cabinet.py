"""The sliding-cabinet skills (envs/experts/cabinet.py) solve their tasks in every scene.

Per scene: an evaluation chain that starts with lift_X_slider and continues with place_in_slider (the block goes
back in), and a place_in_slider of a block grasped from above on the table into a compartment that already holds
a block. Scene D adds a lift of a block turned the most CALVIN's start states turn one (pi/2 + pi/8).
"""

from __future__ import annotations

import numpy as np
import pytest

import envs
from envs.calvin import CalvinReplicaEnv
from envs.chains import EVAL_ROBOT_OBS
from envs.experts import ScriptedExpert
from envs.experts import cabinet, landmarks
from envs.experts.motion import CLOSE, OPEN, close_gripper, down_euler, grasp_yaw, move_to
from envs.scene import PLANK_TOP

COLORS = ("red", "blue", "pink")
SLOT_Y, EPS = 0.0924, 1e-5


@pytest.fixture(scope="module")
def make_env():
    made = {}

    def get(scene: str):
        if scene not in made:
            made[scene] = CalvinReplicaEnv(scene=scene, obs_mode="state")
        return made[scene]

    yield get
    for env in made.values():
        env.close()


def run(env, expert, max_steps: int = 360) -> tuple[bool, int]:
    expert.reset()
    for t in range(max_steps):
        _, _, terminated, truncated, _ = env.step(expert(None))
        if terminated or truncated:
            return terminated, t + 1
    return False, max_steps


def block_contacts(env, color: str) -> set:
    return {(c[2], c[4]) for c in env.p.getContactPoints(bodyA=env.table.blocks[f"block_{color}"])}


def robot_touches(env) -> set:
    return {c[2] for c in env.p.getContactPoints(bodyA=env.robot.uid)}


def start_chain(env, k: int) -> None:
    """Evaluation chain k's start; a block that the env put exactly onto the cabinet floor (no contact, so no
    lift from it could ever fire) is put 1e-5 m into it, as CALVIN's slot z 0.46099 does, and the subtask
    restarted. A no-op once the env does this itself."""
    env.reset(options={"chain": k})
    scene = env.table.observation()
    for i, color in enumerate(COLORS):
        z = scene[8 + 6 * i]
        if abs(z - (PLANK_TOP + 0.02)) < 1e-7:
            scene[8 + 6 * i] = z - EPS
    env.set_state(None, scene)
    env.start_task(env.chain.tasks[0])


def slider_lift_chain(scene: str) -> tuple[int, str]:
    """The first evaluation chain that starts lift_X_slider, place_in_slider (X cycles with the scene)."""
    wanted = COLORS["ABCD".index(scene) % 3]
    for k, chain in enumerate(envs.make_chains(1000)):
        if chain.tasks[:2] == (f"lift_{wanted}_block_slider", "place_in_slider"):
            return k, wanted
    raise AssertionError("no such chain")


def assert_lifted(env, color: str) -> None:
    assert {uid for uid, _ in block_contacts(env, color)} == {env.robot.uid}
    assert env.table.uid not in robot_touches(env), "the hand should be out of the cabinet, touching nothing"


def assert_placed(env, color: str) -> None:
    contacts = block_contacts(env, color)
    assert (env.table.uid, env.table.links["plank_link"]) in contacts
    assert env.robot.uid not in {uid for uid, _ in contacts}


@pytest.mark.parametrize("scene", ["A", "B", "C", "D"])
def test_lift_from_chain_then_place_back(make_env, scene):
    env = make_env(scene)
    expert = ScriptedExpert(env)
    k, color = slider_lift_chain(scene)
    start_chain(env, k)
    start = landmarks.block_pose(env, color)[0]
    ok, steps = run(env, expert)
    assert ok and steps <= 150, (k, steps)
    assert_lifted(env, color)
    assert landmarks.block_pose(env, color)[0][1] < 0.03, "lifted out of the compartment"
    env.start_task("place_in_slider")  # the chain's next subtask, from this state
    ok, steps = run(env, expert)
    assert ok and steps <= 120, (k, steps)
    assert_placed(env, color)
    assert abs(landmarks.block_pose(env, color)[0][0] - start[0]) < 0.02  # back in its (empty) compartment


def _top_grasp(env, color: str):
    """Test set-up through the action interface: grasp from above and lift 5 cm, as a table lift leaves it."""
    pos, euler = landmarks.block_pose(env, color)
    target = down_euler(grasp_yaw(euler[2]))
    yield from move_to(env, pos + [0, 0, 0.08], target, OPEN)
    yield from move_to(env, pos, target, OPEN)
    yield from close_gripper(env)
    yield from move_to(env, pos + [0, 0, 0.06], target, CLOSE, max_steps=25)


@pytest.mark.parametrize("scene", ["A", "B", "C", "D"])
def test_place_from_above_beside_a_block(make_env, scene):
    env = make_env(scene)
    expert = ScriptedExpert(env)
    cfg = env.cfg
    held, neighbour, other = ("red", "blue", "pink") if scene in "AC" else ("pink", "red", "blue")
    side = "slider_right" if scene in "BD" else "slider_left"
    scene_obs = np.zeros(24)
    scene_obs[0] = cfg.slide_max if side == "slider_right" else 0.0  # the door leaves `side` open
    poses = {
        held: (np.mean(cfg.spawn_x["table"]), -0.10, 0.46 - EPS, 0, 0, np.pi / 2 + 0.2),
        neighbour: (cfg.compartment_center(side), SLOT_Y, PLANK_TOP + 0.02 - EPS, 0, 0, np.pi / 2 - 0.3),
        other: (cfg.spawn_x["table"][1], -0.15, 0.46 - EPS, 0, 0, np.pi / 2),
    }
    for i, color in enumerate(COLORS):
        scene_obs[6 + 6 * i: 12 + 6 * i] = poses[color]
    env.reset(options={"chain": 0})
    env.set_state(np.asarray(EVAL_ROBOT_OBS, dtype=float), scene_obs)
    for action in _top_grasp(env, held):
        env.step(action)
    assert landmarks.held_block(env) == held
    env.start_task("place_in_slider")
    before = landmarks.block_pose(env, neighbour)[0]
    ok, steps = run(env, expert)
    assert ok and steps <= 150, steps
    assert_placed(env, held)
    for _ in range(30):  # the block settles flat in the compartment, beside its neighbour, which stays put
        env.step(expert(None))
    pos, euler = landmarks.block_pose(env, held)
    lo, hi = cabinet.compartment_bounds(env, side)
    assert lo < pos[0] < hi and 0.03 < pos[1] < 0.16
    assert abs(pos[2] - (PLANK_TOP + 0.02)) < 0.003, "lying on a 4 cm face"
    assert np.linalg.norm(landmarks.block_pose(env, neighbour)[0] - before) < 0.01


def test_lift_turned_block(make_env):
    env = make_env("D")
    expert = ScriptedExpert(env)
    cfg = env.cfg
    scene_obs = np.zeros(24)
    scene_obs[0] = cfg.slide_max  # right compartment open
    for i, color in enumerate(COLORS):
        scene_obs[6 + 6 * i: 12 + 6 * i] = (
            (cfg.compartment_center("slider_right"), SLOT_Y, PLANK_TOP + 0.02 - EPS, 0, 0, np.pi / 2 + np.pi / 8)
            if color == "pink" else (0.05 + 0.18 * i, -0.12, 0.46 - EPS, 0, 0, np.pi / 2))
    env.reset(options={"chain": 0})
    env.set_state(np.asarray(EVAL_ROBOT_OBS, dtype=float), scene_obs)
    env.start_task("lift_pink_block_slider")  # the big (8 cm) block in scene D
    ok, steps = run(env, expert)
    assert ok and steps <= 150, steps
    assert_lifted(env, "pink")
