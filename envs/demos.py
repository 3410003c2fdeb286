"""Demonstration recorder: CALVIN-style play data from the scripted expert, and per-task demonstration sets.

Play data (long-horizon, as CALVIN's teleoperated play)::

    python -m envs.demos --scenes A B C --episodes 200 --out data/play_abc --seed 0 \\
        --static-resolution 64 --gripper-resolution 64 --subtasks-per-episode 8 --noise 0.3

An episode starts from a training chain's start state and chains up to ``--subtasks-per-episode`` random feasible
subtasks: the symbolic state is tracked with ``envs.chains.apply_task`` from the chain's initial state, each
subtask is drawn uniformly among the tasks whose precondition holds and that have a skill in
``envs.experts.SKILLS``, started with ``env.start_task`` (a training paraphrase) and run with ``ScriptedExpert``
(computing its actions from the TCP in view unless ``--expert-reference target``) for up to 360 control steps. A failed subtask ends the episode (its frames are kept, the segment is marked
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

Per-task demonstrations (e.g. CALVIN-style "60 demonstrations per task")::

    python -m envs.demos --task place_in_drawer --demos 60 --scenes D --out data/place_in_drawer
    python -m envs.demos --task all --demos 60 --scenes D --out data/demos_d

Each demonstration is one shard with one successful segment of the target task. From a training start state the
shortest sequence of prerequisite subtasks that makes the task feasible (e.g. ``open_drawer``, then
``lift_red_block_table`` before ``place_in_drawer``; empty when the task is feasible at once) is chosen at random
among the shortest ones and run first WITHOUT recording (an attempt whose prerequisite fails or has a side effect
on the symbolic state is dropped) (and without rendering: the cameras are switched off for
it); only the target segment is recorded, so the set holds exactly N clean demonstrations per task. A failed
attempt is discarded and the demonstration retried from another start state: attempt a of demonstration j
uses chain j + a * demos of the task's own stream (seeded by (seed, task)).

Noise injection: with probability ``--noise`` per segment, at a random step in [0, 60) the expert is perturbed for
5-15 steps, either Gaussian noise (std 0.5) on its 6 arm dimensions (the expert keeps running underneath), or a
random push (a constant 0.5 action in a random direction, mostly sideways or up; the expert is paused). The gripper
command is never perturbed, so a held block is not dropped by the noise itself. The expert then continues; it
re-reads the state every step, so it corrects. The executed actions are recorded and the perturbed frames flagged.
With ``--perturb-policy POLICY.pt`` (play mode), a share ``--perturb-probability`` of the segments is first driven
by that policy for 10-60 steps (flagged as perturbed) before the expert takes over: the expert's corrections then
start from the states the policy itself reaches, which is what DAgger gathers (here the expert takes over rather
than labelling the policy's own steps). The expert starts its skill over, prelude included, unless
``--perturb-no-prelude`` makes it take over mid-skill.

Storage: one compressed shard per episode (``shard_000123.npz``, written to a temporary file then renamed) and
``manifest.json`` (config, per shard: file, episode, scene, seed, frames, bytes, segments), rewritten atomically
after each shard. Rerunning the same command resumes: shards listed in the manifest and present on disk are kept,
the others recorded. Episode i is seeded from (seed, i) alone, so resumed data equals an uninterrupted run; a larger
``--episodes`` extends a recording. A manifest written under another config (or another set of skills) is refused.

Shard keys, T frames (frame t = the observation before action t, and that action):
``rgb_static`` (T, S, S, 3) uint8, ``rgb_gripper`` (T, G, G, 3) uint8, ``robot_obs`` (T, 15) float32,
``scene_obs`` (T, 24) float32, ``rel_actions`` (T, 7) float32 (CALVIN's name for the 7-D relative action, as
executed: clipped to [-1, 1]), ``perturbed`` (T,) bool; per segment ``seg_start``, ``seg_end`` (frame range
[start, end)), ``seg_task``, ``seg_instruction``, ``seg_success``, ``seg_perturbed``, ``seg_also`` (comma-joined);
and ``scene``, ``episode``, ``end_reason``, ``start_stream`` / ``start_index`` (the training chain it started from,
see ``TrainStarts``). Segments are contiguous: the observation after a segment's last action is the next segment's
first frame; the observation after the episode's last action is not stored. Read with ``load_shard`` /
``iter_segments``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import gymnasium as gym
import numpy as np

from envs.calvin import EP_LEN, TRAIN_BLOCK
from envs.checks import non_negative_int, positive_int
from envs.chains import CHAIN_TASK_NAMES, TRANSITIONS, apply_task
from envs.language import instruction_for
from envs.sim import MAX_RESOLUTION, MIN_RESOLUTION
from envs.tasks import completed_tasks

SCENES = ("A", "B", "C", "D")
FORMAT = 1
MANIFEST = "manifest.json"
FRAME_KEYS = ("rgb_static", "rgb_gripper", "robot_obs", "scene_obs", "rel_actions", "perturbed")
NOISE_ONSET = 60  # a perturbation starts at a step drawn in [0, NOISE_ONSET) of its segment
NOISE_STEPS = (5, 15)  # its length, inclusive
NOISE_STD = 0.5  # Gaussian kind: std on the 6 arm dimensions (1 unit = 2 cm or 0.05 rad per step)
PUSH_SPEED = 0.5  # push kind: constant xyz action of this norm (1 cm per step)
MAX_PREREQUISITES = 4  # task mode: longest prerequisite sequence searched
MAX_ATTEMPTS = 40  # task mode: start states tried per demonstration before giving up
IDLE_STEPS = 45  # a segment fails once the expert's arm action has been ~0 (below IDLE_ACTION) this many steps
IDLE_ACTION = 1e-3
POLICY_STEPS = (10, 60)  # policy-driven perturbation: the policy acts for this many steps (inclusive) from the start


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
@dataclass
class Segment:
    start: int
    end: int
    task: str
    instruction: str
    success: bool
    perturbed: bool
    also: list[str]  # other tasks whose oracles fired over the segment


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


class Episode:
    """Frames and segments of one episode, collected in memory."""

    def __init__(self, scene: str, index: int, start: tuple[int, int], start_state: dict, static_resolution: int,
                 gripper_resolution: int):
        self.scene, self.index, self.start, self.start_state = scene, index, start, start_state
        self.resolutions = static_resolution, gripper_resolution
        self.frames: dict[str, list] = {key: [] for key in FRAME_KEYS}
        self.segments: list[Segment] = []
        self.end_reason = ""

    def __len__(self) -> int:
        return len(self.frames["rel_actions"])

    def add(self, obs: dict, action: np.ndarray, perturbed: bool) -> None:
        for key in ("rgb_static", "rgb_gripper", "robot_obs", "scene_obs"):
            self.frames[key].append(obs[key])
        self.frames["rel_actions"].append(action)
        self.frames["perturbed"].append(perturbed)

    def arrays(self) -> dict[str, np.ndarray]:
        s, g = self.resolutions
        empty = {"rgb_static": (s, s, 3), "rgb_gripper": (g, g, 3), "robot_obs": (15,), "scene_obs": (24,),
                 "rel_actions": (7,), "perturbed": ()}
        dtypes = {"rgb_static": np.uint8, "rgb_gripper": np.uint8, "perturbed": np.bool_}
        out = {}
        for key in FRAME_KEYS:
            dtype = dtypes.get(key, np.float32)
            values = self.frames[key]
            out[key] = np.asarray(values, dtype=dtype) if values else np.zeros((0, *empty[key]), dtype)
        segs = self.segments
        out.update(
            seg_start=np.array([x.start for x in segs], np.int64), seg_end=np.array([x.end for x in segs], np.int64),
            seg_task=np.array([x.task for x in segs], dtype=str), seg_instruction=np.array(
                [x.instruction for x in segs], dtype=str),
            seg_success=np.array([x.success for x in segs], bool),
            seg_perturbed=np.array([x.perturbed for x in segs], bool),
            seg_also=np.array([",".join(x.also) for x in segs], dtype=str),
            scene=np.array(self.scene), episode=np.array(self.index, np.int64), end_reason=np.array(self.end_reason),
            start_stream=np.array(self.start[0], np.int64), start_index=np.array(self.start[1], np.int64),
        )
        for key in ("seg_task", "seg_instruction", "seg_also"):  # a 0-length str array would be '<U1' on reading
            if out[key].dtype.itemsize == 0:
                out[key] = out[key].astype("<U1")
        return out


def perturbed_action(noise_plan, perturbed: bool, expert, obs: dict, rng: np.random.Generator) -> np.ndarray:
    """The action the env executes at a recorded step: while a policy drives, its action (the expert is paused);
    during a push the expert is paused too (its last gripper command, robot_obs' last entry, is kept); during
    jitter, noise on the expert's motion; clipped to [-1, 1]."""
    if perturbed and noise_plan.driver is not None:
        action = np.asarray(noise_plan.driver(obs), dtype=np.float64)
    elif perturbed and noise_plan.push:
        action = np.concatenate([noise_plan.direction, np.zeros(3), [obs["robot_obs"][-1]]])
    else:
        action = np.array(expert(obs), dtype=np.float64)
        if perturbed:
            action[:6] += rng.normal(0.0, NOISE_STD, 6)
    return np.clip(action, -1.0, 1.0).astype(np.float32)


class PolicyDriver:
    """A policy that drives the first steps of some segments (``--perturb-policy``), so that the expert's
    corrections start from states that policy reaches: DAgger's idea, with the expert taking over instead of
    labelling. ``policy`` has SB3's ``predict`` and an ``observation_space`` whose keys the recording's observation
    holds (a state VLAPolicy, or an rgb one at the recording's resolutions); its chunks are played one row a step."""

    def __init__(self, policy, probability: float, prelude: bool = True):
        if isinstance(probability, bool) or not isinstance(probability, (int, float)) or not 0 < probability <= 1:
            raise ValueError(f"perturb_probability={probability!r}: expected a probability in (0, 1]")
        self.policy, self.probability, self.rows = policy, float(probability), []
        self.prelude = bool(prelude)  # False: the expert takes over mid-skill, without opening and rising first
        self.keys = list(policy.observation_space.spaces)

    def check(self, observation_space) -> None:
        ours = observation_space.spaces
        wrong = {k: s.shape for k, s in self.policy.observation_space.spaces.items()
                 if k not in ours or ours[k].shape != s.shape}
        if wrong:
            raise ValueError(f"the perturbing policy needs observations {wrong} that this recording does not give "
                             f"(it gives {({k: v.shape for k, v in ours.items()})})")

    def reset(self) -> None:
        self.rows = []

    def __call__(self, obs: dict) -> np.ndarray:
        if not self.rows:
            chunk = self.policy.predict({k: obs[k] for k in self.keys}, deterministic=True)[0]
            self.rows = list(np.asarray(chunk, np.float64).reshape(-1, 7))
        return self.rows.pop(0)


class Perturbation:
    """Where and how one segment's expert is perturbed (drawn up front, so every segment draws alike). With a
    ``driver``, a segment is first driven by it (with its probability) and otherwise perturbed as without one."""

    def __init__(self, rng: np.random.Generator, probability: float, driver: PolicyDriver | None = None):
        self.driver = None
        if driver is not None and rng.random() < driver.probability:  # drawn only with a driver: old data unchanged
            self.driver, self.active, self.onset = driver, True, 0
            self.length, self.push = int(rng.integers(POLICY_STEPS[0], POLICY_STEPS[1] + 1)), False
            driver.reset()
            return
        self.active = bool(rng.random() < probability)
        self.onset = int(rng.integers(NOISE_ONSET))
        self.length = int(rng.integers(NOISE_STEPS[0], NOISE_STEPS[1] + 1))
        self.push = bool(rng.random() < 0.5)
        direction = rng.normal(size=3)
        if direction[2] < 0:  # mostly sideways or up: a push straight down only rams the table
            direction[2] *= 0.25
        self.direction = PUSH_SPEED * direction / max(np.linalg.norm(direction), 1e-9)

    def covers(self, step: int) -> bool:
        return self.active and self.onset <= step < self.onset + self.length


def drive_expert(env, expert, obs: dict, noise_plan: Perturbation, rng: np.random.Generator,
                 episode: Episode | None, idle_steps: int | None = None) -> tuple[bool, bool]:
    """Step the (perturbed) expert from ``obs`` until the env terminates (success) or truncates, EP_LEN steps
    pass, or, with ``idle_steps``, its arm has stood still that long (the skill ended or stalled without the
    oracle firing). Each step's frame goes to ``episode`` (None: not recorded). Returns (success, perturbed_any)."""
    perturbed_any, idle = False, 0
    for step in range(EP_LEN):
        perturbed = noise_plan.covers(step)
        action = perturbed_action(noise_plan, perturbed, expert, obs, rng)
        if episode is not None:
            episode.add(obs, action, perturbed)
        perturbed_any |= perturbed
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return bool(terminated), perturbed_any
        idle = 0 if perturbed or np.abs(action[:6]).max() >= IDLE_ACTION else idle + 1
        if idle_steps is not None and idle >= idle_steps:
            break
    return False, perturbed_any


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


# --- storage -------------------------------------------------------------------------------------------------------
def shard_name(index: int) -> str:
    return f"shard_{index:06d}.npz"


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_shard(path: Path, episode: Episode) -> int:
    """Write ``episode`` compressed, atomically; returns the size in bytes."""
    arrays = episode.arrays()
    _write_atomic(Path(path), lambda f: np.savez_compressed(f, **arrays))
    return Path(path).stat().st_size


def add_shard(out: Path, manifest: dict, index: int, scene: str, episode: Episode) -> None:
    """Write episode ``index`` as its shard and list it in the manifest (rewritten at once, so a resume keeps it)."""
    size = write_shard(out / shard_name(index), episode)
    manifest["shards"].append(dict(
        file=shard_name(index), episode=index, scene=scene, frames=len(episode), bytes=size,
        end_reason=episode.end_reason,
        start=dict(stream=episode.start[0], index=episode.start[1], state=episode.start_state),
        segments=[asdict(seg) for seg in episode.segments]))
    _write_manifest(out, manifest)


def load_shard(path) -> dict:
    """A shard's arrays (FRAME_KEYS, seg_*), ``scene``/``episode``/``seed`` as Python values, and ``segments``: a list
    of dicts with start, end, task, instruction, success, perturbed, also."""
    with np.load(path, allow_pickle=False) as data:
        out = {key: data[key] for key in data.files}
    for key, kind in (("scene", str), ("episode", int), ("start_stream", int), ("start_index", int),
                      ("end_reason", str)):
        out[key] = kind(out[key])
    out["segments"] = [
        dict(start=int(s), end=int(e), task=str(t), instruction=str(i), success=bool(ok), perturbed=bool(p),
             also=str(a).split(",") if a else [])
        for s, e, t, i, ok, p, a in zip(out["seg_start"], out["seg_end"], out["seg_task"], out["seg_instruction"],
                                        out["seg_success"], out["seg_perturbed"], out["seg_also"])
    ]
    return out


def read_manifest(directory) -> dict:
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no {MANIFEST} in {directory}: not a recording")
    return json.loads(path.read_text())


def iter_segments(directory, tasks: Sequence[str] | None = None, success: bool | None = None) -> Iterator[dict]:
    """Every segment of a recording, in shard order: its manifest fields (task, instruction, success, perturbed,
    also, start, end), ``scene``, ``shard``, and its frames (FRAME_KEYS sliced to [start, end)). ``tasks`` / ``success``
    filter; shards without a matching segment are not read."""
    directory = Path(directory)
    wanted = None if tasks is None else set(tasks)
    for entry in read_manifest(directory)["shards"]:
        def keep(seg):
            return (wanted is None or seg["task"] in wanted) and (success is None or seg["success"] == success)

        if not any(keep(seg) for seg in entry["segments"]):
            continue
        shard = load_shard(directory / entry["file"])
        for seg in shard["segments"]:
            if keep(seg):
                frames = {key: shard[key][seg["start"]:seg["end"]] for key in FRAME_KEYS}
                yield {**seg, "scene": shard["scene"], "shard": entry["file"], **frames}


# --- a recording ---------------------------------------------------------------------------------------------------
def check_out_dir(out) -> Path:
    """Create ``out`` if needed and make sure a file can be written there; ValueError naming it otherwise."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out={str(out)!r} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write_test_"):
            pass
    except OSError as error:
        raise ValueError(f"out={str(out)!r} is not writable: {error.strerror or error}") from None
    return out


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
           perturb_probability: float = 0.5, perturb_prelude: bool = True) -> dict:
    """Record (or resume) a play recording (``episodes``) or per-task demonstrations (``tasks``, ``demos``) in
    ``out``; returns the manifest. See the module docstring. ``expert_reference``: what the expert computes its
    actions from (``envs.experts.motion``): the TCP in view ("tcp", the expert's default), or the commanded target
    ("target"). ``perturb_policy``:
    a saved VLAPolicy that drives the first steps of a share ``perturb_probability`` of the play segments
    (``PolicyDriver``); ``perturb_prelude=False``: the expert then takes over without its prelude."""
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
        from tempo_sb3.evaluation import load_model  # the policy side; the recorder needs it only here

        driver = PolicyDriver(load_model(perturb_policy), perturb_probability, perturb_prelude)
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
        _write_manifest(out, manifest)
    return manifest


def _write_manifest(out: Path, manifest: dict) -> None:
    manifest["shards"].sort(key=lambda e: e["episode"])
    segments = [s for e in manifest["shards"] for s in e["segments"]]
    manifest["totals"] = dict(shards=len(manifest["shards"]), frames=sum(e["frames"] for e in manifest["shards"]),
                              bytes=sum(e["bytes"] for e in manifest["shards"]), segments=len(segments),
                              successful_segments=sum(s["success"] for s in segments))
    text = json.dumps(manifest, indent=1)
    _write_atomic(out / MANIFEST, lambda f: f.write(text.encode()))


# --- command line --------------------------------------------------------------------------------------------------
def parse_args(argv=None) -> argparse.Namespace:
    from envs.experts.motion import REFERENCES
    from envs.experts.policy import RECORDING_REFERENCE

    parser = argparse.ArgumentParser(prog="python -m envs.demos", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", nargs="+", default=["D"], metavar="SCENE", help="scenes among A B C D")
    parser.add_argument("--episodes", type=int, default=None, help="play episodes to record (play mode)")
    parser.add_argument("--task", nargs="+", default=None, metavar="TASK",
                        help="per-task mode: --demos demonstrations of each TASK ('all': each task with a skill)")
    parser.add_argument("--demos", type=int, default=None, help="per-task mode: demonstrations per task")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created; rerun to resume)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--static-resolution", type=int, default=64, help="static camera size (CALVIN: 200)")
    parser.add_argument("--gripper-resolution", type=int, default=64, help="gripper camera size (CALVIN: 84)")
    parser.add_argument("--subtasks-per-episode", type=int, default=8, help="play mode: subtasks chained per episode")
    parser.add_argument("--noise", type=float, default=0.3, help="probability that a segment is perturbed")
    parser.add_argument("--expert-reference", choices=REFERENCES, default=RECORDING_REFERENCE,
                        help="what the expert computes its actions from: the TCP in robot_obs (default) or the "
                             "commanded target pose (CALVIN's use_target_pose, hidden from robot_obs; what every "
                             "recording before session 11 used)")
    parser.add_argument("--perturb-policy", type=Path, default=None,
                        help="a saved VLAPolicy (policy.pt) that drives the first 10-60 steps of some segments; the "
                             "expert then takes over from where it left the scene (its steps are flagged perturbed)")
    parser.add_argument("--perturb-probability", type=float, default=0.5,
                        help="with --perturb-policy: the share of segments it drives")
    parser.add_argument("--perturb-no-prelude", action="store_true",
                        help="with --perturb-policy: the expert takes over mid-skill, without first opening the hand "
                             "and rising to a safe height")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.task is None and args.episodes is None:
        parser.error("give --episodes (play data) or --task with --demos (per-task demonstrations)")
    if args.task is not None and args.demos is None:
        parser.error("--task needs --demos (demonstrations per task)")
    if args.perturb_policy is None and (args.perturb_no_prelude or args.perturb_probability != 0.5):
        parser.error("--perturb-probability and --perturb-no-prelude go with --perturb-policy")
    try:
        from envs.experts import SKILLS

        validate(args.scenes, args.episodes, args.seed, args.static_resolution, args.gripper_resolution,
                 args.subtasks_per_episode, args.noise, args.task, args.demos, frozenset(SKILLS))
        check_out_dir(args.out)
    except ValueError as error:
        parser.error(str(error))
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        manifest = record(args.out, args.scenes, args.episodes, args.seed, args.static_resolution,
                          args.gripper_resolution, args.subtasks_per_episode, args.noise, args.task, args.demos,
                          progress=not args.no_progress, expert_reference=args.expert_reference,
                          perturb_policy=args.perturb_policy, perturb_probability=args.perturb_probability,
                          perturb_prelude=not args.perturb_no_prelude)
    except (ValueError, RuntimeError) as error:  # e.g. a folder holding another config; a task never succeeding
        print(f"error: {error}", file=sys.stderr)
        return 1
    totals = manifest["totals"]
    print(f"{args.out}: {totals['shards']} shards, {totals['frames']} frames, {totals['segments']} segments "
          f"({totals['successful_segments']} successful), {totals['bytes'] / 2**20:.1f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
