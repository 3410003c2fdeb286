"""The chunk-level env: one RL step executes a K x 7 action chunk open-loop (FLOWER's 10 x 7 by default).

The oracle is checked after every control step and the chunk stops early on success or at the env's step limit
(``ep_len``, 360).
The cameras render once per chunk, for the observation the policy reads, never at the control steps in between.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

MAX_CHUNK = 360


class ActionChunkEnv(gym.Wrapper):
    def __init__(self, env: gym.Env, chunk: int = 10):
        if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or not 1 <= chunk <= MAX_CHUNK:
            raise ValueError(f"action_chunk={chunk!r}: expected an int in [1, {MAX_CHUNK}]")
        super().__init__(env)
        self.chunk = int(chunk)
        low, high = env.action_space.low, env.action_space.high
        self.action_space = spaces.Box(np.tile(low, (self.chunk, 1)), np.tile(high, (self.chunk, 1)),
                                       dtype=np.float32)

    def step(self, action):
        base = self.env.unwrapped
        chunk = base._check_action(action, self.action_space.shape)
        success, executed = False, 0
        for row in chunk:
            success = base.control_step(row)
            executed += 1
            if success or base._steps >= base.ep_len:
                break
        obs, reward, terminated, truncated, info = base._transition(success, render=base.obs_mode == "rgb")
        info["control_steps"] = executed
        return obs, reward, terminated, truncated, info


def with_action_chunk(env: gym.Env, action_chunk: int | None) -> gym.Env:
    """The env itself (7-D actions) when ``action_chunk`` is None, else its chunk-level wrapper."""
    return env if action_chunk is None else ActionChunkEnv(env, action_chunk)
