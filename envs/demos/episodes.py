"""One episode of a recording: where it starts (``TrainStarts``, the recorder's seeding), a play episode of random
feasible subtasks (``record_play_episode``) and a per-task demonstration (``record_task_demo``).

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

import numpy as np

from envs.calvin import TRAIN_BLOCK
from envs.chains import CHAIN_TASK_NAMES, TRANSITIONS, apply_task
from envs.demos.format import Episode, Segment
from envs.demos.perturbation import IDLE_STEPS, Perturbation, PolicyDriver, drive_expert
from envs.language import instruction_for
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
