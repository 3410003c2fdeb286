"""Scripted experts for the articulated parts (drawer, sliding door, button/LED, switch/bulb) solve their tasks.

Each case starts an evaluation chain whose first task is the skill's task and runs the expert through the env's
7-D relative action interface; it must succeed well inside CALVIN's 360 steps. Further cases: the expert recovers
from noise injected into its actions, starts from the hand left inside the sliding cabinet, leaves the achieved
state in place after it ends, and never writes simulator state.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import find_chain, run_expert

from envs.experts import ScriptedExpert
from envs.experts.articulated import SKILLS, tilted_euler
from envs.experts.motion import OPEN, track

TASKS = ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right",
         "turn_on_led", "turn_off_led", "turn_on_lightbulb", "turn_off_lightbulb")
MAX_STEPS = 150  # the skills take 16-80 steps; CALVIN allows 360
# Scene D: every task; A, B, C: four each, together covering every task in every other scene's geometry.
CASES = [("D", t) for t in TASKS] + [
    ("A", "close_drawer"), ("A", "move_slider_left"), ("A", "turn_on_led"), ("A", "turn_off_lightbulb"),
    ("B", "open_drawer"), ("B", "move_slider_right"), ("B", "turn_off_led"), ("B", "turn_on_lightbulb"),
    ("C", "open_drawer"), ("C", "move_slider_left"), ("C", "turn_on_lightbulb"), ("C", "turn_off_lightbulb"),
]


def test_every_articulated_task_has_a_skill():
    assert set(TASKS) <= set(SKILLS)


@pytest.mark.parametrize("scene,task", CASES)
def test_skill_solves_the_first_task_of_an_eval_chain(make_env, chains, scene, task):
    env = make_env(scene)
    env.reset(options={"chain": find_chain(chains, task)})
    assert env.task == task
    success, steps = run_expert(env, max_steps=MAX_STEPS)
    assert success, f"{task} in scene {scene} failed within {MAX_STEPS} steps"


@pytest.mark.parametrize("task", ["open_drawer", "move_slider_right", "turn_on_lightbulb", "turn_off_lightbulb"])
def test_skill_recovers_from_action_noise(make_env, chains, task):
    # Noise of 0.3 action units (6 mm, 0.015 rad a step) on every arm dimension, as a demo recorder might inject.
    env = make_env("D")
    env.reset(options={"chain": find_chain(chains, task, skip=1)})
    success, _ = run_expert(env, max_steps=250, noise=0.3, rng=np.random.default_rng(1))
    assert success


@pytest.mark.parametrize("task", ["turn_on_lightbulb", "move_slider_left"])
def test_skill_starts_with_the_hand_inside_the_sliding_cabinet(make_env, chains, task):
    # Where place_in_slider leaves the hand: low in the open compartment, under the cabinet roof.
    env = make_env("D")
    env.reset(options={"chain": find_chain(chains, task)})
    side = "slider_left" if env.table.observation()[0] < 0.1 else "slider_right"  # the open compartment
    inside = (env.cfg.compartment_center(side), 0.06, 0.50)  # 3 cm behind the cabinet's front, under its roof
    for goal in ((inside[0], -0.05, 0.55), inside):
        for action in track(env, goal, tilted_euler(1.5, 0.6), OPEN, tolerance=0.005, max_steps=60, patience=2):
            env.control_step(action)
    assert env.robot.tcp_pose()[0][1] > 0.05, "set-up: the hand did not get into the cabinet"
    env.start_task(task)
    success, _ = run_expert(env, max_steps=MAX_STEPS)
    assert success


@pytest.mark.parametrize("task", ["turn_on_lightbulb", "move_slider_left", "open_drawer"])
def test_achieved_state_holds_after_the_skill_has_finished(make_env, chains, task):
    env = make_env("D")
    env.reset(options={"chain": find_chain(chains, task)})
    expert = ScriptedExpert(env)
    assert run_expert(env, expert, max_steps=MAX_STEPS)[0]
    for _ in range(60):  # the rest of the skill (release, retreat), then holding still
        env.control_step(expert(None))
    assert env._last_success, f"{task}: the oracle no longer holds once the hand has let go"


def test_skills_never_write_simulator_state(make_env, chains, monkeypatch):
    env = make_env("D")

    def forbidden(*args, **kwargs):
        raise AssertionError("a skill wrote simulator state")

    for task in ("close_drawer", "move_slider_left", "turn_off_led", "turn_on_lightbulb"):
        env.reset(options={"chain": find_chain(chains, task, skip=2)})
        with monkeypatch.context() as m:
            for name in ("resetJointState", "resetBasePositionAndOrientation", "resetBaseVelocity", "changeDynamics",
                         "createConstraint", "applyExternalForce", "restoreState"):
                m.setattr(env.p, name, forbidden, raising=False)
            assert run_expert(env, max_steps=MAX_STEPS)[0]
