"""State builders shared by the scripted-expert tests (tests/envs/experts/test_experts_*.py): envs, evaluation chains, start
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
ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"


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
    """A saved, untrained VLAPolicy for scene D's chunk env as ``zoo_configs/tempo.yml`` makes it (the committed
    base's env: its observations and action reference), small enough for end-to-end runs in seconds."""
    import gymnasium as gym
    import torch as th
    import yaml

    from tempo_sb3 import VLAPolicy

    env_kwargs = yaml.safe_load((ROOT / "zoo_configs" / "tempo.yml").read_text())["CalvinReplica-D-v0"]["env_kwargs"]
    env = gym.make("CalvinReplica-D-v0", **env_kwargs)
    th.manual_seed(0)
    reference = env_kwargs.get("action_reference", "target")
    policy = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8,
                       backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8),
                       env_options={"action_reference": reference} if reference != "target" else None)
    env.close()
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


# ================================================================================================================
# Appended: hand-built oracle infos (no simulator), shared by tests/envs/test_tasks_table.py and tests/envs/test_oracles.py
# ================================================================================================================

from scipy.spatial.transform import Rotation  # noqa: E402

ROBOT, RED, BLUE, PINK, TABLE = 1, 2, 3, 4, 5
BASE, PLANK, DRAWER = -1, 3, 7          # table link indices (base_link is always -1)
FINGER_L, FINGER_R = 10, 11              # robot link indices
UID = {"block_red": RED, "block_blue": BLUE, "block_pink": PINK}
TOP = (TABLE, BASE)



def yaw_quat(deg: float, x_deg: float = 0.0, y_deg: float = 0.0) -> np.ndarray:
    """World quaternion (x, y, z, w) from extrinsic xyz Euler angles in degrees."""
    return Rotation.from_euler("xyz", [x_deg, y_deg, deg], degrees=True).as_quat()


def make_info(**changes) -> dict:
    """A resting scene: three blocks on the table top, everything off/closed.

    Keyword arguments: block names (``block_red=dict(pos=..., orn=..., contacts=...,
    lin_vel=..., ang_vel=...)``, partial), ``robot_contacts``, ``slide``,
    ``drawer``, ``led``, ``lightbulb``.
    """
    blocks = {}
    for i, (name, uid) in enumerate(UID.items()):
        blocks[name] = {
            "uid": uid,
            "current_pos": np.array([-0.1 + 0.1 * i, -0.1, 0.46]),
            "current_orn": yaw_quat(90.0),
            "current_lin_vel": np.zeros(3),
            "current_ang_vel": np.zeros(3),
            "contacts": {TOP},
        }
    keymap = {"pos": "current_pos", "orn": "current_orn", "lin_vel": "current_lin_vel",
              "ang_vel": "current_ang_vel", "contacts": "contacts"}
    for name in UID:
        for k, v in changes.pop(name, {}).items():
            blocks[name][keymap[k]] = np.asarray(v, float) if k != "contacts" else set(v)
    info = {
        "robot_info": {"uid": ROBOT, "contacts": set(changes.pop("robot_contacts", set()))},
        "scene_info": {
            "fixed_objects": {"table": {"uid": TABLE, "links": {
                "base_link": BASE, "plank_link": PLANK, "drawer_link": DRAWER,
                "slide_link": 2, "button_link": 5, "switch_link": 6}}},
            "movable_objects": blocks,
            "doors": {"base__slide": {"current_state": changes.pop("slide", 0.0)},
                      "base__drawer": {"current_state": changes.pop("drawer", 0.0)}},
            "buttons": {"base__button": {"joint_state": 0.0}},
            "switches": {"base__switch": {"joint_state": 0.0}},
            "lights": {"lightbulb": {"logical_state": changes.pop("lightbulb", 0)},
                       "led": {"logical_state": changes.pop("led", 0)}},
        },
    }
    assert not changes, f"unknown builder keys {sorted(changes)}"
    return info



# ================================================================================================================
# Appended: CALVIN states set directly in the simulator for the oracles, and the "fires only this task / nothing"
# check, shared by tests/envs/test_oracles_sim.py and tests/envs/test_oracles_sim_doors_lights.py. Those modules use the
# ``make_env`` fixture above. ``scene_obs`` and ``BLOCKS`` above are the experts' ones, hence the names here.
# ================================================================================================================

import math  # noqa: E402

from envs.scene import PLANK_TOP, TABLE_TOP  # noqa: E402
from envs.tasks import completed_tasks, is_task_success  # noqa: E402

HOME = np.asarray(EVAL_ROBOT_OBS, dtype=np.float64)
BLOCK_NAMES = ("block_red", "block_blue", "block_pink")
EPS = 1e-5  # how far a resting block is put into its support
SETTLE_STEPS = 40  # 1/6 s of physics at 240 Hz
HALF = 0.02  # every block is 4 cm high and 4 cm across its narrow side
DOWN_YAW = math.pi / 2  # block yaw (and the gripper's) in the table states: the long side along world y
# The doors-and-lights family (tests/envs/test_oracles_sim_doors_lights.py); every other task moves a block
# (tests/envs/test_oracles_sim.py).
DOOR_LIGHT_PREFIXES = ("move_slider_", "open_", "close_", "turn_")


def on_table(env, xy, yaw=DOWN_YAW) -> np.ndarray:
    return np.array([xy[0], xy[1], TABLE_TOP + HALF - EPS, 0.0, 0.0, yaw])


def in_slot(env, side: str, yaw=DOWN_YAW) -> np.ndarray:
    return np.array([env.cfg.compartment_center(side), SLOT_Y, PLANK_TOP + HALF - EPS, 0.0, 0.0, yaw])


def oracle_scene_obs(env, poses: dict, slide=0.0, drawer=0.0, button=0.0, switch=0.0, bulb=0, led=0) -> np.ndarray:
    """CALVIN scene_obs; blocks not in ``poses`` are parked in free cabinet compartments or at the table's end."""
    _, hi = env.cfg.spawn_x["table"]
    parking = [in_slot(env, "slider_left"), in_slot(env, "slider_right"), on_table(env, (hi, -0.15))]
    taken = [np.asarray(p) for p in poses.values()]
    free = [p for p in parking if all(np.linalg.norm(p[:2] - t[:2]) > 0.12 for t in taken)]
    obs = np.zeros(24)
    obs[:6] = slide, drawer, button, switch, bulb, led
    for k, name in enumerate(BLOCK_NAMES):
        obs[6 + 6 * k: 12 + 6 * k] = poses[name] if name in poses else free.pop(0)
    return obs


def settle(env, steps: int = SETTLE_STEPS) -> None:
    for _ in range(steps):
        env.p.stepSimulation()
    env.p.performCollisionDetection()


def put(env, scene: np.ndarray, robot_obs: np.ndarray | None = HOME, steps: int = SETTLE_STEPS) -> dict:
    """Set the whole state (robot at home), let it settle, return get_info()."""
    env.set_state(robot_obs, scene)
    if steps:
        settle(env, steps)
    return env.get_info()


def check_oracles(task: str, start: dict, end: dict, fires: bool) -> None:
    done = completed_tasks(start, end)
    if fires:
        assert is_task_success(task, start, end)
        assert done == {task}, f"{task}: expected only it to fire, got {sorted(done)}"
    else:
        assert not is_task_success(task, start, end)
        assert done == set(), f"{task} (just short): expected nothing to fire, got {sorted(done)}"
