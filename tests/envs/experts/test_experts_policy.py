"""The expert's prelude (envs/experts/policy.py, ``motion.rise_clear``): before a skill that does not need the held
block, the hand lets go and rises to ``SAFE_HEIGHT`` on the real TCP (after open_drawer it sits below the table top;
after stack_block it is open and low beside the block), and a wrist wound past a limit is unwound first."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import find_chain, run_expert

from envs.chains import EVAL_ROBOT_OBS
from envs.experts import landmarks
from envs.experts.motion import HOME_YAW, J7_LIMIT, OPEN_WIDTH, SAFE_HEIGHT, gripper_width, predicted_j7, rise_clear
from envs.scene import TABLE_TOP


def run_prelude(env) -> int:
    steps = 0
    for action in rise_clear(env):
        env.control_step(action)
        steps += 1
    return steps


def test_rises_above_the_table_after_open_drawer(make_env, chains):
    env = make_env("D")
    env.reset(options={"chain": find_chain(chains, "open_drawer")})
    assert run_expert(env)[0]
    assert env.robot.tcp_pose()[0][2] < TABLE_TOP, "set-up: the hand should end at the knob, below the table top"
    steps = run_prelude(env)
    assert env.robot.tcp_pose()[0][2] >= SAFE_HEIGHT
    assert gripper_width(env) > OPEN_WIDTH and env.robot.gripper_action > 0
    assert steps <= 30, f"the rise took {steps} steps"


def test_rises_clear_of_a_stacked_block_with_open_fingers(make_env, chains):
    env = make_env("D")
    k = find_chain(chains, lambda t: t.startswith("lift_") and t.endswith("_table"), "stack_block")
    env.reset(options={"chain": k})
    for _ in range(2):  # the lift, then the stack
        assert run_expert(env)[0]
        env.reset()  # continue the chain
    held = next(c for c in landmarks.BLOCK_COLORS if f"_{c}_" in chains[k].tasks[0])
    assert env.robot.gripper_action > 0 and env.robot.tcp_pose()[0][2] < SAFE_HEIGHT, "set-up: open and low"
    before = landmarks.block_pose(env, held)[0]
    run_prelude(env)
    assert env.robot.tcp_pose()[0][2] >= SAFE_HEIGHT
    assert np.linalg.norm(landmarks.block_pose(env, held)[0] - before) < 0.003, "the stacked block stays put"
    assert env.robot.uid not in {uid for uid, _ in env.table.info()["movable_objects"][f"block_{held}"]["contacts"]}


@pytest.mark.parametrize("task", ["lift_red_block_slider", "turn_on_led"])
def test_skill_starts_from_a_wrist_wound_past_its_limit(make_env, chains, task):
    # Joint 7 3.4 rad from CALVIN's home: the TCP yaw is home + 3.4 (~ -1.38), and turning it back to home the short
    # way round (+2.9 rad of yaw) would need joint 7 at -5.7.
    env = make_env("D")
    env.reset(options={"chain": find_chain(chains, task)})
    robot_obs = np.array(EVAL_ROBOT_OBS)
    robot_obs[13] -= 3.4
    env.set_state(robot_obs, None)
    env.start_task(task)
    xy = env.robot.tcp_pose()[0][:2]
    assert abs(predicted_j7(env, HOME_YAW, xy)) > J7_LIMIT, "set-up: the wrist should be wound past its limit"
    assert run_expert(env)[0]


def test_reset_without_prelude_starts_the_skill_itself(make_env, chains):
    from envs.experts import SKILLS, ScriptedExpert

    env = make_env("D")
    k = find_chain(chains, "open_drawer")
    env.reset(options={"chain": k})
    assert run_expert(env)[0]
    env.reset()  # the chain's next subtask, with the hand still on the knob below the table top
    task, expert = env.task, ScriptedExpert(env)
    expert.reset(prelude=False)
    assert expert._script.gi_code.co_name != "with_prelude"
    np.testing.assert_array_equal(expert(None), next(SKILLS[task](env)))  # nothing stepped in between
    expert.reset()
    assert expert._script.gi_code.co_name == "with_prelude"
    np.testing.assert_array_equal(expert(None), next(rise_clear(env)))
