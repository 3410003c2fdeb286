"""Reactive moves: which leg of a motion the hand is on, read from where it is, and the action for that leg.

Each function maps a ``View`` to one action. A scripted skill remembers that it has come down over a handle and
is now pushing it; here the phase is recomputed from the TCP's pose relative to the part every frame, in a fixed
order of tests (a teleo-reactive program: the first test that holds picks the action). A perturbed hand therefore
falls back to the leg that fits where it now is, and the same observation always gives the same action.
"""

from __future__ import annotations

import numpy as np

from envs.experts.markov.view import View, move_toward
from envs.scene import CABINET_TOP, CABINET_Y

LOW_MARGIN = 0.012  # m below travel height at which the hand counts as low (it rises before travelling)
FRONT_Y = CABINET_Y[0] - 0.03  # parts behind this line are reached by travelling in front of the cabinet first


def get_clear(view: View, travel_z: float, euler, gripper: float) -> np.ndarray | None:
    """Out of the sliding cabinet toward the robot, then straight up to ``travel_z``; None once clear."""
    tcp = view.tcp
    if in_cabinet_front(view) and tcp[2] < CABINET_TOP + 0.05:
        return move_toward(view, (tcp[0], CABINET_Y[0] - 0.06, tcp[2]), euler, gripper)
    if tcp[2] < travel_z - LOW_MARGIN:
        return move_toward(view, (tcp[0], tcp[1], travel_z), euler, gripper)
    return None


def in_cabinet_front(view: View, margin: float = 0.02) -> bool:
    """Whether the TCP is behind the sliding cabinet's front line, between its side walls (as built by
    envs/scene.py: 0.14 m beyond either compartment's middle)."""
    low = view.cfg.compartment_center("slider_left") - 0.14
    high = view.cfg.compartment_center("slider_right") + 0.14
    return bool(view.tcp[1] > CABINET_Y[0] - margin and low - margin < view.tcp[0] < high + margin)


def on_segment(point, start, end) -> float:
    """Distance from ``point`` to the segment from ``start`` to ``end``."""
    point, start, end = (np.asarray(v, float) for v in (point, start, end))
    span = end - start
    t = 0.0 if not span.any() else float(np.clip((point - start) @ span / (span @ span), 0, 1))
    return float(np.linalg.norm(point - (start + t * span)))


def approach(view: View, target, euler, gripper: float, *, entry=(0.0, 0.0, 0.08), travel_z: float = 0.6,
             leg: float = 0.012, orn_tolerance: float = 0.12, speed: float = 1.0) -> np.ndarray:
    """Onto ``target`` by way of ``entry`` (an offset from it): the last leg from ``target + entry`` to the target,
    before it a vertical leg down from ``travel_z`` to ``target + entry``, before that travel at ``travel_z``.

    Which leg: the hand on (within ``leg`` of) the last leg moves along it; on the vertical one, down it (turned to
    ``euler`` first); otherwise it gets clear (``get_clear``) and travels, in front of the cabinet first if the
    target is behind its front.
    """
    target = np.asarray(target, float)
    start = target + np.asarray(entry, float)
    over = np.array([start[0], start[1], max(start[2], travel_z)])
    if on_segment(view.tcp, start, target) < leg:
        return move_toward(view, target, euler, gripper, speed)
    if on_segment(view.tcp, over, start) < leg:
        if not view.turned_to(euler, orn_tolerance):
            return move_toward(view, view.tcp, euler, gripper)
        return move_toward(view, start, euler, gripper, speed)
    if view.xy_distance(over) > leg:
        clear = get_clear(view, travel_z, euler, gripper)
        if clear is not None:
            return clear
        if over[1] > FRONT_Y and abs(view.tcp[0] - over[0]) > leg and view.tcp[1] < FRONT_Y:
            return move_toward(view, (over[0], view.tcp[1], over[2]), euler, gripper, speed)
    return move_toward(view, over, euler, gripper, speed)


def engaged(view: View, contact, direction, *, across: float = 0.012, behind: float = 0.02,
            ahead: float = 0.015, offset=(0.0, 0.0, 0.0)) -> bool:
    """Whether the hand is at a face it pushes along ``direction``: within ``across`` of ``contact`` across the
    push, at most ``behind`` behind it and ``ahead`` past it along the push (``offset``: a point of the hand,
    relative to the TCP, that is what must be there)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    error = view.tcp + np.asarray(offset, float) - np.asarray(contact, float)
    along = float(error @ d)
    return bool(np.linalg.norm(error - along * d) < across and -behind < along < ahead)


def push_along(view: View, contact, direction, euler, gripper: float, *, lead: float = 0.03, press=(0, 0, 0),
               speed: float = 0.6) -> np.ndarray:
    """Push on: the goal runs ``lead`` ahead of the contact along ``direction`` (plus ``press`` into the face)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    goal = np.asarray(contact, float) + lead * d + np.asarray(press, float)
    return move_toward(view, goal, euler, gripper, speed, gain=1.0)


def euler_rotation(euler) -> np.ndarray:
    """PyBullet's Euler convention, R = Rz(yaw) Ry(pitch) Rx(roll). For the TCP: x is the fingers' depth, y the
    closing direction, z the fingers' direction."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(euler), np.sin(euler)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def block_in_fingers(view: View) -> bool:
    """Whether a block's centre lies between the fingers (a skill before this one ended holding it, or with the
    fingers just opened round it): closing them would take it along."""
    if view.width < 0.015:
        return False
    rot = euler_rotation(view.euler)
    for pos, _ in view.blocks.values():
        local = rot.T @ (np.asarray(pos, float) - view.tcp)
        if abs(local[0]) < 0.045 and abs(local[1]) < view.width / 2 and -0.03 < local[2] < 0.05:
            return True
    return False
