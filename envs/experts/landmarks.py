"""Where things are, from privileged simulator state: block poses and the handles the experts aim at."""

from __future__ import annotations

import numpy as np

from envs.scene import DRAWER_KNOB, SWITCH_LEVER, slide_handle_center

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
    state = env.p.getLinkState(env.table.uid, env.table.links[link], computeForwardKinematics=True)
    pos, _ = env.p.multiplyTransforms(state[4], state[5], local, (0, 0, 0, 1))
    return np.array(pos)


def drawer_knob(env) -> np.ndarray:
    return table_link_point(env, "drawer_link", DRAWER_KNOB[0])


def slide_handle(env) -> np.ndarray:
    return table_link_point(env, "slide_link", slide_handle_center(env.cfg))


def switch_lever(env) -> np.ndarray:
    return table_link_point(env, "switch_link", SWITCH_LEVER[0])


def button_top(env) -> np.ndarray:
    return table_link_point(env, "button_link", (0.0, 0.0, 0.01))


def held_block(env) -> str | None:
    """The colour of the block that touches only the robot (a grasped block), if any."""
    robot = env.robot.uid
    for color in BLOCK_COLORS:
        touching = {uid for uid, _ in env.table.info()["movable_objects"][f"block_{color}"]["contacts"]}
        if touching == {robot}:
            return color
    return None
