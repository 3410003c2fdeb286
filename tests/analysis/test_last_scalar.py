"""analysis/last_scalar.py: the last value of a TensorBoard scalar, read back from files SB3's logger wrote."""

from __future__ import annotations

import pytest
from stable_baselines3.common.logger import configure

from analysis import last_scalar


@pytest.fixture(scope="module")
def script():
    return last_scalar


def write_run(folder, values):
    logger = configure(str(folder), ["tensorboard"])
    for step, value in enumerate(values):
        logger.record("train/semantic/latent_drift", value)
        logger.dump(step=step * 10)
    logger.close()


def test_each_run_gives_its_last_logged_point(script, tmp_path):
    write_run(tmp_path / "tb" / "tempo_1", [0.0, 0.02, 0.058])
    write_run(tmp_path / "tb" / "flower_rl_1", [0.0, 0.017])
    runs = script.run_directories([tmp_path / "tb"])
    assert [r.name for r in runs] == ["flower_rl_1", "tempo_1"]
    assert script.last_value(runs[0], "train/semantic/latent_drift") == (10, pytest.approx(0.017))
    assert script.last_value(runs[1], "train/semantic/latent_drift") == (20, pytest.approx(0.058))
    assert script.last_value(runs[1], "train/action/critic_loss") is None


def test_a_path_without_event_files_is_a_clear_error(script, tmp_path):
    with pytest.raises(ValueError, match="no such path"):
        script.run_directories([tmp_path / "missing"])
    with pytest.raises(ValueError, match="no TensorBoard event files"):
        script.run_directories([tmp_path])
