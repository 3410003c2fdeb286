"""experiments/layout_code.py: the stand-in layout moves only the parts a task does not use, to a training scene's."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import load_experiment
from envs.scene import LAYOUT_PARTS
from envs.scene_configs import scene_config


@pytest.fixture(scope="module")
def script():
    return load_experiment("layout_code")


def test_an_led_task_in_d_sees_scene_c_around_its_own_button(script):
    shifts = script.stand_ins("D", ["A", "B", "C"])
    d, c = script.resting_layout("D"), script.resting_layout("C")
    shown = d + shifts["turn_on_led"]
    for k, part in enumerate(LAYOUT_PARTS):
        # C's button stands where D's does, so the whole layout the policy sees is C's
        np.testing.assert_allclose(shown[k], c[k], atol=1e-9, err_msg=part)
    assert scene_config("C").button == scene_config("D").button
    drawer = LAYOUT_PARTS.index("drawer_handle")
    np.testing.assert_array_equal(shifts["open_drawer"][drawer], 0.0)  # its own part stays D's
    assert np.abs(shifts["open_drawer"]).sum() > 0  # the others do not


def test_the_wrapper_moves_the_layout_and_nothing_else(script):
    seen = []

    class Recorder:
        def begin_chain(self, chain_id):
            seen.append(chain_id)

        def __call__(self, obs):
            seen.append(obs)
            return np.zeros(3)

    class Env:
        unwrapped = type("Unwrapped", (), {"task": "turn_on_led"})()

    shift = np.arange(3 * len(LAYOUT_PARTS), dtype=np.float64).reshape(-1, 3)
    wrapped = script.ShownElsewhere(Recorder(), Env(), {"turn_on_led": shift})
    obs = {"layout_obs": np.ones(3 * len(LAYOUT_PARTS), np.float32), "robot_obs": np.zeros(15, np.float32)}
    wrapped.begin_chain(7)
    wrapped(obs)
    assert seen[0] == 7
    np.testing.assert_array_equal(seen[1]["layout_obs"], 1 + shift.reshape(-1))
    np.testing.assert_array_equal(seen[1]["robot_obs"], obs["robot_obs"])
    np.testing.assert_array_equal(obs["layout_obs"], 1.0)  # the env's observation is left as it was
