"""zoo_configs/ (rl-zoo3 YAML) and train.py's TEMPO / FlowerRL mode through rl-zoo3's experiment manager."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

import envs  # noqa: F401
from tempo_sb3 import TEMPO, VLAPolicy

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "zoo_configs").glob("*.yml"))


@pytest.fixture()
def train_module(monkeypatch):
    from tempo_cli import train

    return train


def test_there_is_a_config_per_variant():
    names = {p.stem for p in CONFIGS}
    assert {"tempo", "flower_rl", "tempo_paper_plain", "flower_rl_paper_plain", "tempo_rho_1_1", "tempo_rho_10_1",
            "tempo_no_projection_update", "tempo_no_expert_update", "tempo_single_task"} <= names


ENTRIES = [(path, env_id) for path in CONFIGS for env_id in yaml.safe_load(path.read_text())]


@pytest.mark.parametrize("path,env_id", ENTRIES, ids=[f"{p.stem}-{e}" for p, e in ENTRIES])
def test_rl_zoo3_reads_every_config(path, env_id, train_module, recording, tmp_path):
    import rl_zoo3
    from rl_zoo3.exp_manager import ExperimentManager

    algo = "flower_rl" if path.stem.startswith("flower_rl") else "tempo"
    train_module.check_config(path, env_id, algo)
    rl_zoo3.ALGOS.update(train_module.rl_algorithms())
    manager = ExperimentManager(argparse.Namespace(), algo, env_id, "/tmp/unused", config=str(path), n_timesteps=0)
    hyperparams, _ = manager.read_hyperparameters()
    assert hyperparams["policy"] == "VLAPolicy" and hyperparams["n_timesteps"] > 0
    kwargs = {k: v for k, v in hyperparams.items() if k not in train_module.ZOO_KEYS}
    if "demonstrations" in kwargs:  # the recordings are made on the user's machine; any recording passes the check
        kwargs["demonstrations"] = str(recording)
    cls = train_module.rl_algorithms()[algo]
    env = gym.make(env_id, **hyperparams["env_kwargs"])
    reference = hyperparams["env_kwargs"].get("action_reference", "target")  # what the config's base was trained under
    small = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8,
                      backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8),
                      env_options={"action_reference": reference} if reference != "target" else None)
    pretrained = tmp_path / "policy.pt"
    small.save(str(pretrained))
    model = cls("VLAPolicy", env, **{**kwargs, "pretrained": str(pretrained), "buffer_size": 100})
    assert model.recipe == hyperparams.get("recipe", "default")
    if "update_ratio" in kwargs:
        assert str(model.frequencies["rho"]) == kwargs["update_ratio"].replace(":1", "")


@pytest.mark.parametrize("path,env_id", ENTRIES, ids=[f"{p.stem}-{e}" for p, e in ENTRIES])
def test_every_config_starts_from_a_committed_base_made_for_its_env(path, env_id, train_module):
    """The config's ``pretrained`` is in the tree and was trained for the env its ``env_kwargs`` make: the same
    observations and the same action reference (the constructor refuses either mismatch)."""
    algo = "flower_rl" if path.stem.startswith("flower_rl") else "tempo"
    config = train_module.check_config(path, env_id, algo)
    pretrained = Path(config["pretrained"])  # check_config read it from the YAML's folder
    assert pretrained.is_file() and ROOT.resolve() in pretrained.resolve().parents, \
        f"{path.name}: {config['pretrained']} is not in the tree"
    env = gym.make(env_id, **config["env_kwargs"])
    model = train_module.rl_algorithms()[algo]("VLAPolicy", env, pretrained=str(pretrained), buffer_size=100,
                                               learning_starts=10)
    if env_id.startswith("CalvinReplica"):  # (the real-robot replicas have one action reference)
        assert model.policy.env_options.get("action_reference", "target") == env.get_wrapper_attr("action_reference")
    env.close()


def test_unknown_config_keys_are_refused(train_module, tmp_path, capsys):
    bad = tmp_path / "bad.yml"
    config = yaml.safe_load((ROOT / "zoo_configs" / "tempo.yml").read_text())
    config["CalvinReplica-D-v0"]["update_rato"] = "5:1"
    bad.write_text(yaml.safe_dump(config))
    with pytest.raises(SystemExit):
        train_module.parse_args(["--algo", "tempo", "--conf-file", str(bad)])
    assert "unknown keys for tempo under CalvinReplica-D-v0: ['update_rato']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_module.parse_args(["--algo", "tempo", "--env", "CalvinReplica-E-v0"])
    assert "has no entry for CalvinReplica-E-v0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_module.parse_args(["--algo", "flower_rl", "--hyperparams", "batch_size:64", "update_ratio:'5:1'"])
    assert "--hyperparams \"update_ratio:'5:1'\"" in capsys.readouterr().err  # a TEMPO knob, not FlowerRL's
    args = train_module.parse_args(["--algo", "tempo", "--hyperparams", "batch_size:64", "learning_starts:10"])
    assert args.hyperparams == ["batch_size:64", "learning_starts:10"]


def test_train_py_runs_tempo_through_rl_zoo3_and_continues(train_module, tiny_sft_policy, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    common = ["-f", str(tmp_path / "logs"), "--seed", "1",
              "--hyperparams", "learning_starts:10", "batch_size:8", "buffer_size:500"]  # over zoo_configs/tempo.yml
    assert train_module.main(["--algo", "tempo", "--pretrained", str(tiny_sft_policy), "-n", "30",
                              "--save-replay-buffer", *common]) == 0
    run = tmp_path / "logs" / "tempo" / "CalvinReplica-D-v0_1"
    model = TEMPO.load(run / "CalvinReplica-D-v0.zip")
    assert model.num_timesteps == 30 and int(model.action.critic_updates) == 20
    assert (run / "replay_buffer.pkl").is_file()
    assert train_module.main(["--algo", "tempo", "-i", str(run / "CalvinReplica-D-v0.zip"), "-n", "15", *common]) == 0
    continued = TEMPO.load(tmp_path / "logs" / "tempo" / "CalvinReplica-D-v0_2" / "CalvinReplica-D-v0.zip")
    # rl-zoo3 restarts num_timesteps when continuing (learning_starts applies again: 5 rounds in 15 steps);
    # the loops' counters carry on (and both buffers, loaded from replay_buffer.pkl: rl-zoo3 says "Loading replay
    # buffer"; they are not saved again here, see test_tempo for their round trip)
    assert int(continued.action.critic_updates) == 25


def test_runs_started_together_get_their_own_folders(train_module, tmp_path, monkeypatch):
    """rl-zoo3 names a run's folder from a scan of the folders there; two runs scanning before either made its
    folder took the same name. reserve_run_id claims the folder with mkdir, so the second gets the next one."""
    import rl_zoo3.utils

    log_path = str(tmp_path / "tempo")
    assert train_module.reserve_run_id(log_path, "Env-v0") == 0  # rl-zoo3 adds 1: Env-v0_1
    monkeypatch.setattr(rl_zoo3.utils, "get_latest_run_id", lambda *_: 0)  # a scan made before Env-v0_1 existed
    assert train_module.reserve_run_id(log_path, "Env-v0") == 1
    assert sorted(path.name for path in Path(log_path).iterdir()) == ["Env-v0_1", "Env-v0_2"]


def test_train_py_evaluates_on_the_training_envs_observations(train_module, tmp_path, monkeypatch):
    """rl-zoo3 builds the EvalCallback's env from --eval-env-kwargs; train.py passes the YAML's env_kwargs there."""
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    env = gym.make("BlockSlide-v0", obs_mode="state", action_chunk=10)
    small = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8,
                      backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8))
    env.close()
    small.save(str(tmp_path / "sft.pt"))
    assert train_module.main(["--algo", "flower_rl", "--env", "BlockSlide-v0", "--pretrained", str(tmp_path / "sft.pt"),
                              "-n", "12", "--eval-freq", "6", "--eval-episodes", "1", "-f", str(tmp_path / "logs"),
                              "--hyperparams", "learning_starts:4", "batch_size:4", "buffer_size:100",
                              "demonstrations:None"]) == 0
    from analysis.fig4 import evaluation_runs, summed_rewards

    (run,) = evaluation_runs(tmp_path / "logs", "flower_rl", "BlockSlide-v0")
    steps, rewards, _ = summed_rewards(run)
    assert list(steps) == [6, 12] and rewards.shape == (2,) and set(rewards) <= {0.0, 1.0}


def _yaml_with(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("argv, message", [
    (["-n", "-5"], "--n-timesteps must be >= 0, got -5"),
    (["--eval-episodes", "0"], "--eval-episodes must be >= 1, got 0"),
    (["--eval-freq", "0"], "--eval-freq must be -1 (off) or >= 1, got 0"),
    (["--save-freq", "-3"], "--save-freq must be -1 (off) or >= 1, got -3"),
    (["--threads", "0"], "--threads must be >= 1, got 0"),
    (["--seed", "-1"], "--seed must be >= 0, got -1"),
])
def test_out_of_range_flags_are_refused(train_module, capsys, argv, message):
    with pytest.raises(SystemExit):
        train_module.parse_args(["--algo", "tempo", *argv])
    assert message in capsys.readouterr().err


def test_malformed_configs_are_refused_by_name(train_module, tmp_path, capsys):
    cases = [("syntax.yml", "CalvinReplica-D-v0: {n_timesteps: [1,\n", "is not valid YAML"),
             ("list.yml", "- CalvinReplica-D-v0\n", "must map env ids to dicts"),
             ("scalar.yml", "CalvinReplica-D-v0: 3\n", "must map env ids to dicts"),
             ("budget.yml", "CalvinReplica-D-v0: {n_timesteps: 0}\n", "n_timesteps under CalvinReplica-D-v0 must be")]
    for name, text, message in cases:
        with pytest.raises(SystemExit):
            train_module.parse_args(["--algo", "tempo", "--conf-file", _yaml_with(tmp_path, name, text)])
        err = capsys.readouterr().err
        assert message in err and name in err, (name, err)


def test_rl_zoo3_flags_reach_rl_zoo3_with_its_meanings(train_module, monkeypatch):
    import rl_zoo3.train

    seen = []
    monkeypatch.setattr(rl_zoo3.train, "train", lambda: seen.append(list(sys.argv)))
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    conf = str(ROOT / "zoo_configs" / "tempo.yml")
    assert train_module.main(["--algo", "tempo", "-conf", conf, "--num-threads", "2", "--device", "cpu",
                              "--vec-env", "subproc", "--n-eval-envs", "2", "-uuid", "--verbose", "0",
                              "--log-interval", "10", "--eval-freq", "100",
                              "--env-kwargs", "obs_mode:'state'", "action_chunk:10"]) == 0
    (argv,) = seen
    def value(flag):
        return argv[argv.index(flag) + 1]
    assert value("--conf-file") == conf and value("--num-threads") == "2" and value("--vec-env") == "subproc"
    assert value("--n-eval-envs") == "2" and value("--verbose") == "0" and value("--log-interval") == "10"
    assert "--uuid" in argv and argv[argv.index("--env-kwargs") + 1:][:2] == ["obs_mode:'state'", "action_chunk:10"]
    assert "--eval-env-kwargs" not in argv  # rl-zoo3 evaluates in the command line's env_kwargs then


@pytest.mark.parametrize("argv, message", [(["--env-kwargs", "obs_mode"], "--env-kwargs 'obs_mode': expected KEY:VALUE"),
                                           (["--log-interval", "0"], "--log-interval must be >= 1"),
                                           (["--n-eval-envs", "0"], "--n-eval-envs must be >= 1"),
                                           (["--verbose", "3"], "invalid choice")])
def test_bad_rl_zoo3_flags_are_one_clear_error(train_module, argv, message, capsys):
    with pytest.raises(SystemExit):
        train_module.parse_args(["--algo", "tempo", *argv])
    assert message in capsys.readouterr().err


def test_optimize_runs_rl_zoo3s_search_over_the_documented_space(train_module, tiny_sft_policy, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    logs = tmp_path / "logs"
    assert train_module.main(["--algo", "tempo", "-optimize", "--n-trials", "1", "--n-evaluations", "1",
                              "--n-startup-trials", "1", "-n", "20", "--eval-episodes", "1", "--verbose", "0",
                              "--pretrained", str(tiny_sft_policy), "-f", str(logs), "--hyperparams",
                              "learning_starts:10", "batch_size:8", "buffer_size:200"]) == 0
    (report,) = (logs / "tempo").glob("report_CalvinReplica-D-v0_*.csv")
    import csv

    (row,) = list(csv.DictReader(report.open()))
    from tempo_sb3.zoo import SAMPLERS

    assert row["params_update_ratio"] in ("1:1", "5:1", "10:1") and row["state"] == "COMPLETE"
    assert {f"params_{name}" for name in ("critic_lr", "actor_lr", "bc_alpha", "latent_noise")} <= set(row)
    assert set(SAMPLERS) == {"tempo", "flower_rl"}
