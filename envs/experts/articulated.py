"""Scripted skills for the articulated parts: drawer, sliding door, button (LED), switch (bulb)."""

from __future__ import annotations

import numpy as np

from envs.experts import landmarks
from envs.experts.motion import CLOSE, OPEN, close_gripper, down_euler, move_by, move_to, open_gripper

KNOB_GRASP_YAW = np.pi / 2  # fingers along world x, across the knob's 2 cm width
APPROACH = 0.08  # metres above a target before descending onto it


def open_drawer(env):
    knob = landmarks.drawer_knob(env) + np.array([0.0, -0.012, 0.0])  # grasp near the knob's tip
    euler = down_euler(KNOB_GRASP_YAW)
    yield from move_to(env, knob + [0, 0, APPROACH], euler, OPEN)
    yield from move_to(env, knob, euler, OPEN)
    yield from close_gripper(env)
    yield from move_by(env, (0, -0.16, 0), CLOSE, speed=0.6)
    yield from open_gripper(env)
    yield from move_by(env, (0, 0, APPROACH), OPEN)


SKILLS = {"open_drawer": open_drawer}
