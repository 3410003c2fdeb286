"""tempo_sb3.register() and ``python -m tempo_sb3.zoo``: rl-zoo3's own train and enjoy scripts run TEMPO."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_register_puts_both_algorithms_into_rl_zoo3s_table():
    import rl_zoo3
    import rl_zoo3.enjoy
    import rl_zoo3.train

    import tempo_sb3

    tempo_sb3.register()
    tempo_sb3.register()  # twice changes nothing
    assert rl_zoo3.ALGOS["tempo"] is tempo_sb3.TEMPO and rl_zoo3.ALGOS["flower_rl"] is tempo_sb3.FlowerRL
    assert rl_zoo3.train.ALGOS is rl_zoo3.ALGOS and rl_zoo3.enjoy.ALGOS is rl_zoo3.ALGOS  # the table they read
    assert rl_zoo3.ALGOS["td3"].__name__ == "TD3"  # rl-zoo3's own stay


def _zoo(*args, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tempo_sb3.zoo", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_rl_zoo3_train_then_enjoy_run_tempo(tiny_sft_policy, tmp_path):
    """From a working directory of its own, with a YAML whose ``pretrained`` is relative to the YAML's folder."""
    import shutil

    import yaml

    entry = yaml.safe_load((ROOT / "zoo_configs" / "tempo.yml").read_text())["CalvinReplica-D-v0"]
    work = tmp_path / "work" / "here"  # where ../policies/tiny.pt names no file
    (tmp_path / "configs").mkdir(), (tmp_path / "policies").mkdir(), work.mkdir(parents=True)
    shutil.copy(tiny_sft_policy, tmp_path / "policies" / "tiny.pt")
    config = tmp_path / "configs" / "tempo.yml"
    config.write_text(yaml.safe_dump({"CalvinReplica-D-v0": {**entry, "pretrained": "../policies/tiny.pt"}}))
    logs = tmp_path / "logs"
    trained = _zoo("train", "--algo", "tempo", "--env", "CalvinReplica-D-v0", "--gym-packages", "envs",
                   "-conf", config, "-n", 20, "-f", logs, "--seed", 2, "--eval-freq", -1, "--hyperparams",
                   "learning_starts:10", "batch_size:8", "buffer_size:200", cwd=work)
    assert trained.returncode == 0, trained.stderr[-3000:]
    model = logs / "tempo" / "CalvinReplica-D-v0_1" / "CalvinReplica-D-v0.zip"
    assert model.is_file()
    from tempo_sb3 import TEMPO

    assert TEMPO.load(model).num_timesteps == 20
    played = _zoo("enjoy", "--algo", "tempo", "--env", "CalvinReplica-D-v0", "--gym-packages", "envs", "-f", logs,
                  "--exp-id", 1, "-n", 3,
                  "--no-render", "--deterministic", cwd=work)
    assert played.returncode == 0, played.stderr[-3000:]


@pytest.mark.parametrize("argv,code,text", [([], 2, "scripts: train"), (["--help"], 0, "scripts: train"),
                                            (["fly"], 2, "unknown script 'fly'")])
def test_the_entry_names_its_scripts(argv, code, text, capsys):
    from tempo_sb3.zoo import main

    assert main(argv) == code
    captured = capsys.readouterr()
    assert text in captured.out + captured.err


def test_config_paths_are_read_from_the_yamls_folder(tmp_path):
    from tempo_sb3.zoo import resolve_paths

    config = tmp_path / "zoo" / "tempo.yml"
    settings = {"pretrained": "../checkpoints/base/policy.pt", "demonstrations": ["../../data/a", "/abs/b"],
                "batch_size": 64}
    resolved = resolve_paths(settings, config)
    assert resolved == {"pretrained": str(tmp_path / "zoo" / "../checkpoints/base/policy.pt"),
                        "demonstrations": [str(tmp_path / "zoo" / "../../data/a"), "/abs/b"], "batch_size": 64}
    assert settings["pretrained"] == "../checkpoints/base/policy.pt"  # the entry itself is left as it was
