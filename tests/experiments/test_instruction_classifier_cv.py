"""experiments/instruction_classifier_cv.py: classifiers of the task bottleneck scored on paraphrases they never saw."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import load_experiment
from envs.language import TASK_NAMES

DIM = 16


@pytest.fixture(scope="module")
def script():
    return load_experiment("instruction_classifier_cv")


def _table(spread: float, seed: int = 0) -> np.ndarray:
    """(tasks, 12, DIM) unit embeddings scattered by ``spread`` around one random direction per task."""
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((len(TASK_NAMES), 1, DIM))
    table = centres + spread * rng.standard_normal((len(TASK_NAMES), 12, DIM))
    return (table / np.linalg.norm(table, axis=-1, keepdims=True)).astype(np.float32)


def test_every_paraphrase_is_scored_once_by_a_fold_that_left_it_out(script):
    seen = []

    def recording_method(train, seed):
        seen.append(train.shape)
        return script.nearest_mean(train, seed)

    result = script.cross_validate(recording_method, _table(0.1), seed=0)
    assert result["total"] == 12 * len(TASK_NAMES)
    assert seen == [(len(TASK_NAMES), 10, DIM)] * script.FOLDS  # ten paraphrases of each task per fold


def test_separated_tasks_are_all_recognised_and_overlapping_ones_are_not(script):
    assert script.cross_validate(script.nearest_mean, _table(0.05), seed=0)["recognised"] == 12 * len(TASK_NAMES)
    noisy = script.cross_validate(script.nearest_mean, _table(3.0), seed=0)
    assert noisy["recognised"] < 12 * len(TASK_NAMES) and noisy["confused"]


def test_training_moves_the_classifier_toward_its_paraphrases(script):
    table = _table(1.0)
    flat, labels = table.reshape(-1, DIM), np.repeat(np.arange(len(TASK_NAMES)), 12)

    def p_own(bottleneck):
        return script.probabilities(bottleneck, flat)[np.arange(len(labels)), labels].mean()

    assert p_own(script.sft_ce(table, 0, steps=200)) > p_own(script.nearest_mean(table, 0))


def test_the_logistic_regression_copied_into_the_bottleneck_predicts_as_scikit_learn_does(script):
    from sklearn.linear_model import LogisticRegression

    table = _table(1.0)
    flat, labels = table.reshape(-1, DIM), np.repeat(np.arange(len(TASK_NAMES)), 12)
    reference = LogisticRegression(C=10, max_iter=5000, random_state=0).fit(flat, labels)
    copied = script.probabilities(script.logistic_regression(table, 0, 10), flat)
    np.testing.assert_allclose(copied, reference.predict_proba(flat), atol=1e-4)


def test_the_command_writes_its_table_as_json(script, tmp_path, monkeypatch):
    monkeypatch.setattr(script, "embed_instruction", lambda s: _table(0.1)[hash(s) % len(TASK_NAMES), 0])
    out = tmp_path / "folds.json"
    assert script.main(["--methods", "nearest_mean", "--json", str(out)]) == 0
    written = json.loads(out.read_text())
    assert written["methods"]["nearest_mean"]["folds"]["total"] == 12 * len(TASK_NAMES)
