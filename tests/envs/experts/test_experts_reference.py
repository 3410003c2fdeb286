"""The expert's action reference (envs/experts/motion.py): under ``reference="tcp"`` the actions are computed from the
TCP in ``robot_obs``, not from the commanded target the observation does not hold, and the target is never wound up
more than ``MAX_LEAD`` ahead of the TCP. "target" is ``ScriptedExpert``'s default (every other expert test runs it);
"tcp" is the recorder's."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import find_chain, run_expert

from tempo_cli import evaluate
from envs import demos
from envs.experts import ScriptedExpert
from envs.experts.motion import MAX_LEAD, commanded_pose, reference_frame, servo_action, track
from envs.scene import TABLE_TOP


def _moving(env, steps: int = 3):
    """The arm in motion, its commanded target ahead of its TCP."""
    for _ in range(steps):
        env.control_step(np.array([1, 0, 0, 0, 0, 0, 1], np.float32))


def test_tcp_reference_ignores_the_hidden_target_and_target_reference_does_not(make_env, chains):
    env = make_env("D")
    env.reset(options={"chain": 0})
    _moving(env, steps=1)
    tcp, _ = env.robot.tcp_pose()
    assert 0.005 < np.linalg.norm(env.robot.target_pos - tcp) < 0.015, "set-up: the target should lead the TCP"
    goal, euler = tcp + [0.0, 0.01, -0.01], env.robot.tcp_pose()[1]  # near enough that MAX_LEAD does not bind
    actions = {}
    for reference in ("tcp", "target"):
        with reference_frame(reference):
            before = servo_action(env, goal, euler, 1.0)
            env.robot.target_pos = env.robot.target_pos + [0.0, 0.004, 0.0]  # another hidden target, same view
            actions[reference] = before, servo_action(env, goal, euler, 1.0)
            env.robot.target_pos = env.robot.target_pos - [0.0, 0.004, 0.0]
    np.testing.assert_array_equal(*actions["tcp"])
    assert not np.allclose(*actions["target"])
    with reference_frame("tcp"):
        np.testing.assert_allclose(commanded_pose(env)[0], tcp)


def test_tcp_reference_caps_the_lead_on_a_goal_out_of_reach(make_env):
    env = make_env("D")
    env.reset(options={"chain": 0})
    below_the_table = np.array([0.0, 0.0, TABLE_TOP - 0.10])  # under the middle of the table top
    with reference_frame("tcp"):
        leads, allowed = [], []
        for action in track(env, below_the_table, None, 1.0, max_steps=40):
            tcp = env.robot.tcp_pose()[0]  # the TCP the action was computed from
            allowed.append(max(MAX_LEAD, np.linalg.norm(env.robot.target_pos - tcp)))  # or no farther than it was
            env.control_step(action)
            leads.append(np.linalg.norm(env.robot.target_pos - tcp))
    assert len(leads) == 40 and np.all(np.array(leads) <= np.array(allowed) + 1e-6)
    assert np.median(leads) > 0.95 * MAX_LEAD, "the cap should bind: the table stops the hand"


@pytest.mark.parametrize("task", ["open_drawer", "turn_on_led", "lift_red_block_table", "move_slider_left"])
def test_tcp_reference_expert_solves_its_subtask(make_env, chains, task):
    env = make_env("D")
    env.reset(options={"chain": find_chain(chains, task)})
    assert run_expert(env, ScriptedExpert(env, reference="tcp"))[0]


def test_the_recorder_and_the_expert_evaluation_default_to_the_tcp_reference(tmp_path):
    assert demos.parse_args(["--episodes", "1", "--out", str(tmp_path / "new")]).expert_reference == "tcp"
    assert evaluate.parse_args(["--policy", "expert", "--n-chains", "1"]).expert_reference == "tcp"


def test_unknown_reference_is_refused(make_env):
    with pytest.raises(ValueError, match="reference must be one of .*got 'joint'"):
        ScriptedExpert(make_env("D"), reference="joint")
    with pytest.raises(ValueError, match="got 'joint'"):
        with reference_frame("joint"):
            pass
