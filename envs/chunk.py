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
PREVIOUS_ACTIONS = "previous_actions"  # ActionHistory's observation key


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


class ActionHistory(gym.Wrapper):
    """Adds ``previous_actions`` to the Dict observation: the last ``length`` 7-D control actions executed, oldest
    first, zeros before the chain's first (a reset that starts a chain clears them; one that continues it after a
    success keeps them, as the arm keeps moving toward its target).

    CALVIN's actions accumulate on a commanded target pose that ``robot_obs`` does not show; the actions just sent
    tell a policy where that target is (``experiments/markov_fit.py``). Not part of CALVIN's observation: opt in with
    ``action_history=N``.
    """

    def __init__(self, env: gym.Env, length: int):
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or not 1 <= length <= MAX_CHUNK:
            raise ValueError(f"action_history={length!r}: expected an int in [1, {MAX_CHUNK}]")
        super().__init__(env)
        self.length = int(length)
        self.history = np.zeros((self.length, 7), np.float32)
        self.observation_space = spaces.Dict({**env.observation_space.spaces, PREVIOUS_ACTIONS: spaces.Box(
            -1.0, 1.0, (self.length, 7), np.float32)})

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if info["subtask_index"] == 0:
            self.history[:] = 0
        return self._with_history(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        rows = np.clip(np.asarray(action, np.float32).reshape(-1, 7), -1, 1)[:info.get("control_steps", 1)]
        self.history = np.concatenate([self.history, rows])[-self.length:]
        return self._with_history(obs), reward, terminated, truncated, info

    def _with_history(self, obs: dict) -> dict:
        return {**obs, PREVIOUS_ACTIONS: self.history.copy()}


def action_history_length(observation_space: spaces.Space) -> int:
    """How many previous actions an observation space holds (``ActionHistory``; 0 for CALVIN's own)."""
    inner = getattr(observation_space, "spaces", {})
    return int(inner[PREVIOUS_ACTIONS].shape[0]) if PREVIOUS_ACTIONS in inner else 0


def with_action_chunk(env: gym.Env, action_chunk: int | None, action_history: int = 0) -> gym.Env:
    """The env itself (7-D actions) when ``action_chunk`` is None, else its chunk-level wrapper; with
    ``action_history`` > 0, observations also hold the actions executed last (``ActionHistory``)."""
    env = env if action_chunk is None else ActionChunkEnv(env, action_chunk)
    return ActionHistory(env, action_history) if action_history else env
