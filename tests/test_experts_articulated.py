"""Scripted experts for the articulated parts (drawer, sliding door, button/LED, switch/bulb) solve their tasks.

Each case starts an evaluation chain whose first task is the skill's task and runs the expert through the env's
7-D relative action interface; it must succeed well inside CALVIN's 360 steps. Further cases: the expert recovers
from noise injected into its actions, starts from the hand left inside the sliding cabinet, leaves the achieved
state in place after it ends, and never writes simulator state.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs.experts import ScriptedExpert
from envs.experts.articulated import SKILLS, reach, tilted_euler

TASKS = ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right",
         "turn_on_led", "turn_off_led", "turn_on_lightbulb", "turn_off_lightbulb")
MAX_STEPS = 150  # the skills take 16-80 steps; CALVIN allows 360
# Scene D: every task; A, B, C: four each, together covering every task in every other scene's geometry.
CASES = [("D", t) for t in TASKS] + [
    ("A", "close_drawer"), ("A", "move_slider_left"), ("A", "turn_on_led"), ("A", "turn_off_lightbulb"),
    ("B", "open_drawer"), ("B", "move_slider_right"), ("B", "turn_off_led"), ("B", "turn_on_lightbulb"),
    ("C", "open_drawer"), ("C", "move_slider_left"), ("C", "turn_on_lightbulb"), ("C", "turn_off_lightbulb"),
]


@pytest.fixture(scope="module")
def make_env():
    """One state-observation env per scene for the whole module, closed at the end."""
    made = {}

    def make(scene: str):
        if scene not in made:
            made[scene] = gym.make(f"CalvinReplica-{scene}-v0", obs_mode="state")
        return made[scene]

    yield make
    for env in made.values():
        env.close()


def first_chain(task: str, skip: int = 0) -> int:
    ks = [k for k, chain in enumerate(envs.make_chains(1000)) if chain.tasks[0] == task]
    return ks[skip]


def run_expert(env, expert, steps=MAX_STEPS, noise=0.0, rng=None):
    """Step the expert (optionally with Gaussian noise on its 6 arm dims); returns (success, steps taken)."""
    obs = env.unwrapped._observation(render=False)
    for t in range(steps):
        action = expert(obs)
        if noise:
            action = np.clip(action + np.r_[rng.normal(0, noise, 6), 0], -1, 1).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated:
            return True, t + 1
        if truncated:
            break
    return False, steps


def test_every_articulated_task_has_a_skill():
    assert set(TASKS) <= set(SKILLS)


@pytest.mark.parametrize("scene,task", CASES)
def test_skill_solves_the_first_task_of_an_eval_chain(make_env, scene, task):
    env = make_env(scene)
    env.reset(options={"chain": first_chain(task)})
    assert env.unwrapped.task == task
    expert = ScriptedExpert(env)
    expert.reset()
    success, steps = run_expert(env, expert)
    assert success, f"{task} in scene {scene} failed within {MAX_STEPS} steps"


@pytest.mark.parametrize("task", ["open_drawer", "move_slider_right", "turn_on_lightbulb", "turn_off_lightbulb"])
def test_skill_recovers_from_action_noise(make_env, task):
    # Noise of 0.3 action units (6 mm, 0.015 rad a step) on every arm dimension, as a demo recorder might inject.
    env = make_env("D")
    env.reset(options={"chain": first_chain(task, skip=1)})
    expert = ScriptedExpert(env)
    expert.reset()
    success, _ = run_expert(env, expert, steps=250, noise=0.3, rng=np.random.default_rng(1))
    assert success


@pytest.mark.parametrize("task", ["turn_on_lightbulb", "move_slider_left"])
def test_skill_starts_with_the_hand_inside_the_sliding_cabinet(make_env, task):
    # Where place_in_slider leaves the hand: low in the open compartment, under the cabinet roof.
    env = make_env("D")
    env.reset(options={"chain": first_chain(task)})
    e = env.unwrapped
    side = "slider_left" if e.table.observation()[0] < 0.1 else "slider_right"  # the open compartment
    inside = (e.cfg.compartment_center(side), 0.06, 0.50)  # 3 cm behind the cabinet's front, under its roof
    for action in reach(e, (inside[0], -0.05, 0.55), tilted_euler(1.5, 0.6), 1.0, max_steps=60):
        e.control_step(action)
    for action in reach(e, inside, tilted_euler(1.5, 0.6), 1.0, max_steps=60):
        e.control_step(action)
    assert e.robot.tcp_pose()[0][1] > 0.05, "set-up: the hand did not get into the cabinet"
    e.start_task(task)
    expert = ScriptedExpert(env)
    expert.reset()
    success, _ = run_expert(env, expert)
    assert success


@pytest.mark.parametrize("task", ["turn_on_lightbulb", "move_slider_left", "open_drawer"])
def test_achieved_state_holds_after_the_skill_has_finished(make_env, task):
    env = make_env("D")
    env.reset(options={"chain": first_chain(task)})
    e = env.unwrapped
    expert = ScriptedExpert(env)
    expert.reset()
    assert run_expert(env, expert)[0]
    for _ in range(60):  # the rest of the skill (release, retreat), then holding still
        e.control_step(expert(None))
    assert e._last_success, f"{task}: the oracle no longer holds once the hand has let go"


def test_skills_never_write_simulator_state(make_env, monkeypatch):
    env = make_env("D")
    e = env.unwrapped

    def forbidden(*args, **kwargs):
        raise AssertionError("a skill wrote simulator state")

    for task in ("close_drawer", "move_slider_left", "turn_off_led", "turn_on_lightbulb"):
        env.reset(options={"chain": first_chain(task, skip=2)})
        expert = ScriptedExpert(env)
        expert.reset()
        with monkeypatch.context() as m:
            for name in ("resetJointState", "resetBasePositionAndOrientation", "resetBaseVelocity", "changeDynamics",
                         "createConstraint", "applyExternalForce", "restoreState"):
                m.setattr(e.p, name, forbidden, raising=False)
            assert run_expert(env, expert)[0]
