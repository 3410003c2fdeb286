"""The paper's Fig. 4 for the real-robot replicas: evaluation reward against training steps, and rollout frames.

    python -m analysis.fig4 curves --log-folder runs/fig4 --out docs/fig4_rewards.png
    python -m analysis.fig4 frames --model TEMPO runs/fig4/tempo/BlockSlide-v0_1/BlockSlide-v0.zip \\
        --model FlowerRL runs/fig4/flower_rl/BlockSlide-v0_1/BlockSlide-v0.zip --env BlockSlide-v0 \\
        --out docs/fig4_frames_blockslide.png

``curves`` reads the ``evaluations.npz`` that SB3's EvalCallback writes into each rl-zoo3 run folder
(``train.py --eval-freq K --eval-episodes 20``: every K steps, 20 evaluation trials of the deterministic policy).
The plotted value is the binary reward summed over the trials (the number of successes); the curve of an algorithm
is the mean over its seeds (the run folders ``LOG/ALGO/ENV_N``), the band ± 1 standard deviation. An optional
``--start ENV JSON`` (``evaluate.py --env ENV --trials 20 --json``) puts the pretrained policy at step 0.

``frames`` runs one episode of each model from the same reset seed and draws a strip of third-person frames.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from analysis.plots import pyplot, save_figure

ALGORITHMS = {"tempo": "TEMPO", "flower_rl": "FlowerRL"}
TASKS = ("BlockSlide-v0", "CarRetrieval-v0")


def evaluation_runs(log_folder, algo: str, env_id: str) -> list[Path]:
    """The run folders of ``algo`` on ``env_id`` that hold an ``evaluations.npz``, in run order."""
    folder = Path(log_folder) / algo
    runs = sorted(folder.glob(f"{env_id}_*"), key=lambda p: int(p.name.rsplit("_", 1)[1]))
    return [run for run in runs if (run / "evaluations.npz").is_file()]


def summed_rewards(run: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """(timesteps, reward summed over the trials of each evaluation, trials per evaluation) of one run."""
    data = np.load(run / "evaluations.npz")
    return data["timesteps"], data["results"].sum(axis=1), int(data["results"].shape[1])


def seed_mean_std(runs: list[Path], start: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Mean and std over seeds at the evaluation steps all of them reached, the trial count, and step 0 if given."""
    curves = [summed_rewards(run) for run in runs]
    trials = {c[2] for c in curves}
    if len(trials) != 1:
        raise ValueError(f"the runs {list(map(str, runs))} evaluated different numbers of trials: {sorted(trials)}")
    n = min(len(c[0]) for c in curves)
    steps = curves[0][0][:n]
    if any(not np.array_equal(c[0][:n], steps) for c in curves):
        raise ValueError(f"the runs {list(map(str, runs))} were evaluated at different steps")
    values = np.stack([c[1][:n] for c in curves]).astype(float)
    mean, std = values.mean(0), values.std(0)
    if start is not None:
        steps, mean, std = np.r_[0, steps], np.r_[start, mean], np.r_[0.0, std]
    return steps, mean, std, trials.pop()


def plot_curves(log_folder, out, starts: dict[str, float] | None = None, tasks=TASKS, title: str | None = None) -> Path:
    starts = starts or {}
    fig, axes = pyplot().subplots(1, len(tasks), figsize=(5.2 * len(tasks), 3.6), squeeze=False)
    for ax, env_id in zip(axes[0], tasks):
        drawn = 0
        for algo, label in ALGORITHMS.items():
            runs = evaluation_runs(log_folder, algo, env_id)
            if not runs:
                continue
            steps, mean, std, trials = seed_mean_std(runs, starts.get(env_id))
            ax.plot(steps, mean, marker="o", label=f"{label} ({len(runs)} seed{'s' * (len(runs) > 1)})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
            ax.set_ylim(-0.5, trials + 0.5)
            ax.set_ylabel(f"reward summed over {trials} trials")
            drawn += 1
        if not drawn:
            raise ValueError(f"{log_folder}: no evaluations.npz for {env_id} under {list(ALGORITHMS)}")
        ax.set_title(env_id)
        ax.set_xlabel("training steps (chunks)")
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    return save_figure(fig, out)


def rollout_frames(model_path, env_id: str, seed: int, n_frames: int, resolution: int = 160) -> tuple[list, bool]:
    """Third-person frames of one deterministic episode of a saved model (``n_frames`` evenly spaced chunks)."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from envs.evaluation import ChunkPolicy, env_settings
    from tempo_sb3.policies import load_model

    saved = load_model(model_path)
    settings = env_settings(saved)
    env = gym.make(env_id, obs_mode=settings["obs_mode"], action_chunk=settings["action_chunk"],
                   **settings.get("resolutions", {}))
    from envs.calvin import render_static
    from envs.realworld import STATIC_CAMERA as POSE
    from envs.sim import Camera

    # the picture comes from a camera of its own, larger than the policy's, at the third-person camera's pose
    camera = Camera(env.unwrapped.p, resolution, POSE["fov"], POSE["near"], POSE["far"])
    try:
        policy = ChunkPolicy(saved, env)
        obs, _ = env.reset(seed=seed)
        frames = [render_static(camera, POSE)]
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            frames.append(render_static(camera, POSE))
    finally:
        env.close()
    picks = np.linspace(0, len(frames) - 1, n_frames).round().astype(int)
    return [(int(k), frames[k]) for k in picks], bool(terminated)


def plot_frames(models: dict[str, str], env_id: str, out, seed: int = 0, n_frames: int = 6) -> Path:
    fig, axes = pyplot().subplots(len(models), n_frames, figsize=(2.2 * n_frames, 2.7 * len(models)), squeeze=False)
    for row, (label, path) in zip(axes, models.items()):
        frames, success = rollout_frames(path, env_id, seed, n_frames)
        for ax, (chunk, image) in zip(row, frames):
            ax.imshow(image)
            ax.set_xticks([]), ax.set_yticks([])
            ax.set_title(f"chunk {chunk}", fontsize=9)
        row[0].set_ylabel(f"{label}\n{'success' if success else 'failure'}", fontsize=10)
    fig.suptitle(f"{env_id}, reset seed {seed}")
    return save_figure(fig, out, dpi=110)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m analysis.fig4", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    curves = commands.add_parser("curves", help="evaluation reward against training steps, mean ± std over seeds")
    curves.add_argument("--log-folder", type=Path, required=True, help="the rl-zoo3 log folder (train.py -f)")
    curves.add_argument("--start", nargs=2, action="append", default=[], metavar=("ENV", "JSON"),
                        help="evaluate.py --env ENV --json output of the pretrained policy, drawn at step 0")
    curves.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS), help="one axis per task")
    curves.add_argument("--title", default=None, help="a title over the axes")
    curves.add_argument("--out", type=Path, required=True, help="PNG to write")
    frames = commands.add_parser("frames", help="a strip of third-person frames per model, one episode each")
    frames.add_argument("--model", nargs=2, action="append", required=True, metavar=("LABEL", "PATH"))
    frames.add_argument("--env", choices=TASKS, required=True)
    frames.add_argument("--seed", type=int, default=0, help="reset seed of the episode (the same for every model)")
    frames.add_argument("--frames", type=int, default=6, help="frames per strip")
    frames.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    try:
        if args.command == "curves":
            starts = {}
            for env_id, path in args.start:
                if env_id not in TASKS:
                    raise ValueError(f"--start {env_id}: expected one of {list(TASKS)}")
                try:
                    starts[env_id] = float(json.loads(Path(path).read_text())["summed_reward"])
                except (KeyError, TypeError, json.JSONDecodeError):
                    raise ValueError(f"--start {path}: not the JSON of evaluate.py --env ... --json") from None
            written = plot_curves(args.log_folder, args.out, starts, args.tasks, args.title)
        else:
            if args.frames < 2:
                raise ValueError(f"--frames must be at least 2, got {args.frames}")
            written = plot_frames(dict(args.model), args.env, args.out, args.seed, args.frames)
    except (ValueError, OSError) as error:
        parser.error(str(error))
    print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
