"""State builders shared by the scripted-expert tests (tests/test_experts_*.py): envs, evaluation chains, start
states set through ``set_state`` (test set-up writes the state; the expert only acts), and running the expert on the
current subtask until its oracle fires. Also ``load_experiment``, for the tests of experiments/ scripts."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

import envs
from envs.calvin import CalvinReplicaEnv
from envs.chains import EVAL_ROBOT_OBS
from envs.experts import ScriptedExpert
from envs.scene import BLOCK_Z, SLIDER_BLOCK_Z
from envs.scene_configs import BLOCKS

EP_LEN = 360  # CALVIN's control steps per subtask
EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def load_experiment(name: str):
    """``experiments/NAME.py`` as a module (the folder holds scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
SLOT_Y = 0.0924  # y of CALVIN's slider slots


@pytest.fixture(scope="session")
def chains():
    """The evaluation chains (``reset(options={"chain": k})`` starts chain k)."""
    return envs.make_chains(1000)


@pytest.fixture(scope="session")
def recording(tmp_path_factory):
    """A small real recording (2 play episodes of 2 subtasks in scene D, 32x32 cameras), shared by SFT and RL."""
    from envs import demos

    out = tmp_path_factory.mktemp("demos")
    demos.record(out, ["D"], episodes=2, seed=3, noise=1.0, static_resolution=32, gripper_resolution=32,
                 subtasks_per_episode=2, progress=False)
    return out


@pytest.fixture()
def tiny_sft_policy(tmp_path):
    """A saved, untrained VLAPolicy for the state chunk env, small enough for end-to-end runs in seconds."""
    import gymnasium as gym
    import torch as th

    from tempo_sb3 import VLAPolicy

    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)
    th.manual_seed(0)
    policy = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8,
                       backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8))
    policy.save(str(tmp_path / "sft.pt"))
    return tmp_path / "sft.pt"


@pytest.fixture(scope="module")
def make_env():
    """``make_env(scene)``: one 7-D env with state observations per scene for the module, closed at its end."""
    made: dict[str, CalvinReplicaEnv] = {}

    def make(scene: str) -> CalvinReplicaEnv:
        if scene not in made:
            made[scene] = CalvinReplicaEnv(scene=scene, obs_mode="state")
        return made[scene]

    yield make
    for env in made.values():
        env.close()


def find_chain(chains, *tasks: str | Callable[[str], bool], skip: int = 0) -> int:
    """Index of the (``skip`` + 1)-th evaluation chain whose first tasks match ``tasks`` (names, or predicates)."""
    def matches(chain) -> bool:
        return all(t(name) if callable(t) else t == name for t, name in zip(tasks, chain.tasks))

    found = [k for k, chain in enumerate(chains) if matches(chain)]
    assert len(found) > skip, f"fewer than {skip + 1} evaluation chains start with {tasks}"
    return found[skip]


def run_expert(env, expert: ScriptedExpert | None = None, max_steps: int = EP_LEN, noise: float = 0.0,
               rng: np.random.Generator | None = None) -> tuple[bool, int]:
    """Run the expert (a new one by default) on the env's current subtask, optionally with Gaussian noise of std
    ``noise`` on its 6 arm dims; returns (the oracle fired, steps taken)."""
    expert = ScriptedExpert(env) if expert is None else expert
    expert.reset()
    for t in range(max_steps):
        action = expert(None)
        if noise:
            action = np.clip(action + np.r_[rng.normal(0, noise, 6), 0], -1, 1).astype(np.float32)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated:
            return True, t + 1
        if truncated:
            break
    return False, t + 1


def scene_obs(env, poses: dict, drawer: float = 0.0, slider: float = 0.0) -> np.ndarray:
    """CALVIN's scene_obs with the blocks at ``poses`` (colour -> x, y, z, roll, pitch, yaw); the other blocks go
    into the cabinet's slots, the left compartment first."""
    obs = np.zeros(24)
    obs[0], obs[1] = slider, drawer
    slots = iter(("slider_left", "slider_right"))
    for i, color in enumerate(BLOCKS):
        pose = poses[color] if color in poses else (
            env.cfg.compartment_center(next(slots)), SLOT_Y, SLIDER_BLOCK_Z, 0, 0, np.pi / 2)
        obs[6 + 6 * i: 12 + 6 * i] = pose
    return obs


def set_scene(env, poses: dict, drawer: float = 0.0, slider: float = 0.0, settle: int = 0) -> None:
    """Start from the evaluation robot pose with the scene of ``scene_obs`` (then ``settle`` physics steps, for
    blocks set down onto each other); the caller then starts a subtask with ``env.start_task``."""
    env.reset(options={"chain": 0})
    env.set_state(np.asarray(EVAL_ROBOT_OBS, dtype=float), scene_obs(env, poses, drawer, slider))
    for _ in range(settle):
        env.p.stepSimulation()
    env.p.performCollisionDetection()


__all__ = ["BLOCK_Z", "EP_LEN", "SLIDER_BLOCK_Z", "SLOT_Y", "find_chain", "run_expert", "scene_obs", "set_scene"]
