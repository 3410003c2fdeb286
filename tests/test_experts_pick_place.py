"""The grasping experts (envs/experts/pick_place.py) solve their tasks in every scene.

Per scene: a lift from the table followed, in the same evaluation chain, by stack_block and by place_in_drawer
(the tasks that need a held block never come first); a lift from the drawer and an unstack from set_state start
states (test set-up writes the state; the expert only acts).
"""

from __future__ import annotations

import numpy as np
import pytest

import envs
from envs.calvin import CalvinReplicaEnv
from envs.chains import EVAL_ROBOT_OBS
from envs.experts import ScriptedExpert
from envs.experts.pick_place import stacked_pair

SCENES = ("A", "B", "C", "D")
COLORS = ("red", "blue", "pink")
MAX_STEPS = 360


@pytest.fixture(scope="module")
def chains():
    return envs.make_chains(1000)


@pytest.fixture(scope="module")
def make_env():
    made = {}

    def get(scene: str) -> CalvinReplicaEnv:
        if scene not in made:
            made[scene] = CalvinReplicaEnv(scene=scene, obs_mode="state")
        return made[scene]

    yield get
    for env in made.values():
        env.close()


def run_expert(env: CalvinReplicaEnv) -> tuple[bool, int]:
    expert = ScriptedExpert(env)
    expert.reset()
    for t in range(MAX_STEPS):
        _, _, terminated, _, _ = env.step(expert(None))
        if terminated:
            return True, t + 1
    return False, MAX_STEPS


def first_chain(chains, second: str) -> int:
    """The first evaluation chain that starts with a lift from the table followed by ``second``."""
    return next(k for k, c in enumerate(chains)
                if c.tasks[0].startswith("lift_") and c.tasks[0].endswith("_table") and c.tasks[1] == second)


def settle(env, steps: int = 40) -> None:
    for _ in range(steps):
        env.p.stepSimulation()
    env.p.performCollisionDetection()


def scene_with(env, poses: dict, drawer: float) -> np.ndarray:
    """scene_obs with the given block poses; the other blocks go into the two cabinet compartments."""
    obs = np.zeros(24)
    obs[1] = drawer
    slots = iter(("slider_left", "slider_right"))
    for k, color in enumerate(COLORS):
        if color in poses:
            obs[6 + 6 * k: 12 + 6 * k] = poses[color]
        else:
            obs[6 + 6 * k: 12 + 6 * k] = (env.cfg.compartment_center(next(slots)), 0.0924, 0.461 - 1e-5, 0, 0,
                                          np.pi / 2)
    return obs


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("second", ["stack_block", "place_in_drawer"])
def test_lift_then_release_in_a_chain(make_env, chains, scene, second):
    env = make_env(scene)
    k = first_chain(chains, second)
    env.reset(options={"chain": k})
    for task in chains[k].tasks[:2]:
        assert env.task == task
        ok, steps = run_expert(env)
        assert ok, f"chain {k} scene {scene}: {task} failed ({steps} steps)"
        assert steps <= 150, f"{task} took {steps} steps"
        env.reset()  # continue the chain from the state the expert left


@pytest.mark.parametrize("scene", SCENES)
def test_lift_from_drawer(make_env, scene):
    env = make_env(scene)
    env.reset(options={"chain": 0})
    color = COLORS[SCENES.index(scene) % 3]
    # Lying in the open drawer's exposed part, turned, near the table top's edge.
    pose = (env.cfg.drawer_x + 0.06, -0.235, 0.32, 0, 0, np.pi / 2 + 0.3)
    env.set_state(np.array(EVAL_ROBOT_OBS), scene_with(env, {color: pose}, drawer=0.2))
    settle(env)
    env.start_task(f"lift_{color}_block_drawer")
    ok, steps = run_expert(env)
    assert ok and steps <= 150, (ok, steps)


@pytest.mark.parametrize("scene", SCENES)
def test_unstack(make_env, scene):
    env = make_env(scene)
    env.reset(options={"chain": 0})
    lo, hi = env.cfg.spawn_x["table"]
    x = (lo + hi) / 2
    top, bottom = COLORS[SCENES.index(scene) % 3], COLORS[(SCENES.index(scene) + 1) % 3]
    poses = {bottom: (x, -0.1, 0.46 - 1e-5, 0, 0, 1.4), top: (x + 0.005, -0.095, 0.50 - 2e-5, 0, 0, 1.7)}
    env.set_state(np.array(EVAL_ROBOT_OBS), scene_with(env, poses, drawer=0.0))
    settle(env)
    assert stacked_pair(env) == (top, bottom)
    env.start_task("unstack_block")
    ok, steps = run_expert(env)
    assert ok and steps <= 150, (ok, steps)
