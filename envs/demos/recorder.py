"""The recorder: CALVIN-style play data from the scripted expert, and per-task demonstration sets.

Play data (long-horizon, as CALVIN's teleoperated play): an episode starts from a training chain's start state and
chains up to ``--subtasks-per-episode`` random feasible subtasks: the symbolic state is tracked with
``envs.chains.apply_task`` from the chain's initial state, each subtask is drawn uniformly among the tasks whose
precondition holds and that have a skill in ``envs.experts.SKILLS``, started with ``env.start_task`` (a training
paraphrase) and run with ``ScriptedExpert`` (computing its actions from the TCP in view unless ``--expert-reference
target``) for up to 360 control steps. A failed subtask ends the episode (its frames are kept, the segment is marked
failed); a subtask also fails early once the expert has stood still for 45 steps (its skill has ended or given up
without the oracle firing: the rest of the 360 steps would only be frames of a motionless arm). Each segment also
lists the other tasks whose oracles fired over it (``also``, CALVIN-style extra labels); when one of them moved the
drawer, the door or a light against the tracked symbolic state (e.g. the hand pushed the drawer shut on its way to
a block, or brushed the switch), the tracked state takes that change too, so it keeps matching the scene.
``end_reason`` in the manifest says why each episode ended. Episode i is recorded in scene
``scenes[i % len(scenes)]``.

Start states: episode i starts from training chain i of a stream seeded by ``--seed``: chain i is chain i % 192 of
block i // 192, a block being the env's 192 training chains after ``env.reset(seed=block seed)`` (one chain per
CALVIN start state, shuffled) and ``env.reset()`` stepping through it. Generating a block takes 1-2 s, so each
block is generated once per process and the chains are walked (with the cameras off) rather than reseeding the env
per episode; every 192 consecutive episodes thus cover the 192 start states once each.

Per-task demonstrations (e.g. CALVIN-style "60 demonstrations per task"): each demonstration is one shard with one
successful segment of the target task. From a training start state the shortest sequence of prerequisite subtasks
that makes the task feasible (e.g. ``open_drawer``, then ``lift_red_block_table`` before ``place_in_drawer``; empty
when the task is feasible at once) is chosen at random among the shortest ones and run first WITHOUT recording (an
attempt whose prerequisite fails or has a side effect on the symbolic state is dropped) (and without rendering: the
cameras are switched off for it); only the target segment is recorded, so the set holds exactly N clean
demonstrations per task. A failed attempt is discarded and the demonstration retried from another start state:
attempt a of demonstration j uses chain j + a * demos of the task's own stream (seeded by (seed, task)).
"""

from __future__ import annotations

import contextlib
import hashlib
import time
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from envs.calvin import TRAIN_BLOCK
from envs.chains import CHAIN_TASK_NAMES, TRANSITIONS, apply_task
from envs.checks import non_negative_int, positive_int
from envs.demos.format import (FORMAT, MANIFEST, Episode, Segment, add_shard, check_out_dir, read_manifest,
                               write_manifest)
from envs.demos.perturbation import IDLE_STEPS, Perturbation, PolicyDriver, drive_expert
from envs.language import instruction_for
from envs.sim import MAX_RESOLUTION, MIN_RESOLUTION
from envs.tasks import completed_tasks

SCENES = ("A", "B", "C", "D")
MAX_PREREQUISITES = 4  # task mode: longest prerequisite sequence searched
MAX_ATTEMPTS = 40  # task mode: start states tried per demonstration before giving up


# --- seeding and start states --------------------------------------------------------------------------------------
def keyed_rng(*key: int) -> np.random.Generator:
    """The recorder's own draws (tasks, paraphrases, noise) for an integer key, e.g. (seed, 0, episode)."""
    return np.random.default_rng(np.random.SeedSequence([int(k) for k in key]))


def stream_seed(*key: int) -> int:
    """A stream's identifier: the integer that seeds its chain blocks (``env.reset(seed=...)``)."""
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0])


@contextlib.contextmanager
def _cameras_off(env):
    """Unrecorded steps and resets skip rendering (the env reads obs_mode at each step; physics ignores it)."""
    mode = env.obs_mode
    env.obs_mode = "state"
    try:
        yield
    finally:
        env.obs_mode = mode


class TrainStarts:
    """Put an (unwrapped, ``chains="train"``) env at the start state of chain ``index`` of a training stream.

    Chain ``index`` is chain ``index % 192`` of the block the env generates after ``env.reset(seed=block seed)``,
    the block seed being drawn from (stream, index // 192); ``env.reset()`` steps through a block. The env keeps its
    current block (``start_task`` and steps in between leave it alone), so consecutive indices cost one reset each
    and a block is generated once (1-2 s). Every reset puts the physics in the chain's start state from scratch, so
    where the walk came from does not matter.
    """

    def __init__(self, env):
        self.env, self.at = env, None  # (stream, block, position) the env is at

    def goto(self, stream: int, index: int) -> dict:
        """Reset to the chain's start state; returns its symbolic initial state."""
        block, position = divmod(int(index), TRAIN_BLOCK)
        with _cameras_off(self.env):
            if self.at is None or self.at[:2] != (stream, block) or self.at[2] > position:
                self.env.reset(seed=stream_seed(stream, block))
                self.at = (stream, block, 0)
            while self.at[2] < position:
                self.env.reset()
                self.at = (stream, block, self.at[2] + 1)
        return dict(self.env.chain.initial_state)


# --- one episode ---------------------------------------------------------------------------------------------------
FIXTURE_KEYS = ("led", "lightbulb", "slider", "drawer")


def side_effects(state: dict, segment: Segment) -> list[str]:
    """The tasks of ``segment.also`` on the drawer, door and lights whose effect contradicts the symbolic ``state``
    tracked after the segment (e.g. ``close_drawer`` fired while lifting a block, with the drawer tracked open).

    Block tasks are left out: their oracles also fire on bumps that leave a block where it was (a rotation by a
    nudge), and a block's own tasks are preconditioned on where it is, which the oracles do not tell apart.
    """
    changed = []
    for task in segment.also:
        effect = TRANSITIONS[task][0].effect
        if any(key in effect and state[key] != effect[key] for key in FIXTURE_KEYS):
            changed.append(task)
    return changed


def with_side_effects(state: dict, segment: Segment) -> dict:
    """``state`` with the fixture changes of ``side_effects`` applied (their oracles say the scene is so now)."""
    state = dict(state)
    for task in side_effects(state, segment):
        state.update({k: v for k, v in TRANSITIONS[task][0].effect.items() if k in FIXTURE_KEYS})
    return state


def run_segment(env, expert, task: str, rng: np.random.Generator, noise: float,
                episode: Episode | None, driver: PolicyDriver | None = None) -> Segment:
    """Start ``task`` from the current state with a training paraphrase drawn from ``rng`` and run the expert
    (perturbed with probability ``noise``) until the oracle fires, 360 steps pass or the expert stands still for
    IDLE_STEPS; frames go to ``episode`` (None: not recorded). ``env`` is unwrapped."""
    obs, _ = env.start_task(task, instruction_for(task, split="train", rng=rng))
    start_info = env.get_info()
    plan = Perturbation(rng, noise, driver)
    expert.reset(prelude=plan.driver is None or plan.driver.prelude)
    start = len(episode) if episode is not None else 0
    success, perturbed_any = drive_expert(env, expert, obs, plan, rng, episode, IDLE_STEPS)
    end = len(episode) if episode is not None else 0
    also = sorted(completed_tasks(start_info, env.get_info()) - {task})
    return Segment(start, end, task, env.instruction, success, perturbed_any, also)


def feasible_tasks(state: dict, skills) -> list[str]:
    """Tasks whose precondition holds in ``state`` and that have a skill, in CALVIN's task order."""
    return [t for t in CHAIN_TASK_NAMES if t in skills and apply_task(state, t) is not None]


def record_play_episode(env, expert, starts: TrainStarts, scene: str, index: int, seed: int, subtasks: int,
                        noise: float, skills, resolutions: tuple[int, int],
                        driver: PolicyDriver | None = None) -> Episode:
    """Play episode ``index``: training chain ``index``'s start state, then up to ``subtasks`` random feasible
    subtasks."""
    rng, stream = keyed_rng(seed, 0, index), stream_seed(seed, 0)
    state = starts.goto(stream, index)
    episode = Episode(scene, index, (stream, index), dict(state), *resolutions)
    episode.end_reason = "subtasks"
    for _ in range(subtasks):
        options = feasible_tasks(state, skills)
        if not options:
            episode.end_reason = "no feasible task"
            break
        task = options[int(rng.integers(len(options)))]
        segment = run_segment(env, expert, task, rng, noise, episode, driver)
        episode.segments.append(segment)
        if not segment.success:
            episode.end_reason = "failed"
            break
        state = with_side_effects(apply_task(state, task), segment)
    return episode


def prerequisite_paths(state: dict, task: str, skills, max_length: int = MAX_PREREQUISITES) -> list[tuple[str, ...]]:
    """The shortest task sequences (with skills, not containing ``task``) after which ``task`` is feasible.

    Breadth-first over symbolic states; a step into a state already reached by a shorter sequence is never part of
    a shortest one (e.g. a rotation, which leaves the state as it is), so each state is expanded once.
    """
    def key(s: dict) -> tuple:
        return tuple(sorted(s.items()))

    frontier = {key(state): (dict(state), [()])}
    seen = set(frontier)
    for _ in range(max_length + 1):
        found = [path for s, paths in frontier.values() if apply_task(s, task) is not None for path in paths]
        if found:
            return found
        reached: dict = {}
        for s, paths in frontier.values():
            for t in feasible_tasks(s, skills):
                if t == task:
                    continue
                nxt = apply_task(s, t)
                k = key(nxt)
                if k not in seen:
                    reached.setdefault(k, (nxt, []))[1].extend(path + (t,) for path in paths)
        seen |= set(reached)
        frontier = reached
    return []


def record_task_demo(env, expert, starts: TrainStarts, scene: str, index: int, task: str, demo: int, demos: int,
                     seed: int, noise: float, skills, resolutions: tuple[int, int]) -> Episode:
    """One successful demonstration of ``task``: prerequisites run unrecorded, then the recorded target segment.
    Attempt a starts from chain ``demo + a * demos`` of the task's stream."""
    task_id = CHAIN_TASK_NAMES.index(task)
    stream = stream_seed(seed, 1, task_id)
    for attempt in range(MAX_ATTEMPTS):
        rng, start = keyed_rng(seed, 1, task_id, demo, attempt), demo + attempt * demos
        state = starts.goto(stream, start)
        paths = prerequisite_paths(state, task, skills)
        if not paths:
            continue
        path = paths[int(rng.integers(len(paths)))]
        ok, now = True, dict(state)
        with _cameras_off(env):
            for step_task in path:
                segment = run_segment(env, expert, step_task, rng, 0.0, None)
                now = apply_task(now, step_task)
                if not segment.success or side_effects(now, segment):
                    ok = False
                    break
        if not ok:
            continue
        episode = Episode(scene, index, (stream, start), state, *resolutions)
        episode.segments.append(run_segment(env, expert, task, rng, noise, episode))
        episode.end_reason = f"demonstration after {list(path)}"
        if episode.segments[0].success:
            return episode
    raise RuntimeError(f"no successful demonstration of {task!r} in scene {scene} after {MAX_ATTEMPTS} start states "
                       f"(demo {demo}, seed {seed})")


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
        raise ValueError(f"no scripted skill yet for task(s) {missing}")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks repeat: {list(tasks)}")
    if episodes is not None:
        raise ValueError("episodes is for play data; with tasks give demos (demonstrations per task)")
    positive_int("demos", demos)
    return scenes, tasks


def _make_env(scene: str, static_resolution: int, gripper_resolution: int):
    return gym.make(f"CalvinReplica-{scene}-v0", obs_mode="rgb", static_resolution=static_resolution,
                    gripper_resolution=gripper_resolution, chains="train").unwrapped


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
           load_policy: Callable[[str | Path], object] | None = None) -> dict:
    """Record (or resume) a play recording (``episodes``) or per-task demonstrations (``tasks``, ``demos``) in
    ``out``; returns the manifest. See the module docstring. ``expert_reference``: what the expert computes its
    actions from (``envs.experts.motion``): the TCP in view ("tcp", the expert's default), or the commanded target
    ("target"). ``perturb_policy``: the file of a saved policy that drives the first steps of a share
    ``perturb_probability`` of the play segments (``PolicyDriver``), loaded with ``load_policy`` (path -> an object
    with SB3's ``predict`` and an ``observation_space``; the benchmark has no loader of its own, ``python record.py``
    passes the library's); the config keeps the first 16 hex digits of the file's sha256, so a resume with another
    policy file is refused. ``perturb_prelude=False``: the expert then takes over without its prelude."""
    from envs.experts import SKILLS, ScriptedExpert
    from envs.experts.motion import REFERENCES
    from envs.experts.policy import RECORDING_REFERENCE

    expert_reference = RECORDING_REFERENCE if expert_reference is None else expert_reference
    if expert_reference not in REFERENCES:
        raise ValueError(f"expert_reference must be one of {list(REFERENCES)}, got {expert_reference!r}")
    skills = frozenset(SKILLS)
    scenes, tasks = validate(scenes, episodes, seed, static_resolution, gripper_resolution, subtasks_per_episode,
                             noise, tasks, demos, skills)
    out = check_out_dir(out)
    config = _config(scenes, seed, static_resolution, gripper_resolution, subtasks_per_episode, noise, tasks, demos,
                     skills)
    if expert_reference != "target":  # only then: recordings made before the option resume as they are
        config["expert_reference"] = expert_reference
    driver = None
    if perturb_policy is not None:
        if tasks is not None:
            raise ValueError("perturb_policy is for play data (episodes), not per-task demonstrations")
        if load_policy is None:
            raise ValueError("perturb_policy needs load_policy (path -> policy): the benchmark loads no policy "
                             "itself; record with `python record.py --perturb-policy ...`, which passes one")
        driver = PolicyDriver(load_policy(perturb_policy), perturb_probability, perturb_prelude)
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
            env = _make_env(scene, *resolutions)
            if driver is not None:
                driver.check(env.observation_space)
            envs_by_scene[scene] = (env, ScriptedExpert(env, reference=expert_reference), TrainStarts(env))
        env, expert, starts = envs_by_scene[scene]
        if tasks is None:
            return scene, record_play_episode(env, expert, starts, scene, i, seed, subtasks_per_episode, noise, skills,
                                              resolutions, driver)
        return scene, record_task_demo(env, expert, starts, scene, i, task, demo, demos, seed, noise, skills,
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
