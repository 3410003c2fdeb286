"""What every env built like the CALVIN replica shares (envs/calvin.py, envs/realworld.py): the Gymnasium step,
render and close on one PyBullet client, and the action check the chunk env (envs/chunk.py) reuses.

A subclass provides ``control_step(action) -> success`` (one 30 Hz step), ``_transition(success, render)`` (the
step's return), ``render_static()`` (the third-person picture), ``obs_mode``, ``p`` (its PyBullet client),
``_steps`` (control steps so far) and ``ep_len``.

What it offers a learning library (docs/design.md, "5. The library and an env"): ``tasks``, the names of the tasks it
poses (the ``info["task"]`` of its steps; a post-training ``task_set`` is checked against them),
``training_instructions(task)``, the instructions SFT trains a task with, ``embed_instruction(text)``, the language
embedding its ``lang`` observation holds (to embed recorded instructions), and where the env has a ``layout_obs``
option, ``layout_parts`` and ``task_layout_parts(task)``: what it reports, and what a task depends on.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from envs.language import embed_instruction
from envs.sim import Camera, check_resolution, make_client


class ReplicaEnv(gym.Env):
    # gym.make reads these from the entry point too (make_calvin_env.metadata), so "rgb_array_list" works through
    # Gymnasium's RenderCollection
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}
    reset_options: tuple[str, ...] = ()  # the keys ``reset(options=...)`` takes
    ep_len: int  # control steps before an instruction is truncated
    tasks: tuple[str, ...] = ()  # the tasks this env poses, as its steps' info["task"] names them

    def training_instructions(self, task: str) -> tuple[str, ...]:
        """The instructions ``task`` is trained with (a learner's SFT draws among them)."""
        raise NotImplementedError

    layout_parts: tuple[str, ...] = ()  # the parts its ``layout_obs`` option reports, three numbers each, in order

    def task_layout_parts(self, task: str) -> tuple[str, ...]:
        """The parts of ``layout_parts`` that ``task`` depends on (SFT's ``layout_mixing`` varies the others)."""
        raise NotImplementedError(f"{type(self).__name__} reports no layout parts")

    @staticmethod
    def embed_instruction(text: str) -> np.ndarray:
        """The embedding of ``text`` as ``obs["lang"]`` holds it for an instruction (all-MiniLM-L6-v2, cached)."""
        return embed_instruction(text)

    def step(self, action):
        action = self._check_action(action, self.action_space.shape)
        success = self.control_step(action)
        return self._transition(success, render=self.obs_mode == "rgb")

    def render(self):
        """``rgb_array``: the static camera's picture at ``render_resolution`` (its own camera, not the
        observation's); ``human``: None, PyBullet's window shows the scene as it steps."""
        self._check_open()
        if self.render_mode == "rgb_array":
            return self.render_static(self._render_camera)
        return None

    def _connect(self, render_mode, render_resolution: int, camera: dict):
        """The env's PyBullet client for ``render_mode`` (None, "human": a GUI window, "rgb_array"), checked first so
        that a bad value leaves nothing connected; sets ``self.p`` and the render camera (``camera``: the static
        camera's fov, near and far)."""
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: expected one of {[None, *self.metadata['render_modes']]}")
        render_resolution = check_resolution("render_resolution", render_resolution)
        self.render_mode = render_mode
        self.p = make_client(gui=render_mode == "human")
        self._render_camera = Camera(self.p, render_resolution, camera["fov"], camera["near"], camera["far"])
        return self.p

    def close(self):
        if getattr(self, "p", None) is not None:
            self.p.disconnect()
            self.p = None

    def _check_open(self) -> None:
        """A closed env has no physics left: say so, rather than PyBullet's "Not connected" from deep inside."""
        if getattr(self, "p", None) is None:
            raise RuntimeError(f"this {type(self).__name__} was closed; make a new env to step or reset")

    def _check_action(self, action, shape) -> np.ndarray:
        self._check_open()
        array = np.asarray(action)
        if array.dtype.kind not in "fiu" or array.dtype == np.bool_:
            raise ValueError(f"action dtype {array.dtype} is not numeric; expected float32 of shape {shape}")
        if array.shape != shape:
            raise ValueError(f"action shape {array.shape} does not match the action space shape {shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"action contains NaN or infinite values: {array.tolist()}")
        return array.astype(np.float64)

    def _reset_option(self, options, key: str):
        """``options[key]`` (None when absent) after checking ``options`` is a dict of known keys only."""
        if options is None:
            return None
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = sorted(set(options) - set(self.reset_options))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; expected keys among {list(self.reset_options)}")
        return options.get(key)
