"""The sliding-cabinet skills (envs/experts/cabinet.py) solve their tasks in every scene.

Per scene: an evaluation chain that starts with lift_X_slider and continues with place_in_slider (the block goes
back in), and a place_in_slider of a block grasped from above on the table into a compartment that already holds
a block. Scene D adds a lift of a block turned the most CALVIN's start states turn one (pi/2 + pi/8), and lifts
past a half-open door (as move_slider_X leaves it: its oracle fires after 15 of the 28 cm), which the skill first
slides out of the hand's way.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BLOCK_Z, SLIDER_BLOCK_Z, SLOT_Y, find_chain, run_expert, set_scene

from envs.experts import ScriptedExpert, cabinet, landmarks
from envs.experts.motion import CLOSE, OPEN, close_gripper, down_euler, grasp_yaw, track
from envs.scene import PLANK_TOP
from envs.scene_configs import BLOCKS


def block_contacts(env, color: str) -> set:
    return {(c[2], c[4]) for c in env.p.getContactPoints(bodyA=env.table.blocks[f"block_{color}"])}


def robot_touches(env) -> set:
    return {c[2] for c in env.p.getContactPoints(bodyA=env.robot.uid)}


def assert_lifted(env, color: str) -> None:
    assert {uid for uid, _ in block_contacts(env, color)} == {env.robot.uid}
    assert env.table.uid not in robot_touches(env), "the hand should be out of the cabinet, touching nothing"


def assert_placed(env, color: str) -> None:
    contacts = block_contacts(env, color)
    assert (env.table.uid, env.table.links["plank_link"]) in contacts
    assert env.robot.uid not in {uid for uid, _ in contacts}


@pytest.mark.parametrize("scene", ["A", "B", "C", "D"])
def test_lift_from_chain_then_place_back(make_env, chains, scene):
    """The first evaluation chain that starts lift_X_slider, place_in_slider (X cycles with the scene)."""
    env = make_env(scene)
    expert = ScriptedExpert(env)
    color = BLOCKS["ABCD".index(scene) % 3]
    k = find_chain(chains, f"lift_{color}_block_slider", "place_in_slider")
    env.reset(options={"chain": k})
    start = landmarks.block_pose(env, color)[0]
    ok, steps = run_expert(env, expert)
    assert ok and steps <= 150, (k, steps)
    assert_lifted(env, color)
    assert landmarks.block_pose(env, color)[0][1] < 0.03, "lifted out of the compartment"
    env.start_task("place_in_slider")  # the chain's next subtask, from this state
    ok, steps = run_expert(env, expert)
    assert ok and steps <= 120, (k, steps)
    assert_placed(env, color)
    assert abs(landmarks.block_pose(env, color)[0][0] - start[0]) < 0.02  # back in its (empty) compartment


def _top_grasp(env, color: str):
    """Test set-up through the action interface: grasp from above and lift 5 cm, as a table lift leaves it."""
    pos, euler = landmarks.block_pose(env, color)
    target = down_euler(grasp_yaw(euler[2]))
    yield from track(env, pos + [0, 0, 0.08], target, OPEN, patience=4)
    yield from track(env, pos, target, OPEN, patience=4)
    yield from close_gripper(env)
    yield from track(env, pos + [0, 0, 0.06], target, CLOSE, max_steps=25, patience=4)


@pytest.mark.parametrize("scene", ["A", "B", "C", "D"])
def test_place_from_above_beside_a_block(make_env, scene):
    env = make_env(scene)
    expert = ScriptedExpert(env)
    cfg = env.cfg
    held, neighbour, other = ("red", "blue", "pink") if scene in "AC" else ("pink", "red", "blue")
    side = "slider_right" if scene in "BD" else "slider_left"
    poses = {
        held: (np.mean(cfg.spawn_x["table"]), -0.10, BLOCK_Z, 0, 0, np.pi / 2 + 0.2),
        neighbour: (cfg.compartment_center(side), SLOT_Y, SLIDER_BLOCK_Z, 0, 0, np.pi / 2 - 0.3),
        other: (cfg.spawn_x["table"][1], -0.15, BLOCK_Z, 0, 0, np.pi / 2),
    }
    # the door leaves `side` open
    set_scene(env, poses, slider=cfg.slide_max if side == "slider_right" else 0.0)
    for action in _top_grasp(env, held):
        env.step(action)
    assert landmarks.held_block(env) == held
    env.start_task("place_in_slider")
    before = landmarks.block_pose(env, neighbour)[0]
    ok, steps = run_expert(env, expert)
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
    poses = {color: (0.05 + 0.18 * i, -0.12, BLOCK_Z, 0, 0, np.pi / 2) for i, color in enumerate(BLOCKS)}
    poses["pink"] = (cfg.compartment_center("slider_right"), SLOT_Y, SLIDER_BLOCK_Z, 0, 0, np.pi / 2 + np.pi / 8)
    set_scene(env, poses, slider=cfg.slide_max)  # right compartment open
    env.start_task("lift_pink_block_slider")  # the big (8 cm) block in scene D
    ok, steps = run_expert(env, expert)
    assert ok and steps <= 150, steps
    assert_lifted(env, "pink")


@pytest.mark.parametrize("side, slider", [("slider_right", 0.16), ("slider_right", 0.216), ("slider_left", 0.12)])
def test_lift_past_half_open_door(make_env, side, slider):
    """Scene D, the small blue block in the compartment the door half covers (evaluation chains D42, D204, D103)."""
    env = make_env("D")
    expert = ScriptedExpert(env)
    cfg = env.cfg
    poses = {"red": (0.05, -0.12, BLOCK_Z, 0, 0, np.pi / 2), "pink": (0.25, -0.12, BLOCK_Z, 0, 0, np.pi / 2),
             "blue": (cfg.compartment_center(side), SLOT_Y, SLIDER_BLOCK_Z, 0, 0, np.pi / 2 + 0.3)}
    set_scene(env, poses, slider=slider)
    assert cabinet.door_target(env, "blue") is not None, "the door is in the hand's way"
    env.start_task("lift_blue_block_slider")
    ok, steps = run_expert(env, expert)
    assert ok and steps <= 200, steps
    assert_lifted(env, "blue")
    assert cabinet.door_target(env, "blue") is None  # the door was slid clear
