"""TEMPO and FlowerRL in rl-zoo3: ``register()`` adds them to rl-zoo3's algorithm table, and ``python -m
tempo_sb3.zoo SCRIPT ARGS...`` runs one of rl-zoo3's own scripts after registering. The library knows no benchmark:
rl-zoo3's ``--gym-packages envs`` registers the CALVIN replica's env ids, as for any other env package.

    python -m tempo_sb3.zoo train --algo tempo --env CalvinReplica-D-v0 --gym-packages envs \
        -conf zoo_configs/tempo.yml -n 4000
    python -m tempo_sb3.zoo enjoy --algo tempo --env CalvinReplica-D-v0 --gym-packages envs -f logs --exp-id 1 \
        -n 200 --no-render
    python -m tempo_sb3.zoo plot_train --algo tempo --env CalvinReplica-D-v0 -f logs

rl-zoo3's scripts fix their ``--algo`` choices from its table when they parse their arguments, so the table must
hold TEMPO and FlowerRL before the script starts: ``python -m rl_zoo3.train --algo tempo`` alone says "invalid
choice". ``train.py`` remains the project's own entry (resumable runs, config checks, the SFT mode); this module is
for the rl-zoo3 commands a zoo user types from habit.
"""

from __future__ import annotations

import functools
import runpy
import sys
from pathlib import Path

# script name -> rl-zoo3 module run as __main__ (rl-zoo3's ``python -m rl_zoo3.cli`` names, plus its other scripts)
SCRIPTS = {"train": "rl_zoo3.train", "enjoy": "rl_zoo3.enjoy", "record_video": "rl_zoo3.record_video",
           "record_training": "rl_zoo3.record_training", "all_plots": "rl_zoo3.plots.all_plots",
           "plot_train": "rl_zoo3.plots.plot_train", "plot_from_file": "rl_zoo3.plots.plot_from_file"}


def algorithms() -> dict:
    """rl-zoo3's ``--algo`` names of this package's algorithms."""
    from tempo_sb3 import TEMPO, FlowerRL

    return {"tempo": TEMPO, "flower_rl": FlowerRL}


# the constructor arguments of TEMPO and FlowerRL that name files: a YAML gives them relative to its own folder
PATH_KEYS = ("pretrained", "demonstrations")


def resolve_paths(settings: dict, config_file) -> dict:
    """``settings`` (one YAML entry) with each relative path under ``PATH_KEYS`` read from ``config_file``'s folder,
    so that a config means the same files from any working directory (absolute paths are kept)."""
    folder = Path(config_file).resolve().parent

    def resolved(path):
        return path if path is None or Path(path).is_absolute() else str(folder / path)

    out = dict(settings)
    for key in PATH_KEYS:
        if isinstance(out.get(key), str):
            out[key] = resolved(out[key])
        elif isinstance(out.get(key), (list, tuple)):
            out[key] = [resolved(path) if isinstance(path, str) else path for path in out[key]]
    return out


def _with_config_relative_paths(read_hyperparameters):
    """rl-zoo3's ``ExperimentManager.read_hyperparameters`` with this package's file arguments taken relative to
    the YAML file; those given on the command line (``--hyperparams``) stay relative to the working directory."""
    @functools.wraps(read_hyperparameters)
    def read(self):
        hyperparams, saved = read_hyperparameters(self)
        if self.algo in algorithms() and self.config.endswith((".yml", ".yaml")):
            given = self.custom_hyperparams or {}
            from_yaml = resolve_paths({k: v for k, v in hyperparams.items() if k not in given}, self.config)
            hyperparams.update(from_yaml)
            saved.update({key: hyperparams[key] for key in saved})
        return hyperparams, saved

    read.resolves_config_paths = True
    return read


def sample_post_training(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict:
    """``-optimize``'s search space (rl-zoo3's Optuna support) for FlowerRL, and TEMPO's but for its ratio: the
    critic's and the actors' step sizes, the BC anchor's weight and the critic warm-up of the recipe
    (tempo_sb3/recipe.py), and the exploration noise in z and in the chunk. Names are the constructor's keywords."""
    return {"critic_lr": trial.suggest_float("critic_lr", 1e-5, 1e-3, log=True),
            "actor_lr": trial.suggest_float("actor_lr", 3e-6, 3e-4, log=True),
            "bc_alpha": trial.suggest_float("bc_alpha", 0.005, 0.5, log=True),
            "actor_warmup_steps": trial.suggest_categorical("actor_warmup_steps", [0, 500, 1000, 2000]),
            "latent_noise": trial.suggest_float("latent_noise", 0.0, 0.2),
            "action_noise_std": trial.suggest_float("action_noise_std", 0.0, 0.3)}


def sample_tempo(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict:
    """``sample_post_training`` plus TEMPO's update ratio rho = f_a / f_s among the paper's Table III values."""
    return {**sample_post_training(trial, n_actions, n_envs, additional_args),
            "update_ratio": trial.suggest_categorical("update_ratio", ["1:1", "5:1", "10:1"])}


SAMPLERS = {"tempo": sample_tempo, "flower_rl": sample_post_training}


def register() -> None:
    """Put TEMPO and FlowerRL into ``rl_zoo3.ALGOS`` (the one table its train, enjoy and record scripts read) and
    their search spaces into its Optuna tables (``-optimize``), and have their YAML entries' file paths read
    relative to the YAML. Calling it again changes nothing."""
    import rl_zoo3
    from rl_zoo3.exp_manager import ExperimentManager

    rl_zoo3.ALGOS.update(algorithms())
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER  # the tables -optimize reads

    HYPERPARAMS_SAMPLER.update(SAMPLERS)
    HYPERPARAMS_CONVERTER.update({name: dict for name in SAMPLERS})  # a trial's parameters are the keywords
    if not getattr(ExperimentManager.read_hyperparameters, "resolves_config_paths", False):
        ExperimentManager.read_hyperparameters = _with_config_relative_paths(ExperimentManager.read_hyperparameters)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        prog = "tempo-zoo" if Path(sys.argv[0]).name == "tempo-zoo" else "python -m tempo_sb3.zoo"
        print(f"usage: {prog} SCRIPT [ARGS...]  (ARGS are the rl-zoo3 script's own)\n")
        print(__doc__.strip())
        print(f"\nscripts: {', '.join(SCRIPTS)}")
        return 0 if argv else 2
    script, rest = argv[0], argv[1:]
    if script not in SCRIPTS:
        print(f"tempo_sb3.zoo: unknown script {script!r}; expected one of {', '.join(SCRIPTS)}", file=sys.stderr)
        return 2
    register()
    sys.argv = [f"{SCRIPTS[script]}", *rest]
    runpy.run_module(SCRIPTS[script], run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
