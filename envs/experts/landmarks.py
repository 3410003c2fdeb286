"""Where things are, from privileged simulator state: block poses and the handles the experts aim at."""

from __future__ import annotations

import numpy as np

BLOCK_COLORS = ("red", "blue", "pink")


def block_pose(env, color: str) -> tuple[np.ndarray, np.ndarray]:
    """(position, Euler) of a block; ``env`` is the unwrapped CalvinReplicaEnv."""
    pos, orn = env.p.getBasePositionAndOrientation(env.table.blocks[f"block_{color}"])
    return np.array(pos), np.array(env.p.getEulerFromQuaternion(orn))


def block_velocity(env, color: str) -> np.ndarray:
    """Linear velocity of a block's centre (m/s)."""
    return np.array(env.p.getBaseVelocity(env.table.blocks[f"block_{color}"])[0])


def block_size(env, color: str) -> np.ndarray:
    from envs.scene_configs import BLOCK_SIZES

    return np.array(BLOCK_SIZES[env.cfg.block_sizes[color]])


def table_link_point(env, link: str, local) -> np.ndarray:
    """World position of a point given in a table link's frame (the URDF joint frame, which moves with q)."""
    return env.table.link_point(link, local)


# The handles the experts aim at are parts of the layout observation: one home, PlayTable.part_position.
def drawer_knob(env) -> np.ndarray:
    return env.table.part_position("drawer_handle")


def slide_handle(env) -> np.ndarray:
    return env.table.part_position("slide_handle")


def switch_lever(env) -> np.ndarray:
    return env.table.part_position("switch_lever")


def button_top(env) -> np.ndarray:
    return env.table.part_position("button_top")


def held_block(env) -> str | None:
    """The colour of the block that touches only the robot (a grasped block), if any."""
    robot = env.robot.uid
    for color in BLOCK_COLORS:
        touching = {uid for uid, _ in env.table.info()["movable_objects"][f"block_{color}"]["contacts"]}
        if touching == {robot}:
            return color
    return None
