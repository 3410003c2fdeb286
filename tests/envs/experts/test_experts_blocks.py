"""The block-motion experts (envs/experts/blocks.py) solve their tasks in every scene: rotate and push left /
right from evaluation chains where the task comes first, push_into_drawer from chains and from built start states
(drawer open, one block on the table at an arbitrary pose, the other two in the sliding cabinet)."""

from __future__ import annotations

import pytest
from conftest import BLOCK_Z, find_chain, run_expert, set_scene

from envs.experts.landmarks import block_pose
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


@pytest.mark.parametrize("scene", sorted(CHAIN_CASES))
def test_block_experts_from_chains(make_env, chains, scene):
    env = make_env(scene)
    for task in CHAIN_CASES[scene]:
        k = find_chain(chains, task)
        env.reset(options={"chain": k})
        color = next((c for c in BLOCKS if f"_{c}_" in task), None)
        start = block_pose(env, color) if color else None
        success, steps = run_expert(env)
        assert success, f"{task} failed in scene {scene} (chain {k})"
        assert steps <= 260, f"{task} took {steps} steps in scene {scene}"
        if task.startswith("push_") and color:
            # let go before the oracle fired: the fingers are off the block
            contacts = env.table.info()["movable_objects"][f"block_{color}"]["contacts"]
            assert all(uid != env.robot.uid for uid, _ in contacts)
            assert abs(block_pose(env, color)[0][2] - start[0][2]) < 0.005  # still on the table


@pytest.mark.parametrize("scene", sorted(DRAWER_CASES))
def test_push_into_drawer_from_built_state(make_env, scene):
    env = make_env(scene)
    color, x, y, yaw = DRAWER_CASES[scene]
    # drawer open; the block resting (touching) on the table top, the other two in the cabinet's slots
    set_scene(env, {color: (x, y, BLOCK_Z, 0, 0, yaw)}, drawer=0.22)
    env.start_task("push_into_drawer")
    success, steps = run_expert(env)
    assert success, f"push_into_drawer failed in scene {scene}"
    assert block_pose(env, color)[0][2] < 0.35  # it is in the drawer
