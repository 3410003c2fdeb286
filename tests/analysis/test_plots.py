"""Training curves from Monitor files (analysis/plots.py)."""

import numpy as np
import pytest

from analysis import plots


def write_monitor(folder, rewards, lengths):
    folder.mkdir(parents=True, exist_ok=True)
    lines = ['#{"t_start": 0.0, "env_id": "CalvinReplica-D-v0"}', "r,l,t"]
    lines += [f"{r},{l},{i + 1.0}" for i, (r, l) in enumerate(zip(rewards, lengths))]
    (folder / "0.monitor.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_success_curve_is_a_sliding_rate_at_each_windows_last_step(tmp_path):
    run = write_monitor(tmp_path / "a", [1, 0, 0, 1, 1], [10, 36, 36, 5, 20])
    steps, rate = plots.success_curve(*plots.episodes(run), window=2)
    np.testing.assert_array_equal(steps, [46, 82, 87, 107])
    np.testing.assert_allclose(rate, [0.5, 0.0, 0.5, 1.0])


def test_seeds_become_mean_and_std_on_a_shared_grid(tmp_path):
    curves = [(np.array([0, 10]), np.array([0.0, 1.0])), (np.array([0, 20]), np.array([1.0, 1.0]))]
    grid, mean, std = plots.seed_band(curves, points=3)
    np.testing.assert_allclose(grid, [0, 5, 10])  # only where both seeds have data
    np.testing.assert_allclose(mean, [0.5, 0.75, 1.0])
    np.testing.assert_allclose(std, [0.5, 0.25, 0.0])


def test_plot_writes_a_png_and_refuses_folders_without_monitor_files(tmp_path):
    seeds = [str(write_monitor(tmp_path / f"s{k}", [k % 2, 1, 0, 1] * 5, [10] * 20)) for k in range(2)]
    out = plots.plot({"TEMPO": seeds, "FlowerRL": seeds[:1]}, tmp_path / "curves.png", window=4)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="no \\*monitor.csv"):
        plots.episodes(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="fewer than --window 50"):
        plots.success_curve(*plots.episodes(seeds[0]), window=50)
