"""What a relative action is added to (envs/robot.py's ``action_reference``): the commanded target, the TCP, or the
target clamped to one step around the TCP."""

import numpy as np
import pytest

from envs.calvin import CalvinReplicaEnv
from envs.robot import MAX_REL_ORN, MAX_REL_POS


def _env(reference):
    env = CalvinReplicaEnv(obs_mode="state", action_reference=reference)
    env.reset(seed=0)
    return env


def _step(env, action):
    env.control_step(np.asarray(action, np.float32))


def test_target_reference_integrates_the_actions_whatever_the_arm_does():
    env = _env("target")
    start = env.robot.target_pos.copy()
    for _ in range(3):
        _step(env, [1, 0, 0, 0, 0, 0, 1])
    np.testing.assert_allclose(env.robot.target_pos, start + [3 * MAX_REL_POS, 0, 0])


def test_tcp_reference_adds_the_action_to_the_measured_tcp():
    env = _env("tcp")
    for action in ([1, 0, 0, 0, 0, 0, 1], [0, -0.5, 0.3, 0.2, 0, 0, 1], [0, 0, 0, 0, 0, 0, -1]):
        tcp, euler = env.robot.tcp_pose()
        _step(env, action)
        np.testing.assert_allclose(env.robot.target_pos, tcp + np.asarray(action[:3]) * MAX_REL_POS, atol=1e-12)
        np.testing.assert_allclose(env.robot.target_orn, euler + np.asarray(action[3:6]) * MAX_REL_ORN, atol=1e-12)


def test_clamped_reference_keeps_the_target_within_one_step_of_the_tcp():
    env = _env("clamped")
    rng = np.random.default_rng(0)
    for _ in range(40):
        tcp, euler = env.robot.tcp_pose()
        action = np.append(np.sign(rng.normal(size=6)), 1.0)  # full steps, so that an unclamped target would run ahead
        _step(env, action)
        assert np.all(np.abs(env.robot.target_pos - tcp) <= MAX_REL_POS + 1e-12)
        assert np.all(np.abs(env.robot.target_orn - euler) <= MAX_REL_ORN + 1e-9)


def test_clamped_reference_equals_target_reference_while_the_target_stays_near():
    """A small action on an arm at rest: the clamp does not bite, the two references move the target alike."""
    moved = {}
    for reference in ("target", "clamped"):
        env = _env(reference)
        _step(env, [0.2, -0.1, 0, 0, 0, 0.1, 1])
        moved[reference] = env.robot.target_pos.copy()
    np.testing.assert_allclose(moved["target"], moved["clamped"], atol=1e-6)


@pytest.mark.parametrize("bad", ["TCP", "integrating", None, 1])
def test_unknown_reference_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="action_reference"):
        CalvinReplicaEnv(obs_mode="state", action_reference=bad)
