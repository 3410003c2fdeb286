"""The CALVIN replica as a Gymnasium env: one episode is one instruction of a five-instruction chain.

- ``terminated`` with reward 1 when the instruction's oracle fires (checked after every 30 Hz control step,
  against the info taken when the subtask started, as CALVIN's evaluation does); ``truncated`` after 360 control
  steps; reward 0 otherwise.
- ``reset()`` without a seed continues the chain from the current physical state after a success (CALVIN's
  protocol: no reset between subtasks), and otherwise starts the next chain. ``reset(options={"chain": k})``
  starts evaluation chain k of ``envs.make_chains(1000)``. ``validation_seed=S`` swaps those 1000 chains for 1000
  chains of the training generator under seed S (``envs.make_chains(1000, seed=S)``, never one of CALVIN's): the same
  protocol on chains to choose checkpoints and recipes by, so that CALVIN's chains are only reported.
- ``action_chunk=K`` gives the chunk-level env (``envs.chunk.ActionChunkEnv``): one step runs K control steps
  open-loop and renders once.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.chains import Chain, initial_scene_obs, make_chains
from envs.language import LANG_DIM, TRAIN_INSTRUCTIONS, embed_instruction, instruction_for
from envs.replica_env import ReplicaEnv
from envs.robot import ACTION_REFERENCES, Panda
from envs.scene import LAYOUT_PARTS, SLIDER_BLOCK_Z, PlayTable, contacts
from envs.scene_configs import scene_config
from envs.sim import GRIPPER_CAMERA, RENDER_RESOLUTION, STATIC_CAMERA, SUBSTEPS, Camera, check_resolution
from envs.task_parts import task_layout_parts
from envs.tasks import CALVIN_TASKS, is_task_success, validate_tasks

EP_LEN = 360  # control steps per subtask (12 s at 30 Hz), CALVIN's EP_LEN
N_EVAL_CHAINS = 1000
TRAIN_BLOCK = 192  # training chains are drawn in blocks of one chain per start state (~1 s a block)
OBS_MODES = ("rgb", "state")
ACTION_MODES = ("relative", "absolute")
CHAIN_SPLITS = ("train", "eval")
INSTRUCTION_SETS = ("eval", "train")  # what an evaluation chain's subtasks are called: CALVIN's held-out words, or not
RESET_OPTIONS = ("chain",)
# Absolute actions: TCP position inside a box around the table, Euler angles, gripper.
ABS_LOW = np.array([-0.7, -0.8, 0.25, -np.pi, -np.pi, -np.pi, -1.0], dtype=np.float32)
ABS_HIGH = np.array([0.7, 0.4, 1.0, np.pi, np.pi, np.pi, 1.0], dtype=np.float32)


def _choice(name: str, value, allowed) -> str:
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: expected one of {list(allowed)}")
    return value


class CalvinReplicaEnv(ReplicaEnv):
    reset_options, ep_len = RESET_OPTIONS, EP_LEN
    tasks = CALVIN_TASKS  # the 34 subtasks, in CALVIN's task-file order

    def __init__(
        self,
        scene: str = "D",
        obs_mode: str = "rgb",
        static_resolution: int = 64,
        gripper_resolution: int = 64,
        action_mode: str = "relative",
        chains: str = "train",
        render_mode: str | None = None,
        render_resolution: int = RENDER_RESOLUTION,
        instructions: str = "eval",
        action_reference: str = "target",
        layout_obs: bool = False,
        validation_seed: int | None = None,
    ):
        self.cfg = scene_config(scene)
        self.obs_mode = _choice("obs_mode", obs_mode, OBS_MODES)
        self.action_mode = _choice("action_mode", action_mode, ACTION_MODES)
        self.chain_split = _choice("chains", chains, CHAIN_SPLITS)
        # "train": evaluation chains say each subtask with its first training paraphrase instead of CALVIN's held-out
        # instruction; not CALVIN's protocol, a diagnostic of how much a policy loses to unseen wording
        self.eval_instructions = _choice("instructions", instructions, INSTRUCTION_SETS)
        # True: the observation also holds "layout_obs", where the table's parts stand (PlayTable.layout_observation,
        # envs.scene.LAYOUT_PARTS); not CALVIN's observation
        if not isinstance(layout_obs, (bool, np.bool_)):
            raise ValueError(f"layout_obs={layout_obs!r}: expected True or False")
        self.layout_obs = bool(layout_obs)
        if validation_seed is not None and (isinstance(validation_seed, bool) or
                                            not isinstance(validation_seed, (int, np.integer)) or validation_seed < 0):
            raise ValueError(f"validation_seed={validation_seed!r}: expected None or a non-negative int")
        self.validation_seed = None if validation_seed is None else int(validation_seed)
        static_resolution = check_resolution("static_resolution", static_resolution)
        gripper_resolution = check_resolution("gripper_resolution", gripper_resolution)

        self._connect(render_mode, render_resolution, STATIC_CAMERA)
        self.table = PlayTable(self.p, self.cfg)
        # what a relative action is added to: the commanded target (CALVIN's default), the TCP, or the clamped target
        self.robot = Panda(self.p, action_reference=_choice("action_reference", action_reference, ACTION_REFERENCES))
        self._base_state = self.p.saveState()
        self.static_camera = Camera(self.p, static_resolution, STATIC_CAMERA["fov"], STATIC_CAMERA["near"],
                                    STATIC_CAMERA["far"])
        self.gripper_camera = Camera(self.p, gripper_resolution, **GRIPPER_CAMERA)

        obs = {
            "robot_obs": spaces.Box(-np.inf, np.inf, (15,), np.float32),
            "scene_obs": spaces.Box(-np.inf, np.inf, (24,), np.float32),
            "lang": spaces.Box(-1.0, 1.0, (LANG_DIM,), np.float32),
        }
        if self.obs_mode == "rgb":
            obs["rgb_static"] = spaces.Box(0, 255, (static_resolution, static_resolution, 3), np.uint8)
            obs["rgb_gripper"] = spaces.Box(0, 255, (gripper_resolution, gripper_resolution, 3), np.uint8)
        if self.layout_obs:
            obs["layout_obs"] = spaces.Box(-np.inf, np.inf, (3 * len(LAYOUT_PARTS),), np.float32)
        self.observation_space = spaces.Dict(obs)
        if self.action_mode == "relative":
            self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        else:
            self.action_space = spaces.Box(ABS_LOW, ABS_HIGH, dtype=np.float32)

        self._eval_chains = None
        self._train_chains, self._train_seed, self._train_pos = None, None, 0
        self.chain = None
        self.chain_id = None
        self.subtask_index = 0
        self.instruction = ""
        self._lang = np.zeros(LANG_DIM, np.float32)
        self._start_info = None
        self._steps = 0
        self._last_success = False

    @property
    def action_reference(self) -> str:
        """What a relative action is added to (envs.robot.ACTION_REFERENCES)."""
        return self.robot.action_reference

    # --- chains ------------------------------------------------------------------------------------------------
    @property
    def eval_chains(self):
        if self._eval_chains is None:
            self._eval_chains = make_chains(N_EVAL_CHAINS, seed=self.validation_seed)
        return self._eval_chains

    def _next_train_chain(self):
        if self._train_chains is None or self._train_pos >= len(self._train_chains):
            if self._train_seed is None:
                self._train_seed = int(self.np_random.integers(2**31 - 1))
            else:
                self._train_seed += 1
            self._train_chains, self._train_pos = make_chains(TRAIN_BLOCK, seed=self._train_seed), 0
        chain = self._train_chains[self._train_pos]
        self._train_pos += 1
        return chain

    def training_instructions(self, task: str) -> tuple[str, ...]:
        """The twelve training paraphrases of a CALVIN task (envs/language.py)."""
        (task,) = validate_tasks([task])
        return tuple(TRAIN_INSTRUCTIONS[task])

    layout_parts = LAYOUT_PARTS  # what layout_obs holds, three numbers each, in this order

    def task_layout_parts(self, task: str) -> tuple[str, ...]:
        """The layout parts a task's skill depends on (envs/task_parts.py)."""
        return task_layout_parts(task)

    @property
    def task(self) -> str:
        return self.chain.tasks[self.subtask_index]

    # --- gymnasium API -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._check_open()
        chain_k = self._check_options(options)
        super().reset(seed=seed)
        if seed is not None:
            self._train_chains, self._train_seed = None, int(self.np_random.integers(2**31 - 1))
        continue_chain = (
            chain_k is None and seed is None and self.chain is not None and self._last_success
            and self.subtask_index + 1 < len(self.chain.tasks)
        )
        if continue_chain:
            self.subtask_index += 1
        else:
            if chain_k is not None:
                self.chain, self.chain_id, split = self.eval_chains[chain_k], chain_k, "eval"
            elif self.chain_split == "eval":
                self.chain_id = 0 if self.chain_id is None else (self.chain_id + 1) % N_EVAL_CHAINS
                self.chain, split = self.eval_chains[self.chain_id], "eval"
            else:
                self.chain, split = self._next_train_chain(), "train"
                self.chain_id = self.chain.index
            self._split = split
            self.subtask_index = 0
            self._set_physical_state(self.chain.initial_state)
        rng = self.np_random if self._split == "train" else None
        words = "train" if self._split == "eval" and self.eval_instructions == "train" else self._split
        self.instruction = instruction_for(self.task, split=words, rng=rng)
        self._lang = embed_instruction(self.instruction)
        self._start_info = self.get_info()
        self._steps, self._last_success = 0, False
        return self._observation(render=self.obs_mode == "rgb"), self._step_info()

    def start_task(self, task: str, instruction: str | None = None):
        """Make ``task`` the active instruction from the current physical state, without a reset.

        For play-style data collection (chaining subtasks freely) and single-task use. Returns ``(obs, info)``
        like ``reset``; the next ``reset()`` starts a new chain.
        """
        (task,) = validate_tasks([task])
        if self.chain is None:
            raise RuntimeError("call reset() before start_task()")
        self.chain = Chain(initial_state=dict(self.chain.initial_state), tasks=(task,), index=-1)
        self.chain_id, self.subtask_index, self._split = -1, 0, "train"
        self.instruction = instruction or instruction_for(task, split="train", rng=self.np_random)
        self._lang = embed_instruction(self.instruction)
        self._start_info = self.get_info()
        self._steps, self._last_success = 0, False
        return self._observation(render=self.obs_mode == "rgb"), self._step_info()

    # --- internals shared with the chunk env -------------------------------------------------------------------
    def control_step(self, action: np.ndarray) -> bool:
        """One 30 Hz step: the action, 8 physics substeps, the lights, then the active subtask's oracle."""
        if self.chain is None:
            raise RuntimeError("call reset() before step()")
        if self.action_mode == "relative":
            self.robot.apply_relative_action(np.clip(action, -1.0, 1.0))
        else:
            action = np.clip(action, ABS_LOW, ABS_HIGH)
            self.robot.apply_absolute_action(action[:3], action[3:6], action[6])
        for _ in range(SUBSTEPS):
            self.p.stepSimulation()
        self.table.update_lights()
        self._steps += 1
        self._last_success = is_task_success(self.task, self._start_info, self.get_info())
        return self._last_success

    def _transition(self, success: bool, render: bool):
        truncated = not success and self._steps >= self.ep_len
        obs = self._observation(render=render)
        return obs, float(success), bool(success), bool(truncated), self._step_info()

    def _check_options(self, options) -> int | None:
        k = self._reset_option(options, "chain")
        if k is None:
            return None
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < N_EVAL_CHAINS:
            raise ValueError(f"options['chain']={k!r}: expected an int in [0, {N_EVAL_CHAINS - 1}]")
        return int(k)

    def _set_physical_state(self, symbolic_state) -> None:
        slots = {side: (self.cfg.compartment_center(side), 0.0924, SLIDER_BLOCK_Z)
                 for side in ("slider_left", "slider_right")}
        robot_obs, scene_obs = initial_scene_obs(dict(symbolic_state), slider_slots=slots)
        if symbolic_state["slider"] == "left":  # CALVIN's 0.28 is scene D's full travel; other scenes differ
            scene_obs[0] = self.cfg.slide_max
        self.set_state(robot_obs, scene_obs)

    def set_state(self, robot_obs: np.ndarray | None = None, scene_obs: np.ndarray | None = None) -> None:
        """Put the robot (CALVIN robot_obs, 15) and the scene (scene_obs, 24) in a given physical state.

        ``None`` keeps that part as it is. Contacts are recomputed, so ``get_info()`` reads the new state at once.
        """
        if robot_obs is not None and np.shape(robot_obs) != (15,):
            raise ValueError(f"robot_obs must have shape (15,), got {np.shape(robot_obs)}")
        if scene_obs is not None and np.shape(scene_obs) != (24,):
            raise ValueError(f"scene_obs must have shape (24,), got {np.shape(scene_obs)}")
        if robot_obs is not None and scene_obs is not None:
            self.p.restoreState(self._base_state)
            # restoreState keeps contact manifolds of pairs that still overlap; parting the blocks from everything
            # for one collision pass drops them, so an episode does not depend on the one before it.
            for k, uid in enumerate(self.table.blocks.values()):
                self.p.resetBasePositionAndOrientation(uid, (5.0 + k, 5.0, 5.0), (0, 0, 0, 1))
            self.p.performCollisionDetection()
        if scene_obs is not None:
            self.table.reset(np.asarray(scene_obs, dtype=np.float64))
        if robot_obs is not None:
            self.robot.reset(np.asarray(robot_obs, dtype=np.float64))
        self.p.performCollisionDetection()

    def get_info(self) -> dict:
        """CALVIN's info: robot_info and scene_info, what the task oracles compare."""
        return {
            "robot_info": {"uid": self.robot.uid, "contacts": contacts(self.p, self.robot.uid)},
            "scene_info": self.table.info(),
        }

    def _step_info(self) -> dict:
        return {
            "task": self.task, "instruction": self.instruction, "chain_id": self.chain_id,
            "chain_split": self._split, "subtask_index": self.subtask_index, "is_success": self._last_success,
            "steps": self._steps,
        }

    def render_static(self, camera: Camera | None = None) -> np.ndarray:
        return render_static(camera or self.static_camera, STATIC_CAMERA)

    def _observation(self, render: bool) -> dict:
        return observation(self, self.table, render)


def render_static(camera, pose: dict) -> np.ndarray:
    return camera.render(pose["eye"], pose["target"], pose["up"])


def observation(env, scene, render: bool) -> dict:
    """The replica's observation, shared by every env built like it: ``robot_obs`` from ``env.robot``, ``scene_obs``
    from ``scene``, ``lang``, and with ``render`` the static (``env.render_static()``) and the wrist camera; with the
    env's ``layout_obs`` also ``layout_obs`` from ``scene.layout_observation()``."""
    obs = {
        "robot_obs": env.robot.observation().astype(np.float32),
        "scene_obs": scene.observation().astype(np.float32),
        "lang": env._lang.copy(),
    }
    if getattr(env, "layout_obs", False):  # CalvinReplicaEnv's opt-in; the real-robot envs have none
        obs["layout_obs"] = scene.layout_observation().astype(np.float32)
    if render:
        obs["rgb_static"] = env.render_static()
        obs["rgb_gripper"] = env.gripper_camera.render(*env.robot.gripper_camera_pose())
    return obs


def make_calvin_env(action_chunk: int | None = None, action_history: int = 0, **kwargs) -> gym.Env:
    """Entry point of ``CalvinReplica-{A,B,C,D}-v0``: the 7-D env, or the chunk env when ``action_chunk`` is set;
    ``action_history`` > 0 adds the last actions executed to the observation (``envs.chunk.ActionHistory``)."""
    from envs.chunk import with_action_chunk

    return with_action_chunk(CalvinReplicaEnv(**kwargs), action_chunk, action_history)


make_calvin_env.metadata = CalvinReplicaEnv.metadata  # what gym.make reads of an entry point (render modes)
