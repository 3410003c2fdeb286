"""Motion primitives for the scripted experts: generators of CALVIN 7-D relative actions.

A skill is a generator that reads privileged state from the env each step and yields actions; it ends when its
goal is reached. Everything goes through the env's own relative-action interface (the target pose moves by at
most 0.02 m and 0.05 rad a step): no teleporting, no state writes. Because each step re-reads the state, a
perturbed expert corrects itself, which is what the demonstration recorder's noise injection relies on.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from envs.robot import MAX_REL_ORN, MAX_REL_POS, wrap_angle

OPEN, CLOSE = 1.0, -1.0
DOWN_ROLL, DOWN_PITCH = np.pi, 0.0  # TCP pointing straight down (CALVIN's home orientation is close to it)
HOME_YAW = 1.5  # CALVIN's home TCP yaw; grasp yaws are chosen near it to keep joint 7 in range

Actions = Iterator[np.ndarray]


def servo_action(env, position, euler, gripper: float) -> np.ndarray:
    """The relative action that moves the target pose toward (position, euler) as fast as allowed."""
    robot = env.robot
    delta_pos = (np.asarray(position) - robot.target_pos) / MAX_REL_POS
    delta_orn = wrap_angle(np.asarray(euler) - robot.target_orn) / MAX_REL_ORN
    # Scale the translation as a vector so that the path stays straight.
    scale = max(1.0, float(np.max(np.abs(delta_pos))))
    action = np.concatenate([delta_pos / scale, np.clip(delta_orn, -1, 1), [gripper]])
    return action.astype(np.float32)


def tcp_position(env) -> np.ndarray:
    return env.robot.tcp_pose()[0]


def move_to(env, position, euler=None, gripper: float = OPEN, tolerance: float = 0.004,
            max_steps: int = 80, speed: float = 1.0) -> Actions:
    """Servo the target to a pose, then wait until the real TCP is within ``tolerance`` of it."""
    euler = env.robot.target_orn if euler is None else np.asarray(euler)
    position = np.asarray(position, dtype=float)
    for _ in range(max_steps):
        target_done = np.linalg.norm(position - env.robot.target_pos) < 1e-4 and np.all(
            np.abs(wrap_angle(euler - env.robot.target_orn)) < 1e-3
        )
        if target_done and np.linalg.norm(tcp_position(env) - position) < tolerance:
            return
        action = servo_action(env, position, euler, gripper)
        action[:3] *= speed
        yield action


def move_by(env, offset, gripper: float, **kwargs) -> Actions:
    yield from move_to(env, env.robot.target_pos + np.asarray(offset), gripper=gripper, **kwargs)


def hold(env, steps: int, gripper: float) -> Actions:
    """Keep the target pose for a number of steps (e.g. while the fingers close)."""
    for _ in range(steps):
        yield servo_action(env, env.robot.target_pos, env.robot.target_orn, gripper)


def close_gripper(env, steps: int = 12) -> Actions:
    yield from hold(env, steps, CLOSE)


def open_gripper(env, steps: int = 10) -> Actions:
    yield from hold(env, steps, OPEN)


def down_euler(yaw: float) -> np.ndarray:
    return np.array([DOWN_ROLL, DOWN_PITCH, yaw])


def grasp_yaw(block_yaw: float) -> float:
    """TCP yaw whose finger axis lies across the block's short (y) side, the one of the two nearest home.

    With the TCP pointing down at yaw psi the fingers close along world (sin psi, -cos psi); a block of yaw theta
    has its y side along (-sin theta, cos theta): they are parallel for psi = theta (mod pi).
    """
    options = wrap_angle(np.array([block_yaw, block_yaw + np.pi]))
    return float(options[np.argmin(np.abs(wrap_angle(options - HOME_YAW)))])
