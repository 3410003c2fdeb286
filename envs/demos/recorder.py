"""The recorder: a play recording or per-task demonstration sets (``record``), one shard per episode
(envs/demos/episodes.py records an episode; envs/demos/format.py writes it), resumed where it stopped.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from envs.chains import CHAIN_TASK_NAMES
from envs.checks import non_negative_int, positive_int
from envs.demos.episodes import SCENES, TrainStarts, record_play_episode, record_task_demo
from envs.demos.format import FORMAT, MANIFEST, Episode, add_shard, check_out_dir, read_manifest, write_manifest
from envs.demos.perturbation import PolicyDriver
from envs.sim import MAX_RESOLUTION, MIN_RESOLUTION


# --- a recording ---------------------------------------------------------------------------------------------------
def _config(scenes, seed, static_resolution, gripper_resolution, subtasks_per_episode, noise, tasks, demos,
            skills) -> dict:
    """Everything that decides the content of a shard: a resumed recording must have the same."""
    config = dict(format=FORMAT, mode="play" if tasks is None else "task", scenes=list(scenes), seed=int(seed),
                  static_resolution=int(static_resolution), gripper_resolution=int(gripper_resolution),
                  noise=float(noise), skills=sorted(skills))
    if tasks is None:
        config["subtasks_per_episode"] = int(subtasks_per_episode)
    else:
        config.update(tasks=list(tasks), demos_per_task=int(demos))
    return config


def validate(scenes, episodes, seed, static_resolution, gripper_resolution, subtasks_per_episode, noise, tasks,
             demos, skills) -> tuple[tuple[str, ...], tuple[str, ...] | None]:
    """ValueError naming the first bad argument; returns (scenes, tasks) normalised."""
    scenes = (scenes,) if isinstance(scenes, str) else tuple(scenes)
    if not scenes:
        raise ValueError("scenes: give at least one scene")
    for scene in scenes:
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}; expected some of {list(SCENES)}")
    non_negative_int("seed", seed)
    for name, value in (("static_resolution", static_resolution), ("gripper_resolution", gripper_resolution)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not (
                MIN_RESOLUTION <= value <= MAX_RESOLUTION):
            raise ValueError(f"{name}={value!r}: expected an int in [{MIN_RESOLUTION}, {MAX_RESOLUTION}]")
    if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0.0 <= noise <= 1.0:
        raise ValueError(f"noise={noise!r}: expected a probability in [0, 1]")
    if tasks is None:
        positive_int("episodes", episodes)
        positive_int("subtasks_per_episode", subtasks_per_episode)
        if demos is not None:
            raise ValueError("demos is for the per-task mode: give tasks too")
        return scenes, None
    tasks = (tasks,) if isinstance(tasks, str) else tuple(tasks)
    if tuple(tasks) == ("all",):
        tasks = tuple(t for t in CHAIN_TASK_NAMES if t in skills)
    if not tasks:
        raise ValueError("tasks: give at least one task")
    for task in tasks:
        if task not in CHAIN_TASK_NAMES:
            raise ValueError(f"unknown task {task!r}; expected one of the 34 CALVIN tasks or 'all'")
    missing = [t for t in tasks if t not in skills]
    if missing:
        raise ValueError(f"no skill yet for task(s) {missing} in the chosen expert")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks repeat: {list(tasks)}")
    if episodes is not None:
        raise ValueError("episodes is for play data; with tasks give demos (demonstrations per task)")
    positive_int("demos", demos)
    return scenes, tasks


EXPERTS = ("scripted", "markov")  # envs.experts.ScriptedExpert, envs.experts.markov.MarkovExpert


def _make_env(scene: str, static_resolution: int, gripper_resolution: int, **env_options):
    return gym.make(f"CalvinReplica-{scene}-v0", obs_mode="rgb", static_resolution=static_resolution,
                    gripper_resolution=gripper_resolution, chains="train", **env_options).unwrapped


def _progress(disable: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from envs.progress import LoggedProgress

    columns = (TextColumn("[bold]episodes"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[frames]} frames, {task.fields[fps]:.0f} frames/s"), TimeElapsedColumn(),
               TimeRemainingColumn())
    return LoggedProgress(*columns, disable=disable, transient=False)


def record(out, scenes: Sequence[str] = ("D",), episodes: int | None = None, seed: int = 0,
           static_resolution: int = 64, gripper_resolution: int = 64, subtasks_per_episode: int = 8,
           noise: float = 0.3, tasks: Sequence[str] | str | None = None, demos: int | None = None,
           progress: bool = True, expert_reference: str | None = None, perturb_policy: str | Path | None = None,
           perturb_probability: float = 0.5, perturb_prelude: bool = True,
           load_policy: Callable[[str | Path], object] | None = None, expert: str = "scripted",
           action_reference: str = "target", layout_obs: bool = False, dagger: bool = False) -> dict:
    """Record (or resume) a play recording (``episodes``) or per-task demonstrations (``tasks``, ``demos``) in
    ``out``; returns the manifest. See the module docstring. ``expert_reference``: what the expert computes its
    actions from (``envs.experts.motion``): the TCP in view ("tcp", the expert's default), or the commanded target
    ("target"). ``perturb_policy``: the file of a saved policy that drives the first steps of a share
    ``perturb_probability`` of the play segments (``PolicyDriver``), loaded with ``load_policy`` (path -> an object
    with SB3's ``predict`` and an ``observation_space``; the benchmark has no loader of its own, ``python record.py``
    passes the library's); the config keeps the first 16 hex digits of the file's sha256, so a resume with another
    policy file is refused. ``perturb_prelude=False``: the expert then takes over without its prelude.

    ``expert="markov"``: the Markov expert (``envs.experts.markov``, the tasks it has skills for), which also labels
    every frame (``expert_actions``); ``dagger=True`` (with it and a ``perturb_policy``): the policy drives its
    segments whole and the expert labels what it visits. ``action_reference`` and ``layout_obs``: the env's options
    (envs/robot.py, envs/scene.py); ``layout_obs`` frames are recorded too. Non-default values enter the config."""
    from envs.experts import SKILLS, ScriptedExpert
    from envs.experts.markov import SKILLS as MARKOV_SKILLS
    from envs.experts.markov import MarkovExpert
    from envs.experts.motion import REFERENCES
    from envs.experts.policy import RECORDING_REFERENCE

    if expert not in EXPERTS:
        raise ValueError(f"expert={expert!r}: expected one of {list(EXPERTS)}")
    if dagger and (expert != "markov" or perturb_policy is None):
        raise ValueError("dagger needs expert='markov' (an expert that can label frames it did not drive) and a "
                         "perturb_policy (the policy that drives)")
    expert_reference = RECORDING_REFERENCE if expert_reference is None else expert_reference
    if expert_reference not in REFERENCES:
        raise ValueError(f"expert_reference must be one of {list(REFERENCES)}, got {expert_reference!r}")
    skills = frozenset(MARKOV_SKILLS if expert == "markov" else SKILLS)
    env_options = dict(action_reference=action_reference, layout_obs=layout_obs)
    scenes, tasks = validate(scenes, episodes, seed, static_resolution, gripper_resolution, subtasks_per_episode,
                             noise, tasks, demos, skills)
    out = check_out_dir(out)
    config = _config(scenes, seed, static_resolution, gripper_resolution, subtasks_per_episode, noise, tasks, demos,
                     skills)
    if expert == "markov":  # options enter the config only when set: recordings made before them resume as they are
        config["expert"] = expert
    elif expert_reference != "target":
        config["expert_reference"] = expert_reference
    config.update({k: v for k, v in (("action_reference", action_reference), ("layout_obs", bool(layout_obs)),
                                     ("dagger", bool(dagger))) if v not in ("target", False)})
    driver = None
    if perturb_policy is not None:
        if tasks is not None:
            raise ValueError("perturb_policy is for play data (episodes), not per-task demonstrations")
        if load_policy is None:
            raise ValueError("perturb_policy needs load_policy (path -> policy): the benchmark loads no policy "
                             "itself; record with `python record.py --perturb-policy ...`, which passes one")
        driver = PolicyDriver(load_policy(perturb_policy), perturb_probability, perturb_prelude, whole_segment=dagger)
        driver.check_reference(action_reference)
        digest = hashlib.sha256(Path(perturb_policy).read_bytes()).hexdigest()[:16]
        config["perturb_policy"] = dict(sha256=digest, probability=float(perturb_probability),
                                        **({} if perturb_prelude else {"prelude": False}))
    total = episodes if tasks is None else len(tasks) * demos
    resolutions = (static_resolution, gripper_resolution)
    envs_by_scene: dict = {}

    def record_one(i: int) -> tuple[str, Episode]:
        if tasks is None:
            scene = scenes[i % len(scenes)]
        else:
            task, demo = tasks[i // demos], i % demos
            scene = scenes[demo % len(scenes)]
        if scene not in envs_by_scene:
            env = _make_env(scene, *resolutions, **env_options)
            if driver is not None:
                driver.check(env.observation_space)
            agent = MarkovExpert(env) if expert == "markov" else ScriptedExpert(env, reference=expert_reference)
            envs_by_scene[scene] = (env, agent, TrainStarts(env))
        env, agent, starts = envs_by_scene[scene]
        if tasks is None:
            return scene, record_play_episode(env, agent, starts, scene, i, seed, subtasks_per_episode, noise, skills,
                                              resolutions, driver)
        return scene, record_task_demo(env, agent, starts, scene, i, task, demo, demos, seed, noise, skills,
                                       resolutions)

    try:
        return record_episodes(out, config, total, record_one, progress)
    finally:
        for env, _, _ in envs_by_scene.values():
            env.close()


def resume_recording(out: Path, config: dict, total: int) -> tuple[dict, list[int]]:
    """The manifest of ``out`` to extend (a recording made with another config is refused) and the episodes of
    0 .. ``total`` - 1 still to record; leftovers of an interrupted shard write are removed."""
    manifest = {"config": config, "shards": []}
    if (out / MANIFEST).exists():
        old = read_manifest(out)
        old_config = old.get("config", {})
        if old_config != config:
            diff = sorted(k for k in set(config) | set(old_config) if config.get(k) != old_config.get(k))
            raise ValueError(f"out={str(out)!r} holds a recording with another config (differs in {diff}); "
                             f"resume with the same arguments or use another folder")
        manifest["shards"] = [e for e in old["shards"] if (out / e["file"]).is_file()]  # a lost shard is re-recorded
    for stale in out.glob(".shard_*.tmp"):  # a shard interrupted while being written
        stale.unlink()
    done = {e["episode"] for e in manifest["shards"]}
    return manifest, [i for i in range(total) if i not in done]


def record_episodes(out: Path, config: dict, total: int, record_one: Callable[[int], tuple[str, Episode]],
                    progress: bool = True) -> dict:
    """Record (or resume) episodes 0 .. ``total`` - 1 in ``out``: ``record_one(i)`` gives episode i and the scene
    it was recorded in; each is written as its shard at once. Returns the manifest."""
    manifest, todo = resume_recording(out, config, total)
    frames_now, started = 0, time.perf_counter()
    with _progress(disable=not progress) as bar:
        job = bar.add_task("episodes", total=total, completed=total - len(todo),
                           frames=sum(e["frames"] for e in manifest["shards"]), fps=0.0)
        for i in todo:
            scene, episode = record_one(i)
            add_shard(out, manifest, i, scene, episode)
            frames_now += len(episode)
            bar.update(job, advance=1, frames=sum(e["frames"] for e in manifest["shards"]),
                       fps=frames_now / (time.perf_counter() - started))
    if not todo:  # nothing new: still leave a manifest (e.g. an empty folder's first run with 0 to do)
        write_manifest(out, manifest)
    return manifest
