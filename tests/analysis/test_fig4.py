"""analysis.fig4: the seed band of evaluation rewards from EvalCallback files, and the PNGs it writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis import fig4


def write_run(folder, steps, successes, trials=20):
    """An evaluations.npz as SB3's EvalCallback writes it: results (n_evals, n_trials) of binary rewards."""
    folder.mkdir(parents=True)
    results = np.zeros((len(steps), trials))
    for row, k in zip(results, successes):
        row[:k] = 1.0
    np.savez(folder / "evaluations.npz", timesteps=np.array(steps), results=results,
             ep_lengths=np.full((len(steps), trials), 30))


def test_seed_band_is_mean_and_std_of_summed_rewards(tmp_path):
    write_run(tmp_path / "tempo" / "BlockSlide-v0_1", [250, 500, 750], [4, 6, 8])
    write_run(tmp_path / "tempo" / "BlockSlide-v0_2", [250, 500], [2, 10])  # stopped early: the band ends at 500
    write_run(tmp_path / "tempo" / "BlockSlide-v0_10", [250, 500, 750], [0, 2, 2])
    runs = fig4.evaluation_runs(tmp_path, "tempo", "BlockSlide-v0")
    assert [r.name for r in runs] == ["BlockSlide-v0_1", "BlockSlide-v0_2", "BlockSlide-v0_10"]
    steps, mean, std, trials = fig4.seed_mean_std(runs, start=5.0)
    assert trials == 20 and list(steps) == [0, 250, 500]
    assert np.allclose(mean, [5, 2, 6]) and np.allclose(std[1:], [np.std([4, 2, 0]), np.std([6, 10, 2])])


def test_runs_that_disagree_are_refused(tmp_path):
    write_run(tmp_path / "tempo" / "CarRetrieval-v0_1", [250, 500], [1, 2])
    write_run(tmp_path / "tempo" / "CarRetrieval-v0_2", [300, 600], [1, 2])
    with pytest.raises(ValueError, match="different steps"):
        fig4.seed_mean_std(fig4.evaluation_runs(tmp_path, "tempo", "CarRetrieval-v0"))
    write_run(tmp_path / "tempo" / "CarRetrieval-v0_3", [250, 500], [1, 2], trials=10)
    with pytest.raises(ValueError, match="different numbers of trials"):
        fig4.seed_mean_std(fig4.evaluation_runs(tmp_path, "tempo", "CarRetrieval-v0")[::2])


def test_curves_command_writes_a_png(tmp_path):
    for algo in ("tempo", "flower_rl"):
        for env_id in fig4.TASKS:
            for seed in (1, 2):
                write_run(tmp_path / algo / f"{env_id}_{seed}", [250, 500], [seed, 2 * seed])
    start = tmp_path / "sft.json"
    start.write_text(json.dumps({"summed_reward": 3}))
    out = tmp_path / "fig4.png"
    assert fig4.main(["curves", "--log-folder", str(tmp_path), "--start", "BlockSlide-v0", str(start),
                      "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    only_blocks = tmp_path / "blocks"
    write_run(only_blocks / "tempo" / "BlockSlide-v0_1", [250], [3])
    assert fig4.main(["curves", "--log-folder", str(only_blocks), "--tasks", "BlockSlide-v0", "--title", "probe",
                      "--out", str(out)]) == 0
    with pytest.raises(SystemExit):  # no CarRetrieval runs there
        fig4.main(["curves", "--log-folder", str(only_blocks), "--out", str(out)])
    with pytest.raises(SystemExit):
        fig4.main(["curves", "--log-folder", str(tmp_path / "empty"), "--out", str(out)])
    start.write_text(json.dumps({"avg_len": 0.2}))  # a CALVIN evaluation, not a trials one
    with pytest.raises(SystemExit):
        fig4.main(["curves", "--log-folder", str(tmp_path), "--start", "BlockSlide-v0", str(start), "--out", str(out)])


def test_frames_command_draws_one_strip_per_model(tmp_path):
    import gymnasium as gym

    import envs  # noqa: F401
    from tempo_sb3 import VLAPolicy

    env = gym.make("BlockSlide-v0", obs_mode="state", action_chunk=10)
    small = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8,
                      backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8))
    env.close()
    small.save(str(tmp_path / "p.pt"))
    frames, success = fig4.rollout_frames(tmp_path / "p.pt", "BlockSlide-v0", seed=0, n_frames=3, resolution=32)
    assert [k for k, _ in frames][0] == 0 and len(frames) == 3 and frames[0][1].shape == (32, 32, 3)
    assert not success  # an untrained policy does not slide the block in
    out = tmp_path / "strip.png"
    assert fig4.main(["frames", "--model", "A", str(tmp_path / "p.pt"), "--env", "BlockSlide-v0", "--frames", "2",
                      "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
