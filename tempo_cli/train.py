#!/usr/bin/env python
"""Train on the CALVIN replica: SFT of a VLAPolicy from demonstrations, then TEMPO or FlowerRL post-training.

    python -m envs.demos --scenes A B C --episodes 80 --out data/markov_abc --expert markov \\
        --action-reference clamped --layout-obs                                    # record demonstrations
    python train.py --algo sft --demos data/markov_abc --backbone state --targets expert --layout-mixing \\
        --out runs/sft/markov_abc --minutes 30
    python train.py --algo tempo --env CalvinReplica-D-v0 --conf-file zoo_configs/tempo.yml \\
        --pretrained runs/sft/markov_abc/policy.pt --seed 0 --tensorboard-log runs/tb  # (default: the committed base)
    python evaluate.py --model logs/tempo/CalvinReplica-D-v0_1/CalvinReplica-D-v0.zip --n-chains 1000 --workers 2

SFT: rerunning the same command resumes from the run's checkpoint. TEMPO / FlowerRL run through rl-zoo3's
experiment manager (``rl_zoo3.train``, with these algorithms registered): its YAML configs, EvalCallback
(``--eval-freq``), CheckpointCallback (``--save-freq``), continuing a run (``-i model.zip``, with the replay buffer
next to it when saved with ``--save-replay-buffer``) and TensorBoard (``--tensorboard-log``) work as for SB3's own
algorithms; logs go to ``--log-folder``/ALGO/ENV_N. TensorBoard: ``tensorboard --logdir runs``. rl-zoo3's own flags
``-conf``, ``--num-threads``, ``--env-kwargs``, ``--vec-env``, ``--n-eval-envs``, ``--device``, ``-uuid``,
``--verbose`` and ``--log-interval`` are passed to it with its meanings; a YAML's file paths are read from its folder.
``-optimize`` runs rl-zoo3's Optuna search over ``tempo_sb3.zoo.SAMPLERS`` (learning rates, the BC anchor, the
critic warm-up, exploration noise, and TEMPO's rho) with its ``--n-trials``, ``--sampler``, ``--pruner``, ...
With ``--checkpoint-freq N`` a TEMPO / FlowerRL run keeps resume checkpoints (model, both buffers, counters; the
last two, every N chunks; ``tempo_sb3/resume.py``): rerunning the same command after a kill continues the newest
one in the same run folder, to the same budget.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import sys
from pathlib import Path

from rich.console import Console

from tempo_cli import ZOO_CONFIGS

ALGOS = ("sft", "tempo", "flower_rl")
ZOO_KEYS = frozenset({"n_timesteps", "policy", "n_envs", "normalize", "frame_stack", "env_wrapper", "vec_env_wrapper",
                      "callback", "env_kwargs", "monitor_kwargs", "noise_type", "noise_std", "policy_kwargs",
                      "replay_buffer_class", "replay_buffer_kwargs", "learning_rate"})


def rl_algorithms() -> dict:
    from tempo_sb3.zoo import algorithms

    return algorithms()


def check_config(path: Path, env_id: str, algo: str) -> dict:
    """The YAML entry for ``env_id``, its file paths read from the YAML's folder (as rl-zoo3 reads them once
    ``tempo_sb3.zoo.register()`` ran); any key that is neither rl-zoo3's nor the algorithm's is a ValueError."""
    import yaml

    from tempo_sb3.zoo import resolve_paths

    if not path.is_file():
        raise ValueError(f"config file {path} does not exist")
    try:
        config = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise ValueError(f"{path} is not valid YAML ({error})") from error
    if not isinstance(config, dict) or not all(isinstance(entry, dict) for entry in config.values()):
        raise ValueError(f"{path} must map env ids to dicts of settings (rl-zoo3's format)")
    if env_id not in config:
        raise ValueError(f"{path} has no entry for {env_id}; it has {sorted(config)}")
    unknown = sorted(set(config[env_id]) - accepted_keys(algo))
    if unknown:
        raise ValueError(f"{path}: unknown keys for {algo} under {env_id}: {unknown}")
    budget = config[env_id].get("n_timesteps", 1)
    if isinstance(budget, bool) or not isinstance(budget, (int, float)) or budget < 1:
        raise ValueError(f"{path}: n_timesteps under {env_id} must be a positive number of steps, got {budget!r}")
    return resolve_paths(config[env_id], path)


def accepted_keys(algo: str) -> set:
    """rl-zoo3's own YAML keys and the algorithm's constructor arguments."""
    import inspect

    from tempo_sb3.collector import LatentCollector
    from tempo_sb3.recipe import SWITCHES

    accepted = set(ZOO_KEYS) | set(SWITCHES)
    for klass in (rl_algorithms()[algo], LatentCollector):
        accepted |= set(inspect.signature(klass.__init__).parameters) - {"self", "policy", "env", "kwargs",
                                                                          "recipe_switches"}
    return accepted


def check_overrides(overrides, algo: str) -> None:
    """``--hyperparams`` entries must be KEY:VALUE with a key the YAML could hold."""
    for item in overrides:
        key = item.split(":", 1)[0]
        if ":" not in item or key not in accepted_keys(algo):
            raise ValueError(f"--hyperparams {item!r}: expected KEY:VALUE with KEY one of {algo}'s settings")


def reserve_run_id(log_path: str, env_name) -> int:
    """Claim the next ``ENV_N`` run folder under ``log_path`` atomically and return N - 1 (what rl-zoo3 adds 1 to).

    rl-zoo3 picks N as the highest existing N plus one and creates the folder later, so two runs started into one
    ``--log-folder`` within a second took the same N and overwrote each other's model and evaluations. Here N's
    folder is made with ``mkdir``, which only one process can win; a loser tries N + 1.
    """
    from rl_zoo3.utils import get_latest_run_id

    run_id = get_latest_run_id(log_path, env_name) + 1
    Path(log_path).mkdir(parents=True, exist_ok=True)
    while True:
        try:
            (Path(log_path) / f"{env_name}_{run_id}").mkdir()
            return run_id - 1
        except FileExistsError:
            run_id += 1


def run_fingerprint(args) -> str:
    """What makes two train.py commands the same run (for resuming): everything that changes what it trains."""
    from tempo_sb3.resume import command_fingerprint

    def content(path):
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None

    return command_fingerprint(dict(algo=args.algo, env=args.env, config=content(args.conf_file),
                                    hyperparams=list(args.hyperparams), pretrained=content(args.pretrained),
                                    trained_agent=content(args.trained_agent), seed=args.seed,
                                    n_timesteps=args.n_timesteps, eval_freq=args.eval_freq,
                                    eval_episodes=args.eval_episodes,
                                    **({"env_kwargs": list(args.env_kwargs)} if args.env_kwargs else {})))


def resumable_zoo(args, manager_class):
    """Make rl-zoo3's experiment manager keep resume checkpoints and, where an unfinished run of the same command
    has one, continue it in its own folder (``tempo_sb3/resume.py``). Returns the run-id function for rl-zoo3 and
    (N, checkpoint) of the run continued, or None; ``run_zoo`` puts the manager's methods back afterwards."""
    from tempo_sb3.resume import (RESUME_FOLDER, CheckpointEvery, find_resumable, mark_finished, mark_run)

    fingerprint = run_fingerprint(args)
    log_path = str(Path(args.log_folder) / args.algo)
    found = None if args.trained_agent else find_resumable(log_path, args.env, fingerprint)

    def run_id(path, env_name) -> int:  # rl-zoo3 names the folder ENV_(id + 1)
        if found is not None:
            return found[0] - 1
        claimed = reserve_run_id(path, env_name)
        mark_run(Path(path) / f"{env_name}_{claimed + 1}", fingerprint)
        return claimed

    create_callbacks, learn, save = (manager_class.create_callbacks, manager_class.learn,
                                     manager_class.save_trained_model)

    def with_checkpoints(manager):
        create_callbacks(manager)
        manager.callbacks.append(CheckpointEvery(Path(manager.save_path) / RESUME_FOLDER, args.checkpoint_freq,
                                                 manager.n_timesteps))

    def learn_the_rest(manager, model):
        if found is not None:  # the budget is the run's own: go on from the checkpoint's step, counters kept
            remaining, original = max(manager.n_timesteps - model.num_timesteps, 0), model.learn
            Console(stderr=True).print(f"continuing {manager.save_path} from step {model.num_timesteps} "
                                       f"({found[1]}), {remaining} steps to go")
            # on the class, for this call only: an attribute of the model would be saved with it
            klass, own = type(model), "learn" in type(model).__dict__
            klass.learn = lambda self, _total, **kwargs: original.__func__(self, remaining,
                                                                           reset_num_timesteps=False, **kwargs)
            try:
                return learn(manager, model)
            finally:
                if own:
                    klass.learn = original.__func__
                else:
                    del klass.learn
        learn(manager, model)

    def save_and_close(manager, model):
        save(manager, model)
        if model.num_timesteps >= manager.n_timesteps:  # not after a Ctrl-C, which rl-zoo3 also saves at
            mark_finished(Path(manager.save_path))

    manager_class.create_callbacks, manager_class.learn = with_checkpoints, learn_the_rest
    manager_class.save_trained_model = save_and_close
    return run_id, found


def run_zoo(args) -> int:
    """Register TEMPO / FlowerRL with rl-zoo3 and hand the run to its experiment manager."""
    import rl_zoo3.exp_manager
    import rl_zoo3.train

    from tempo_sb3.zoo import register

    register()  # TEMPO and FlowerRL into rl_zoo3.ALGOS, the table rl_zoo3.train and its experiment manager read
    rl_zoo3.exp_manager.get_latest_run_id = reserve_run_id  # its only use: naming this run's folder
    found, manager = None, rl_zoo3.exp_manager.ExperimentManager
    methods = {name: getattr(manager, name) for name in ("create_callbacks", "learn", "save_trained_model")}
    if args.checkpoint_freq > 0:
        rl_zoo3.exp_manager.get_latest_run_id, found = resumable_zoo(args, manager)
    argv = ["rl_zoo3", "--algo", args.algo, "--env", args.env, "--conf-file", str(args.conf_file),
            "--gym-packages", "envs", "--seed", str(args.seed), "--eval-freq", str(args.eval_freq),
            "--eval-episodes", str(args.eval_episodes), "--save-freq", str(args.save_freq),
            "--log-folder", str(args.log_folder), "--num-threads", str(args.threads), "--device", args.device,
            "--vec-env", args.vec_env, "--n-eval-envs", str(args.n_eval_envs), "--verbose", str(args.verbose),
            "--log-interval", str(args.log_interval)]
    if args.uuid:
        argv += ["--uuid"]
    if args.optimize_hyperparameters:
        argv += ["-optimize", "--n-trials", str(args.n_trials), "--n-jobs", str(args.n_jobs), "--sampler",
                 args.sampler, "--pruner", args.pruner, "--n-startup-trials", str(args.n_startup_trials),
                 "--no-optim-plots"]
        argv += ["--n-evaluations", str(args.n_evaluations)] if args.n_evaluations else []
        argv += ["--storage", args.storage] if args.storage else []
        argv += ["--study-name", args.study_name] if args.study_name else []
    if args.env_kwargs:
        argv += ["--env-kwargs", *args.env_kwargs]  # rl-zoo3 builds the evaluation env from these as well
    elif args.eval_freq > 0 or args.optimize_hyperparameters:  # (a search evaluates every trial)
        # rl-zoo3 2.9 builds the EvalCallback's env from the command line's --env-kwargs only, not from the YAML's
        # env_kwargs: without this the evaluation env would have other observations than the training env.
        env_kwargs = check_config(args.conf_file, args.env, args.algo).get("env_kwargs") or {}
        if env_kwargs:
            argv += ["--eval-env-kwargs", *(f"{key}:{value!r}" for key, value in env_kwargs.items())]
    if args.tensorboard_log:
        argv += ["--tensorboard-log", str(args.tensorboard_log)]
    if args.trained_agent or found is not None:
        # rl-zoo3 loads replay_buffer.pkl from beside the zip, which is where a resume checkpoint keeps it
        argv += ["--trained-agent", str(args.trained_agent or found[1] / "model.zip")]
    if args.n_timesteps:
        argv += ["--n-timesteps", str(args.n_timesteps)]
    if args.save_replay_buffer:
        argv += ["--save-replay-buffer"]
    if args.progress:
        argv += ["--progress"]
    overrides = list(args.hyperparams)
    if args.pretrained is not None:
        overrides.append(f"pretrained:{str(args.pretrained)!r}")
    if overrides:
        argv += ["--hyperparams", *overrides]
    sys.argv = argv
    try:
        rl_zoo3.train.train()
    finally:
        for name, method in methods.items():
            setattr(manager, name, method)
    return 0


def json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON ({error})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not a JSON object")
    return value


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=ALGOS, required=True, help="what to train")
    sft = parser.add_argument_group("sft")
    sft.add_argument("--demos", nargs="+", type=Path, help="recording folders (envs.demos output)")
    sft.add_argument("--backbone", choices=("state", "rgb"), default="state", help="VLAPolicy backbone")
    sft.add_argument("--out", type=Path, help="run folder: checkpoint, TensorBoard, policy.pt")
    sft.add_argument("--steps", type=int, default=20_000, help="gradient steps")
    sft.add_argument("--minutes", type=float, default=None, help="stop after this much training time")
    sft.add_argument("--batch-size", type=int, default=128)
    sft.add_argument("--lr", type=float, default=3e-4)
    sft.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                     help="after the warm-up: constant, or cosine decay to 5%% of --lr at --steps")
    sft.add_argument("--policy-kwargs", type=json_object, default={},
                     help='VLAPolicy kwargs as JSON, e.g. \'{"backbone_kwargs": {"hidden": 512}}\'')
    sft.add_argument("--ema", type=float, default=None, help="EMA decay of the exported weights (e.g. 0.999)")
    sft.add_argument("--action-history", type=int, default=0,
                     help="state backbone: the policy also sees the last N actions sent (0: CALVIN's observation)")
    sft.add_argument("--paraphrases", type=int, default=None,
                     help="train on the first N training paraphrases of each task (default: all 12; 6: the "
                          "original six, what the earliest SFT studies in docs/results.md trained on)")
    sft.add_argument("--lang-noise", type=float, default=0.0,
                     help="norm of Gaussian noise on the (unit) instruction embedding, so held-out paraphrases land "
                          "among the training ones (0: off)")
    sft.add_argument("--lang-shift", type=float, default=0.0,
                     help="add this times a rewording (the difference of two training paraphrases of a random task) "
                          "to each instruction embedding, renormalised (0: off)")
    sft.add_argument("--targets", choices=("executed", "expert"), default="executed",
                     help="what a frame is trained toward: the actions as executed (successful segments, perturbed "
                          "chunks left out) or the Markov expert's label at every frame (recordings made with "
                          "--expert markov, e.g. DAgger rounds)")
    sft.add_argument("--no-layout", action="store_true",
                     help="leave the recordings' layout_obs out of the policy's observation (CALVIN's own state)")
    sft.add_argument("--layout-mixing", action="store_true",
                     help="in each batch, the layout parts a sample's task does not depend on stand where they stood "
                          "in a random frame (most often another scene's), so the policy cannot read the scene off "
                          "the whole layout")
    sft.add_argument("--expert", choices=("flow", "mse"), default="flow",
                     help="the action expert: FLOWER's rectified flow, or a regression chunk head (the fast baseline)")
    sft.add_argument("--standardize-actions", action="store_true",
                     help="the expert works in per-dimension standardised action units (saved with the policy)")
    sft.add_argument("--mask-padding", action="store_true",
                     help="leave a chunk's 'hold still' steps past its segment's end out of the loss")
    sft.add_argument("--task-bottleneck", action="store_true",
                     help="state backbone: read the instruction through a classifier over the recorded tasks, so "
                          "a reworded sentence it recognises acts like its task's training wording")
    sft.add_argument("--task-loss", type=float, default=0.0,
                     help="weight of the bottleneck classifier's cross-entropy against each sample's task")
    sft.add_argument("--init-from", type=Path, default=None,
                     help="start a fresh run from this policy.pt's weights (a task bottleneck added now keeps its "
                          "start)")
    parser.add_argument("--save-freq", type=int, default=None,
                        help="checkpoint every N steps (sft: default 1000; tempo/flower_rl: CheckpointCallback, off)")
    parser.add_argument("--threads", "--num-threads", type=int, default=None, help="torch threads (sft: 2, rl: 1)")
    rl = parser.add_argument_group("tempo / flower_rl (rl-zoo3)")
    rl.add_argument("--env", default="CalvinReplica-D-v0", help="environment id")
    rl.add_argument("-conf", "--conf-file", type=Path, default=None, help="rl-zoo3 YAML (default zoo_configs/ALGO.yml)")
    rl.add_argument("--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE",
                    help="env constructor arguments, replacing the YAML's env_kwargs (rl-zoo3's meaning); the "
                         "evaluation env gets them too")
    rl.add_argument("--vec-env", choices=("dummy", "subproc"), default="dummy", help="rl-zoo3's VecEnv type")
    rl.add_argument("--n-eval-envs", type=int, default=1, help="envs of the EvalCallback")
    rl.add_argument("--device", default="cpu", help="torch device of the model (rl-zoo3's --device)")
    rl.add_argument("-uuid", "--uuid", action="store_true", help="a unique suffix on the run folder (rl-zoo3)")
    rl.add_argument("--verbose", type=int, choices=(0, 1, 2), default=1, help="SB3 verbosity")
    rl.add_argument("--log-interval", type=int, default=-1,
                    help="episodes between log dumps (-1: the algorithm's default; rl-zoo3's meaning)")
    rl.add_argument("--pretrained", type=Path, default=None, help="the SFT policy.pt to post-train (overrides YAML)")
    rl.add_argument("-tb", "--tensorboard-log", default="", help="TensorBoard folder")
    rl.add_argument("--eval-freq", type=int, default=-1, help="EvalCallback every N steps (-1: off)")
    rl.add_argument("--eval-episodes", type=int, default=5, help="instructions per evaluation")
    rl.add_argument("-i", "--trained-agent", default="", help="a saved model.zip to continue training")
    rl.add_argument("-n", "--n-timesteps", type=int, default=0, help="override the YAML's n_timesteps")
    rl.add_argument("--save-replay-buffer", action="store_true", help="save both buffers next to the model")
    rl.add_argument("--checkpoint-freq", type=int, default=-1,
                    help="keep resume checkpoints (model, both buffers, counters) every N chunks; rerunning the "
                         "same command continues the newest (-1: off)")
    search = parser.add_argument_group("tempo / flower_rl hyperparameter search (rl-zoo3's -optimize, Optuna)")
    search.add_argument("-optimize", "--optimize-hyperparameters", action="store_true",
                        help="search tempo_sb3.zoo.SAMPLERS' space instead of training once")
    search.add_argument("--n-trials", type=int, default=10, help="trials of the search")
    search.add_argument("--n-jobs", type=int, default=1, help="trials run at once")
    search.add_argument("--sampler", choices=("random", "tpe", "auto"), default="tpe")
    search.add_argument("--pruner", choices=("halving", "median", "none"), default="median")
    search.add_argument("--n-startup-trials", type=int, default=10, help="random trials before the sampler's")
    search.add_argument("--n-evaluations", type=int, default=None, help="evaluations per trial (pruning points)")
    search.add_argument("--storage", default=None, help="Optuna storage (a .log file or a database URL)")
    search.add_argument("--study-name", default=None, help="Optuna study name")
    rl.add_argument("-f", "--log-folder", type=Path, default=Path("logs"), help="rl-zoo3 log folder")
    rl.add_argument("--progress", action="store_true", help="progress bar")
    rl.add_argument("-params", "--hyperparams", nargs="+", default=[], metavar="KEY:VALUE",
                    help="override YAML entries, rl-zoo3 style (e.g. batch_size:64 learning_starts:200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    for flag, value, low in (("--n-timesteps", args.n_timesteps, 0), ("--eval-episodes", args.eval_episodes, 1),
                             ("--seed", args.seed, 0), ("--threads", args.threads, 1),
                             ("--n-eval-envs", args.n_eval_envs, 1), ("--n-trials", args.n_trials, 1),
                             ("--n-jobs", args.n_jobs, 1), ("--n-startup-trials", args.n_startup_trials, 0),
                             ("--n-evaluations", args.n_evaluations, 1)):
        if value is not None and value < low:
            parser.error(f"{flag} must be >= {low}, got {value}")
    for flag, value in (("--eval-freq", args.eval_freq), ("--save-freq", args.save_freq),
                        ("--checkpoint-freq", args.checkpoint_freq)):
        if value is not None and value != -1 and value < 1:
            parser.error(f"{flag} must be -1 (off) or >= 1, got {value}")
    if args.algo == "sft":
        if not args.demos or args.out is None:
            parser.error("--algo sft needs --demos and --out")
        args.save_freq = args.save_freq or 1000
        args.threads = args.threads or 2
    else:
        args.save_freq = -1 if args.save_freq is None else args.save_freq
        args.threads = args.threads or 1
        args.conf_file = args.conf_file or ZOO_CONFIGS / f"{args.algo}.yml"
        if args.pretrained is not None and not args.pretrained.is_file():
            parser.error(f"--pretrained {args.pretrained}: no such file")
        if args.optimize_hyperparameters and importlib.util.find_spec("pandas") is None:
            parser.error("-optimize needs pandas for rl-zoo3's report of the search: pip install 'tempo-sb3[optimize]'")
        if args.optimize_hyperparameters and args.checkpoint_freq > 0:
            parser.error("-optimize runs many short trials; --checkpoint-freq (resuming one run) does not apply")
        bad = [item for item in args.env_kwargs if ":" not in item or not item.split(":", 1)[0]]
        if bad:
            parser.error(f"--env-kwargs {bad[0]!r}: expected KEY:VALUE")
        if args.log_interval == 0 or args.log_interval < -2:
            parser.error(f"--log-interval must be >= 1, or -1 (default) / -2 (off), got {args.log_interval}")
        try:
            check_config(args.conf_file, args.env, args.algo)
            check_overrides(args.hyperparams, args.algo)
        except ValueError as error:
            parser.error(str(error))
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.algo != "sft":
        return run_zoo(args)
    import envs  # noqa: F401  (registers the env ids the recordings name)
    from tempo_sb3.sft import SFTConfig, train_sft

    config = SFTConfig(demos=[str(d) for d in args.demos], out=str(args.out), backbone=args.backbone,
                       steps=args.steps, minutes=args.minutes, batch_size=args.batch_size, lr=args.lr, ema=args.ema,
                       lr_schedule=args.lr_schedule, lang_noise=args.lang_noise,
                       lang_shift=args.lang_shift, action_history=args.action_history,
                       paraphrases=args.paraphrases, targets=args.targets,
                       layout_obs=False if args.no_layout else None, layout_mixing=args.layout_mixing,
                       expert=args.expert,
                       standardize_actions=args.standardize_actions, mask_padding=args.mask_padding,
                       task_bottleneck=args.task_bottleneck, task_loss=args.task_loss,
                       init_from=None if args.init_from is None else str(args.init_from),
                       policy_kwargs=args.policy_kwargs, save_every=args.save_freq, seed=args.seed,
                       threads=args.threads)
    try:
        summary = train_sft(config, progress=not args.no_progress)
    except (ValueError, FloatingPointError) as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return 2
    Console().print_json(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
