"""experiments/target_lag.py: how far the expert's commanded target runs ahead of the TCP."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from conftest import load_experiment


@pytest.fixture(scope="module")
def script():
    return load_experiment("target_lag")


def test_the_target_starts_on_the_tcp_and_runs_ahead_while_the_arm_moves(script):
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", chains="eval")
    try:
        lags, moves = script.expert_lags(env, [0])
    finally:
        env.close()
    assert len(lags) == len(moves) > 20
    assert lags[0] < 1e-6  # a chain's reset puts the target on the TCP
    assert lags[moves > script.MOVING].mean() > lags[moves <= script.MOVING].mean() > 0


def test_lag_row_in_centimetres(script):
    row = script.lag_row("all", np.array([0.0, 0.005, 0.01, 0.02]))
    assert row[:3] == ["4", "all", "0.88"] and row[-2:] == ["2.00", "25%"]
