"""What a Markov expert sees: one observation, and the moves it computes from it.

A ``View`` holds CALVIN's ``robot_obs`` and ``scene_obs`` of one frame, read into named fields, and the world
positions of the table's parts (the layout: where the drawer handle, the door handle, the button, the switch lever,
the LED and the bulb stand, which ``scene_obs`` does not say and which differ between scenes A-D). Nothing else:
no commanded target, no memory of earlier frames. A skill is a function ``skill(view) -> action``, so the expert's
action is a function of the observation by construction (``tests/envs/experts/test_markov.py`` checks it).

The moves are computed from the measured TCP, the pose in ``robot_obs``: ``move_toward`` asks for ``GAIN`` of the
remaining error, at most one unit (0.02 m, 0.05 rad) a step. Under the env's ``action_reference="tcp"`` or
``"clamped"`` (envs/robot.py) the next commanded target is then a function of the observation too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.robot import MAX_REL_ORN, MAX_REL_POS, WORKSPACE_HIGH, WORKSPACE_LOW, wrap_angle
from envs.scene import LAYOUT_PARTS
from envs.scene_configs import BLOCKS, BLOCK_SIZES, SceneConfig

OPEN, CLOSE = 1.0, -1.0
# Of the remaining error, the fraction one step asks for. The arm reaches a commanded pose in about two steps; a
# gain of one would overshoot under the integrating reference, far less than one creeps.
GAIN = 0.5


@dataclass(frozen=True)
class View:
    tcp: np.ndarray  # (3,) m
    euler: np.ndarray  # (3,) TCP Euler angles
    width: float  # finger gap, m (0.08 open)
    gripper: float  # the last gripper command, +1 open / -1 close (robot_obs[14])
    joints: np.ndarray  # (7,) arm joints
    slide: float
    drawer: float
    button: float
    switch: float
    lightbulb: int
    led: int
    blocks: dict  # colour -> (position (3,), Euler (3,))
    parts: dict  # name in envs.scene.LAYOUT_PARTS -> world position (3,)
    cfg: SceneConfig  # the scene's static configuration (block sizes, compartments)

    @classmethod
    def from_obs(cls, robot_obs, scene_obs, layout, cfg: SceneConfig) -> "View":
        robot_obs, scene_obs = np.asarray(robot_obs, float), np.asarray(scene_obs, float)
        layout = np.asarray(layout, float).reshape(len(LAYOUT_PARTS), 3)
        blocks = {c: (scene_obs[6 + 6 * k: 9 + 6 * k], scene_obs[9 + 6 * k: 12 + 6 * k]) for k, c in enumerate(BLOCKS)}
        return cls(tcp=robot_obs[:3], euler=robot_obs[3:6], width=float(robot_obs[6]), gripper=float(robot_obs[14]),
                   joints=robot_obs[7:14], slide=float(scene_obs[0]), drawer=float(scene_obs[1]),
                   button=float(scene_obs[2]), switch=float(scene_obs[3]), lightbulb=int(round(scene_obs[4])),
                   led=int(round(scene_obs[5])), blocks=blocks, parts=dict(zip(LAYOUT_PARTS, layout)), cfg=cfg)

    def block(self, color: str) -> tuple[np.ndarray, np.ndarray]:
        return self.blocks[color]

    def block_size(self, color: str) -> np.ndarray:
        return np.array(BLOCK_SIZES[self.cfg.block_sizes[color]])

    def distance(self, point) -> float:
        return float(np.linalg.norm(self.tcp - np.asarray(point, float)))

    def xy_distance(self, point) -> float:
        return float(np.linalg.norm(self.tcp[:2] - np.asarray(point, float)[:2]))

    def turned_to(self, euler, tolerance: float) -> bool:
        return bool(np.all(np.abs(wrap_angle(np.asarray(euler, float) - self.euler)) < tolerance))


def move_toward(view: View, goal, euler, gripper: float, speed: float = 1.0, gain: float = GAIN) -> np.ndarray:
    """The action that moves the TCP toward ``goal`` at Euler ``euler``: ``gain`` of the error, the translation
    scaled as a vector to at most ``speed`` units (a straight path), each angle clipped to one unit."""
    goal = np.clip(np.asarray(goal, float), WORKSPACE_LOW, WORKSPACE_HIGH)
    move = gain * (goal - view.tcp) / MAX_REL_POS
    move *= speed / max(speed, float(np.max(np.abs(move))))
    turn = np.clip(gain * wrap_angle(np.asarray(euler, float) - view.euler) / MAX_REL_ORN, -1, 1)
    return np.concatenate([move, turn, [gripper]]).astype(np.float32)


def stay(view: View, euler, gripper: float) -> np.ndarray:
    """Hold the TCP where it is (turning to ``euler``), with the given gripper command."""
    return move_toward(view, view.tcp, euler, gripper)
