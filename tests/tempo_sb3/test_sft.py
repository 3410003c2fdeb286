"""SFT (tempo_sb3/sft.py, train.py --algo sft) and evaluate.py on a saved policy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

from envs.evaluation import ChunkPolicy
from tempo_sb3 import recordings
from tempo_sb3.policies import load_model
from tempo_sb3.policies import VLAPolicy
from tempo_sb3.sft import DemoDataset, SFTConfig, _learning_rate, train_sft



def _config(recording, out, **overrides) -> SFTConfig:
    base = dict(demos=[str(recording)], out=str(out), backbone="state", steps=40, batch_size=32, save_every=20,
                log_every=10, warmup_steps=10, threads=1,
                policy_kwargs=dict(latent_dim=32, backbone_kwargs=dict(token_dim=32, hidden=64),
                                   expert_kwargs=dict(width=32, layers=1)))
    return SFTConfig(**{**base, **overrides})


def test_dataset_targets_are_the_next_actions_padded_with_hold(recording):
    data = DemoDataset([recording], "state", chunk=10)
    segments = [s for s in recordings.iter_segments(recording, success=True)]
    row, used_segments = 0, 0
    for seg in segments:  # rebuild the expected (obs, target) of every kept frame
        n, actions = seg["end"] - seg["start"], seg["rel_actions"]
        first_row = row
        for t in range(n):
            if seg["perturbed"][t:t + 10].any():
                continue
            expected = np.array([actions[t + k] if t + k < n else np.r_[np.zeros(6), actions[-1, 6]]
                                 for k in range(10)])
            np.testing.assert_array_equal(data.actions[row], expected.astype(np.float32))
            np.testing.assert_array_equal(data.obs["robot_obs"][row], seg["robot_obs"][t])
            row += 1
        used_segments += row > first_row
    assert row == len(data) > 0 and data.n_segments == used_segments
    assert any(s["perturbed"].any() for s in segments), "the fixture should hold perturbed frames"


def test_sft_lowers_the_flow_loss_and_exports_a_loadable_policy(recording, tmp_path):
    summary = train_sft(_config(recording, tmp_path / "run", steps=200, lr=1e-3), progress=False)
    import csv

    with open(tmp_path / "run" / "tb" / "progress.csv") as f:
        losses = [float(row["sft/flow_loss"]) for row in csv.DictReader(f)]
    assert summary["steps"] == 200 and losses[-1] < 0.7 * losses[0]
    policy = VLAPolicy.load(summary["policy"])
    assert (tmp_path / "run" / "tb").is_dir() and any((tmp_path / "run" / "tb").glob("events.out.tfevents*"))
    assert th.count_nonzero(policy.backbone.normalizer.std != 1) > 0  # normalised from the data


def test_interrupted_sft_resumes_to_the_same_weights(recording, tmp_path):
    train_sft(_config(recording, tmp_path / "straight"), progress=False)
    train_sft(_config(recording, tmp_path / "resumed", steps=20), progress=False)
    summary = train_sft(_config(recording, tmp_path / "resumed"), progress=False)
    assert summary["steps"] == 40
    a = VLAPolicy.load(str(tmp_path / "straight" / "policy.pt")).state_dict()
    b = VLAPolicy.load(str(tmp_path / "resumed" / "policy.pt")).state_dict()
    for key in a:
        th.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    logs = [(tmp_path / run / "tb" / "progress.csv").read_text() for run in ("straight", "resumed")]
    assert logs[0] == logs[1] and logs[0].count("\n") == 1 + 40 // 10  # the resume kept the rows before it


def test_sft_refuses_bad_settings(recording, tmp_path):
    train_sft(_config(recording, tmp_path / "run", steps=2), progress=False)
    with pytest.raises(ValueError, match=r"other settings \(\['backbone'\]\)"):
        train_sft(_config(recording, tmp_path / "run", backbone="rgb"), progress=False)
    with pytest.raises(ValueError, match="does not exist"):
        train_sft(_config(tmp_path / "nowhere", tmp_path / "other"), progress=False)
    with pytest.raises(ValueError, match="steps must be a positive int, got 0"):
        train_sft(_config(recording, tmp_path / "other", steps=0), progress=False)
    with pytest.raises(ValueError, match="lr_schedule must be one of .*got 'linear'"):
        train_sft(_config(recording, tmp_path / "other", lr_schedule="linear"), progress=False)
    with pytest.raises(ValueError, match="lang_noise must be in .*got 1.5"):
        train_sft(_config(recording, tmp_path / "other", lang_noise=1.5), progress=False)
    with pytest.raises(ValueError, match=r"lang_shift must be a number in \[0, 2\], got -0.5"):
        train_sft(_config(recording, tmp_path / "other", lang_shift=-0.5), progress=False)
    with pytest.raises(ValueError, match="paraphrases must be a positive int or None .*got 0"):
        train_sft(_config(recording, tmp_path / "other", paraphrases=0), progress=False)


def test_lang_noise_moves_only_the_instruction_by_about_its_norm(recording):
    data = DemoDataset([recording], "state", chunk=10)
    index = np.arange(min(len(data), 256))
    clean_obs, clean_actions = data.batch(index, np.random.default_rng(5))
    noisy_obs, noisy_actions = data.batch(index, np.random.default_rng(5), lang_noise=0.3)
    shift = np.linalg.norm(noisy_obs["lang"] - clean_obs["lang"], axis=1)
    assert abs(shift.mean() - 0.3) < 0.02 and shift.std() > 0
    np.testing.assert_array_equal(noisy_actions, clean_actions)
    np.testing.assert_array_equal(noisy_obs["robot_obs"], clean_obs["robot_obs"])


def test_rewording_shift_adds_the_difference_of_two_paraphrases_of_one_task():
    from tempo_sb3.demo_dataset import rewording_shift

    # 3 tasks x 2 paraphrases, each paraphrase its own axis: a shift names its donor task and paraphrases exactly
    paraphrases = np.eye(8, dtype=np.float32)[:6].reshape(3, 2, 8)
    lang = np.tile(np.eye(8, dtype=np.float32)[7], (500, 1))
    shifted = rewording_shift(np.random.default_rng(0), lang, paraphrases, scale=0.5)
    np.testing.assert_allclose(np.linalg.norm(shifted, axis=1), 1.0, rtol=1e-6)
    moved = shifted[:, :6] / shifted[:, 7:8]  # undo the renormalisation: 0.5 * (p_first - p_second)
    for row in moved[np.abs(moved).sum(axis=1) > 0]:
        plus, minus = np.flatnonzero(row > 0), np.flatnonzero(row < 0)
        assert row[plus] == pytest.approx([0.5]) and row[minus] == pytest.approx([-0.5])
        assert plus[0] // 2 == minus[0] // 2  # both from the same task
    assert 0.3 < np.mean(np.abs(moved).sum(axis=1) == 0) < 0.7  # half the draws pick the same paraphrase twice


def test_paraphrases_limits_each_task_to_its_first_n_instructions(recording):
    from envs.language import TRAIN_INSTRUCTIONS, embed_instruction

    every, first_two = DemoDataset([recording], "state"), DemoDataset([recording], "state", paraphrases=2)
    rng = np.random.default_rng(0)
    for data, n in ((every, 12), (first_two, 2)):
        assert data.paraphrases.shape[1] == n
        drawn = data.batch(np.zeros(400, int), rng)[0]["lang"]  # frame 0's task, 400 draws
        allowed = np.stack([embed_instruction(s) for s in TRAIN_INSTRUCTIONS[data.task_names[data.tasks[0]]][:n]])
        matches = np.isclose(drawn @ allowed.T, 1, atol=1e-5)
        assert matches.any(axis=1).all() and matches.any(axis=0).all()  # only those, and each of them


def test_cosine_schedule_warms_up_then_decays_to_its_floor():
    config = SFTConfig(demos=["x"], out="y", steps=1100, lr=1e-3, warmup_steps=100, lr_schedule="cosine",
                       min_lr_ratio=0.1)
    rates = [_learning_rate(config, step) for step in range(1200)]
    assert rates[0] == pytest.approx(1e-5) and rates[99] == pytest.approx(1e-3)
    assert rates[600] == pytest.approx(0.55e-3)  # half way through the decay: the mean of lr and its floor
    assert rates[1100] == rates[1199] == pytest.approx(1e-4)
    assert all(a >= b for a, b in zip(rates[100:], rates[101:]))
    constant = SFTConfig(demos=["x"], out="y", steps=1100, lr=1e-3, warmup_steps=100)
    assert _learning_rate(constant, 1099) == 1e-3


# --- evaluate.py on a saved policy -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def saved_policy(recording, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sft")
    return Path(train_sft(_config(recording, out, steps=5), progress=False)["policy"])


@pytest.fixture()
def evaluate_module(monkeypatch):
    from tempo_cli import evaluate

    return evaluate


def test_evaluating_a_model_twice_with_one_seed_gives_the_same_table(evaluate_module, saved_policy, tmp_path):
    tables = []
    for name in ("a", "b"):
        path = tmp_path / f"{name}.json"
        argv = ["--model", str(saved_policy), "--n-chains", "2", "--stochastic", "--seed", "5", "--json", str(path),
                "--no-progress"]
        assert evaluate_module.main(argv) == 0
        tables.append(json.loads(path.read_text()))
    assert tables[0] == tables[1] and tables[0]["action_chunk"] == 10 and tables[0]["obs_mode"] == "state"


def test_evaluate_rejects_bad_models(evaluate_module, saved_policy, tmp_path, capsys):
    with pytest.raises(SystemExit):
        evaluate_module.parse_args(["--model", str(tmp_path / "missing.pt")])
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"not a policy")
    with pytest.raises(SystemExit):
        evaluate_module.parse_args(["--model", str(tmp_path / "junk.pt")])
    assert "is not a saved VLAPolicy" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        evaluate_module.parse_args(["--model", str(saved_policy), "--obs-mode", "rgb"])
    assert "the model was built for state" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        evaluate_module.parse_args(["--model", str(saved_policy), "--scene", "E"])
    rgb_env = evaluate_module.make_env("D", "rgb", 10, dict(static_resolution=32, gripper_resolution=32))
    with pytest.raises(ValueError, match="was built for observations"):
        ChunkPolicy(load_model(saved_policy), rgb_env)


def test_evaluate_reads_the_model_file_once(evaluate_module, saved_policy, tmp_path, monkeypatch):
    loads = []
    real_load = VLAPolicy.load.__func__
    monkeypatch.setattr(VLAPolicy, "load", classmethod(lambda cls, *a, **k: loads.append(a) or real_load(cls, *a, **k)))
    argv = ["--model", str(saved_policy), "--n-chains", "1", "--workers", "1", "--no-progress"]
    assert evaluate_module.main(argv) == 0
    assert len(loads) == 1


def test_a_loaded_policy_runs_like_its_file(evaluate_module, saved_policy):
    env = evaluate_module.make_env("D", "state", 10)
    try:
        obs, _ = env.reset(seed=3)
        from_file = evaluate_module.make_policy("model", 0, env, model=saved_policy)
        from_policy = ChunkPolicy(VLAPolicy.load(str(saved_policy)), env)
        np.testing.assert_array_equal(from_file(obs), from_policy(obs))
    finally:
        env.close()


# --- the previous actions as an input (--action-history) ----------------------------------------------------------
def test_dataset_history_is_the_actions_executed_before_each_frame_across_segments(recording):
    data = DemoDataset([recording], "state", chunk=10, action_history=10)
    shard = recordings.load_shard(Path(recording) / recordings.read_manifest(recording)["shards"][0]["file"])
    later = next(s for s in shard["segments"][1:] if s["success"])  # a frame whose history reaches back a segment
    t = next(t for t in range(later["start"], later["start"] + 5) if not shard["perturbed"][t:t + 10].any())
    row = int(np.flatnonzero((data.obs["robot_obs"] == shard["robot_obs"][t]).all(1))[0])
    np.testing.assert_array_equal(data.obs["previous_actions"][row], shard["rel_actions"][t - 10:t])
    first = int(np.flatnonzero((data.obs["robot_obs"] == shard["robot_obs"][0]).all(1))[0])
    np.testing.assert_array_equal(data.obs["previous_actions"][first], np.zeros((10, 7)))  # before the episode


def test_a_policy_with_action_history_trains_and_runs_under_evaluate(recording, tmp_path, evaluate_module,
                                                                    saved_policy):
    from analysis.scoring_frames import scoring_frames

    summary = train_sft(_config(recording, tmp_path / "run", steps=5, action_history=10), progress=False)
    policy = VLAPolicy.load(summary["policy"])
    assert policy.observation_space["previous_actions"].shape == (10, 7)
    obs, _ = scoring_frames([policy], [str(recording)], 8, seed=0)
    assert obs["previous_actions"].shape == (8, 10, 7)
    with pytest.raises(ValueError, match=r"mix \(observation mode, chunk, action history\)"):
        scoring_frames([policy, VLAPolicy.load(str(saved_policy))], [str(recording)], 8, seed=0)
    argv = ["--model", summary["policy"], "--n-chains", "1", "--no-progress"]
    assert evaluate_module.main(argv) == 0
    with pytest.raises(ValueError, match="action_history=10 needs the state backbone"):
        train_sft(_config(recording, tmp_path / "rgb", backbone="rgb", action_history=10), progress=False)
    with pytest.raises(ValueError, match=r"other settings \(\['action_history'\]\)"):
        train_sft(_config(recording, tmp_path / "run", steps=6), progress=False)


def _copy_with(recording, out: Path, change) -> Path:
    """A copy of the recording whose first shard's arrays went through ``change`` (a dict -> dict)."""
    import shutil

    shutil.copytree(recording, out)
    shard = sorted(out.glob("shard_*.npz"))[0]
    with np.load(shard, allow_pickle=False) as data:
        arrays = change({key: data[key] for key in data.files})
    with open(shard, "wb") as handle:
        np.savez(handle, **arrays)
    return shard


def test_a_shard_holding_nan_or_garbage_is_refused_by_name(recording, tmp_path):
    def poison(arrays):
        arrays["robot_obs"] = arrays["robot_obs"].copy()
        arrays["robot_obs"][3, 0] = np.nan
        return arrays

    shard = _copy_with(recording, tmp_path / "nan", poison)
    with pytest.raises(ValueError, match=f"{shard}: robot_obs holds non-finite values .* in 1 frames"):
        train_sft(_config(tmp_path / "nan", tmp_path / "run"), progress=False)
    assert not (tmp_path / "run" / "policy.pt").exists()
    shard.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError, match=f"{shard} is not a readable recording shard"):
        recordings.load_shard(shard)


def test_sft_refuses_a_negative_time_limit(recording, tmp_path):
    with pytest.raises(ValueError, match="minutes must be > 0 .*got -1"):
        train_sft(_config(recording, tmp_path / "run", minutes=-1), progress=False)


def test_a_non_finite_loss_stops_training_and_keeps_the_last_checkpoint(recording, tmp_path):
    out = tmp_path / "run"
    train_sft(_config(recording, out, steps=20, save_every=20), progress=False)
    kept = (out / "checkpoint.pt").read_bytes()
    (out / "policy.pt").unlink()
    with pytest.raises(FloatingPointError, match="SFT loss is (nan|inf) at step"):  # Adam steps of 1e30 blow it up
        train_sft(_config(recording, out, steps=60, save_every=20, lr=1e30), progress=False)
    assert (out / "checkpoint.pt").read_bytes() == kept and not (out / "policy.pt").exists()
