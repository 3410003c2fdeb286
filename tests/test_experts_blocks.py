"""The block-motion experts (envs/experts/blocks.py) solve their tasks in every scene: rotate and push left /
right from evaluation chains where the task comes first, push_into_drawer from chains and from built start states
(drawer open, one block on the table at an arbitrary pose, the other two in the sliding cabinet)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs.experts import ScriptedExpert
from envs.experts.landmarks import block_pose
from envs.scene import PLANK_TOP
from envs.scene_configs import BLOCKS

CHAIN_CASES = {  # scene -> tasks, each run from the first evaluation chain that starts with it
    "A": ("rotate_red_block_left", "push_blue_block_right"),
    "B": ("rotate_blue_block_right", "push_pink_block_left", "push_blue_block_right"),
    "C": ("rotate_pink_block_left", "push_red_block_left"),
    "D": ("rotate_pink_block_right", "push_red_block_right", "push_blue_block_left", "push_into_drawer"),
}
DRAWER_CASES = {  # scene -> (block on the table, x, y, yaw)
    "A": ("red", 0.02, -0.09, 0.4),
    "B": ("pink", -0.10, -0.05, 2.7),  # far to the side of the tray and close to the door: slid out first
    "C": ("blue", 0.16, -0.13, -1.0),
    "D": ("pink", 0.25, -0.08, -0.7),
}


@pytest.fixture(scope="module")
def chains():
    return envs.make_chains(1000)


def run_expert(env) -> tuple[bool, int]:
    expert = ScriptedExpert(env)
    expert.reset()
    obs = None
    for _ in range(360):
        obs, _, terminated, truncated, info = env.step(expert(obs))
        if terminated or truncated:
            return terminated, info["steps"]
    return False, 360


@pytest.mark.parametrize("scene", sorted(CHAIN_CASES))
def test_block_experts_from_chains(scene, chains):
    env = gym.make(f"CalvinReplica-{scene}-v0", obs_mode="state")
    try:
        for task in CHAIN_CASES[scene]:
            k = next(i for i, c in enumerate(chains) if c.tasks[0] == task)
            env.reset(options={"chain": k})
            color = next((c for c in BLOCKS if f"_{c}_" in task), None)
            start = block_pose(env.unwrapped, color) if color else None
            success, steps = run_expert(env)
            assert success, f"{task} failed in scene {scene} (chain {k})"
            assert steps <= 260, f"{task} took {steps} steps in scene {scene}"
            if task.startswith("push_") and color:
                # let go before the oracle fired: the fingers are off the block
                contacts = env.unwrapped.table.info()["movable_objects"][f"block_{color}"]["contacts"]
                assert all(uid != env.unwrapped.robot.uid for uid, _ in contacts)
                assert abs(block_pose(env.unwrapped, color)[0][2] - start[0][2]) < 0.005  # still on the table
    finally:
        env.close()


@pytest.mark.parametrize("scene", sorted(DRAWER_CASES))
def test_push_into_drawer_from_built_state(scene):
    env = gym.make(f"CalvinReplica-{scene}-v0", obs_mode="state")
    try:
        u = env.unwrapped
        env.reset(options={"chain": 0})
        color, x, y, yaw = DRAWER_CASES[scene]
        scene_obs = np.zeros(24)
        scene_obs[1] = 0.22  # drawer open
        others = [c for c in BLOCKS if c != color]
        for side, other in zip(("slider_left", "slider_right"), others):
            i = BLOCKS.index(other)
            scene_obs[6 + 6 * i: 12 + 6 * i] = (u.cfg.compartment_center(side), 0.0924, PLANK_TOP + 0.01999, 0, 0,
                                                1.57)
        i = BLOCKS.index(color)
        scene_obs[6 + 6 * i: 12 + 6 * i] = (x, y, 0.45999, 0, 0, yaw)  # resting (touching) on the table top
        u.set_state(u.robot.observation(), scene_obs)
        u.start_task("push_into_drawer")
        success, steps = run_expert(env)
        assert success, f"push_into_drawer failed in scene {scene}"
        assert block_pose(u, color)[0][2] < 0.35  # it is in the drawer
    finally:
        env.close()
