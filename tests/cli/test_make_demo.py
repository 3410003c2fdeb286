"""demo.py (make demo): SFT -> short TEMPO post-training -> one table, end to end on a tiny policy."""

from __future__ import annotations

import json

import pytest

from tempo_sb3 import TEMPO



@pytest.fixture()
def demo_module(monkeypatch):
    from tempo_cli import demo

    return demo


def test_demo_post_trains_evaluates_both_and_reuses_its_model(demo_module, tiny_sft_policy, tmp_path, capsys):
    args = ["--sft", str(tiny_sft_policy), "--timesteps", "210", "--n-chains", "1", "--workers", "1",
            "--out", str(tmp_path / "demo")]
    assert demo_module.main(args) == 0
    model = TEMPO.load(tmp_path / "demo" / "tempo.zip")
    assert model.num_timesteps == 210 and int(model.action.critic_updates) == 10  # learning_starts 200
    results = json.loads((tmp_path / "demo" / "demo.json").read_text())["results"]
    assert list(results) == ["SFT", "TEMPO (210 chunks)"] and results["SFT"]["n_chains"] == 1
    assert "SFT" in capsys.readouterr().out
    assert demo_module.main(args) == 0  # a rerun reuses the trained model
    assert "reusing" in capsys.readouterr().out
    assert demo_module.main(args + ["--seed", "1"]) == 0  # another seed is another model, never relabelled
    assert "made with other --sft/--timesteps/--seed/--conf-file: training again" in capsys.readouterr().out
    assert json.loads((tmp_path / "demo" / "tempo_settings.json").read_text())["seed"] == 1


def test_demo_refuses_bad_arguments(demo_module, tmp_path, capsys):
    with pytest.raises(SystemExit):
        demo_module.parse_args(["--sft", str(tmp_path / "missing.pt")])
    assert "missing.pt: no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        demo_module.parse_args(["--sft", __file__, "--timesteps", "100"])
    assert "must exceed learning_starts=200" in capsys.readouterr().err
