"""The physical scene of a CALVIN start state: robot and scene observations for a symbolic start state.

One job: turn a symbolic start state (envs/symbolic.py's keys; the 192 states are enumerated in envs/chains.py)
into ``(robot_obs, scene_obs)`` as ``get_env_state_for_initial_condition`` in
``calvin_models/calvin_agent/evaluation/utils.py`` (mees/calvin) builds them: the fixed home pose of the robot,
the articulated parts and lights, and block positions and yaws drawn under the state's pyhash FNV-1 seed. Only a
local ``RandomState`` is used, so numpy's global RNG is never touched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

import numpy as np

from envs.symbolic import SYMBOLIC_KEYS

__all__ = [
    "BLOCK_YAW_RANGE",
    "EVAL_ROBOT_OBS",
    "SLIDER_SLOTS",
    "TABLE_SLOTS",
    "fnv1_32",
    "initial_scene_obs",
]

_INT_KEYS = frozenset({"led", "lightbulb", "grasped"})


def fnv1_32(data: bytes) -> int:
    """32-bit FNV-1 (multiply, then xor) with initial value 0, as pyhash's
    ``fnv1_32()`` uses by default (not the standard offset basis 2166136261)."""
    h = 0
    for byte in bytes(data):
        h = ((h * 16777619) & 0xFFFFFFFF) ^ byte
    return h


# Fixed home pose of CALVIN's evaluation reset: TCP xyz, TCP Euler, gripper
# width, 7 arm joints, gripper action.
EVAL_ROBOT_OBS = (
    0.02586889, -0.2313129, 0.5712808,
    3.09045411, -0.02908596, 1.50013585,
    0.07999963,
    -1.21779124, 1.03987629, 2.11978254, -2.34205014, -0.87015899, 1.64119093, 0.55344928,
    1.0,
)  # fmt: skip

# Block positions of CALVIN's scene D, to full printed precision of utils.py.
TABLE_SLOTS = (
    (5.00000896e-02, -1.20000177e-01, 4.59990009e-01),
    (2.29995412e-01, -1.19995140e-01, 4.59990010e-01),
)
SLIDER_SLOTS: Mapping[str, tuple[float, float, float]] = MappingProxyType(
    {
        "slider_left": (-2.40851662e-01, 9.24044687e-02, 4.60990009e-01),
        "slider_right": (7.03416330e-02, 9.24044687e-02, 4.60990009e-01),
    }
)
BLOCK_YAW_RANGE = (math.pi / 2 - math.pi / 8, math.pi / 2 + math.pi / 8)
_BLOCK_OBS_START = {"red_block": 6, "blue_block": 12, "pink_block": 18}


def _canonical_state(state: Mapping) -> dict:
    # Plain ints and strs in SYMBOLIC_KEYS order: the hash is of their repr,
    # so e.g. np.int64(1) or True would change the seed.
    out = {}
    for key in SYMBOLIC_KEYS:
        if key not in state:
            raise ValueError(f"state lacks {key!r}")
        value = state[key]
        out[key] = int(value) if key in _INT_KEYS else str(value)
    return out


def initial_scene_obs(initial_state: Mapping, slider_slots: Mapping | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(robot_obs (15,), scene_obs (24,))`` for a start state, as CALVIN's
    ``get_env_state_for_initial_condition`` builds them.

    ``slider_slots`` may override the ``slider_left`` / ``slider_right`` block
    positions (scenes other than D have their compartments elsewhere).
    """
    state = _canonical_state(initial_state)
    slots = dict(SLIDER_SLOTS)
    if slider_slots is not None:
        unknown = set(slider_slots) - set(slots)
        if unknown:
            raise ValueError(f"unknown slider slots {sorted(unknown)}; expected slider_left/slider_right")
        for k, v in slider_slots.items():
            v = tuple(float(x) for x in v)
            if len(v) != 3:
                raise ValueError(f"slider slot {k!r} needs 3 coordinates, got {len(v)}")
            slots[k] = v
    for key in _BLOCK_OBS_START:
        if state[key] not in ("table", "slider_left", "slider_right"):
            raise ValueError(f"{key}={state[key]!r}: a start state has blocks only on the table or in the slider")
    if state["slider"] not in ("left", "right") or state["drawer"] not in ("open", "closed"):
        raise ValueError(f"bad slider/drawer value in {state}")

    seed = fnv1_32(str(state.values()).encode("utf-16-le"))
    rng = np.random.RandomState(seed)
    table = [np.array(TABLE_SLOTS[0]), np.array(TABLE_SLOTS[1])]
    rng.shuffle(table)  # in place on the list, one draw, as in CALVIN

    scene = np.zeros(24)
    if state["slider"] == "left":
        scene[0] = 0.28
    if state["drawer"] == "open":
        scene[1] = 0.22
    if state["lightbulb"] == 1:
        scene[3] = 0.088
    scene[4] = state["lightbulb"]
    scene[5] = state["led"]

    table_slot = {
        "red_block": table[0],
        "blue_block": table[1] if state["red_block"] == "table" else table[0],
        "pink_block": table[1],
    }
    # Yaws are drawn red, blue, pink, whether or not the block is on the table.
    for key, start in _BLOCK_OBS_START.items():
        where = state[key]
        scene[start : start + 3] = table_slot[key] if where == "table" else slots[where]
        scene[start + 5] = rng.uniform(*BLOCK_YAW_RANGE)
    return np.array(EVAL_ROBOT_OBS, dtype=np.float64), scene
