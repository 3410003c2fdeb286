"""The demonstrations SFT trains on: every usable frame of one or more recordings, in memory, with its target chunk
(``DemoDataset``), and what the recordings say of the env they were made in (``recording_env_id``,
``recording_env_options``). The recordings are read through ``tempo_sb3.recordings`` alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from tempo_sb3.recordings import actions_before, is_recording, iter_segments, read_manifest
from tempo_sb3.vla.backbone import PREVIOUS_ACTIONS

IMAGE_KEYS = ("rgb_static", "rgb_gripper")
UNNAMED_RECORDING_ENV = "CalvinReplica-D-v0"  # what a recording that names no env was made in (CALVIN's scenes)
TARGETS = ("executed", "expert")


def training_instructions(env, task: str, paraphrases: int | None = None) -> tuple[str, ...]:
    """The instructions a task is trained with: the first ``paraphrases`` (None: all) of the env's training
    instructions for it (``env.training_instructions(task)``, docs/design.md §5)."""
    try:
        instructions = env.get_wrapper_attr("training_instructions")
    except AttributeError:
        raise ValueError("SFT needs an env that offers training_instructions(task) and embed_instruction(text) "
                         "(docs/design.md §5)") from None
    return tuple(instructions(task)[:paraphrases])


def recording_env_options(directories: Sequence[str | Path]) -> dict:
    """What the recordings say of their env beyond its id: ``layout_obs`` (whether frames hold the layout) and
    ``action_reference`` (what the recorded actions were added to); every folder must agree."""
    seen = set()
    for directory in directories:
        config = read_manifest(directory)["config"]
        seen.add((bool(config.get("layout_obs", False)), config.get("action_reference", "target")))
    if len(seen) > 1:
        raise ValueError(f"the demonstration folders were recorded with different env options "
                         f"(layout_obs, action_reference) {sorted(seen)}; train one policy per env")
    layout, reference = seen.pop()
    return dict(layout_obs=layout, action_reference=reference)


def recording_env_id(directories: Sequence[str | Path]) -> str:
    """The env id whose spaces the recordings were made in (all folders must agree: one policy serves one env)."""
    ids = set()
    for directory in directories:
        if not is_recording(directory):
            raise ValueError(f"demonstration folder {directory} does not exist or has no manifest.json")
        config = read_manifest(directory)["config"]
        # CALVIN's scenes share one set of spaces; the recordings of other envs name theirs
        ids.add(config.get("env") or UNNAMED_RECORDING_ENV)
    if len(ids) > 1:
        raise ValueError(f"the demonstration folders come from different envs {sorted(ids)}; train one policy per env")
    return ids.pop()


class DemoDataset:
    """All usable frames of one or more recordings, in memory, with their target chunks.

    ``targets="executed"``: the module docstring's samples (successful segments, the actions as executed, frames
    whose chunk holds a perturbation left out). ``targets="expert"``: the recording's ``expert_actions`` (a Markov
    expert's action at every frame, also where a policy or noise drove, as under DAgger), so every frame of every
    segment is a sample, successful or not; a failed segment's last frames, whose chunk would run past its end,
    are left out (no oracle ended it there, so "hold still" is no label).

    ``layout_mixing=True`` (needs ``layout_obs``): in every batch, each layout part a sample's task does not depend on
    (the env's ``task_layout_parts(task)``) is replaced by that part as it stood in a random frame of the dataset,
    most often another scene's. The expert's label does not depend on those parts, so the sample stays true; what
    changes is that the policy can no longer tell the training scene from the whole layout and act on that,
    which fails in a scene whose combination of parts it never saw (docs/results.md, "The layout as a scene
    code")."""

    def __init__(self, directories: Sequence[str | Path], obs_mode: str, chunk: int = 10, action_history: int = 0,
                 paraphrases: int | None = None, env=None, targets: str = "executed", layout_obs: bool = False,
                 layout_mixing: bool = False):
        """``env``: where the tasks' training instructions and their embeddings come from; None: an env of the
        recordings' own id (``recording_env_id``)."""
        if targets not in TARGETS:
            raise ValueError(f"targets must be one of {list(TARGETS)}, got {targets!r}")
        if layout_mixing and not layout_obs:
            raise ValueError("layout_mixing=True needs layout_obs=True (it varies the layout the policy sees)")
        labelled = targets == "expert"
        keys = ["robot_obs", "scene_obs"] + (list(IMAGE_KEYS) if obs_mode == "rgb" else []) + (
            ["layout_obs"] if layout_obs else [])
        columns = {k: [] for k in keys + ([PREVIOUS_ACTIONS] if action_history else [])}
        shard, shard_end, before = None, 0, np.zeros((action_history, 7), np.float32)
        chunks, masks, tasks, scenes = [], [], [], []
        self.n_segments = 0
        self.task_names: list[str] = []
        for directory in directories:
            if not Path(directory).is_dir():
                raise ValueError(f"demonstration folder {directory} does not exist")
            for seg in iter_segments(directory, success=None if labelled else True):
                n = seg["end"] - seg["start"]
                actions = seg["rel_actions"]  # as executed: what the action history shows
                if labelled and "expert_actions" not in seg:
                    raise ValueError(f"{seg['shard']} of {directory} holds no expert_actions: targets='expert' needs "
                                     f"a recording made with the Markov expert (--expert markov)")
                labels = seg["expert_actions"] if labelled else actions
                if layout_obs and "layout_obs" not in seg:
                    raise ValueError(f"{seg['shard']} of {directory} holds no layout_obs (record with --layout-obs)")
                if action_history:  # the actions executed before each frame, across the shard's earlier segments
                    if (directory, seg["shard"]) != shard:
                        shard, shard_end, before = (directory, seg["shard"]), 0, np.zeros_like(before)
                    if seg["start"] != shard_end:
                        raise ValueError(f"{seg['shard']} of {directory}: a successful segment starts at frame "
                                         f"{seg['start']}, after a gap; its action history is unknown")
                    history = actions_before(actions, action_history, before)
                    shard_end, before = seg["end"], np.concatenate([before, actions])[-action_history:]
                padded = np.concatenate([labels, np.tile(np.r_[np.zeros(6), labels[-1, 6]], (chunk - 1, 1))])
                perturbed = np.concatenate([seg["perturbed"], np.zeros(chunk - 1, bool)])
                window = np.lib.stride_tricks.sliding_window_view(np.arange(n + chunk - 1), chunk)[:n]
                if not labelled:
                    keep = ~perturbed[window].any(axis=1)
                else:
                    keep = np.ones(n, bool) if seg["success"] else window[:, -1] < n
                if not keep.any():
                    continue
                for k in keys:
                    columns[k].append(seg[k][keep])
                if action_history:
                    columns[PREVIOUS_ACTIONS].append(np.ascontiguousarray(history[keep], np.float32))
                chunks.append(padded[window[keep]].astype(np.float32))
                masks.append(window[keep] < n)  # False: a "hold still" step padded past the segment's end
                if seg["task"] not in self.task_names:
                    self.task_names.append(seg["task"])
                tasks.append(np.full(int(keep.sum()), self.task_names.index(seg["task"]), np.int16))
                scenes += [seg["scene"]] * int(keep.sum())
                self.n_segments += 1
        if not chunks:
            raise ValueError(f"no {'labelled' if labelled else 'successful demonstration'} frames in "
                             f"{list(map(str, directories))}")
        self.obs = {k: np.concatenate(v) for k, v in columns.items()}
        self.actions = np.concatenate(chunks)
        self.masks = np.concatenate(masks)
        self.tasks = np.concatenate(tasks)
        self.scenes = np.array(scenes)
        # every training instruction of every recorded task, embedded once: (n_tasks, n_paraphrases, 384); a task
        # with fewer paraphrases than the most repeats its own cyclically, so each is drawn about equally often
        language = make_env(recording_env_id(directories), "state") if env is None else env
        try:
            sentences = [training_instructions(language, t, paraphrases) for t in self.task_names]
            width = max(map(len, sentences))
            embed = language.get_wrapper_attr("embed_instruction")
            self.paraphrases = np.stack([np.stack([embed(group[i % len(group)]) for i in range(width)])
                                         for group in sentences]).astype(np.float32)
            self.mixed_parts = _parts_to_mix(language, self.task_names, self.obs) if layout_mixing else None
        finally:
            if env is None:
                language.close()

    def __len__(self) -> int:
        return len(self.actions)

    def batch(self, index: np.ndarray, rng: np.random.Generator, lang_noise: float = 0.0,
              lang_shift: float = 0.0) -> tuple[dict, np.ndarray]:
        obs = {k: v[index] for k, v in self.obs.items()}
        choice = rng.integers(self.paraphrases.shape[1], size=len(index))
        obs["lang"] = self.paraphrases[self.tasks[index], choice]
        if lang_shift:
            obs["lang"] = rewording_shift(rng, obs["lang"], self.paraphrases, lang_shift)
        if lang_noise:
            obs["lang"] = obs["lang"] + embedding_noise(rng, obs["lang"].shape, lang_noise)
        if self.mixed_parts is not None:
            layout = obs["layout_obs"]  # a copy (fancy indexing): the dataset's frames stay as recorded
            for part, mixed in enumerate(self.mixed_parts.T):
                rows = np.flatnonzero(mixed[self.tasks[index]])
                donors = rng.integers(len(self), size=len(rows))
                layout[rows, 3 * part:3 * part + 3] = self.obs["layout_obs"][donors, 3 * part:3 * part + 3]
        return obs, self.actions[index]


def _parts_to_mix(env, task_names: Sequence[str], obs: dict) -> np.ndarray:
    """(n_tasks, n_parts) bool: which layout parts each task does not depend on (``layout_mixing``)."""
    try:
        parts = tuple(env.get_wrapper_attr("layout_parts"))
        depends = env.get_wrapper_attr("task_layout_parts")
    except AttributeError:
        raise ValueError("layout_mixing needs an env that offers layout_parts and task_layout_parts(task)") from None
    if 3 * len(parts) != obs["layout_obs"].shape[1]:
        raise ValueError(f"the recordings' layout_obs holds {obs['layout_obs'].shape[1]} numbers, the env reports "
                         f"{len(parts)} parts {list(parts)} (three each)")
    used = [set(depends(task)) for task in task_names]
    return np.array([[part not in own for part in parts] for own in used], bool)


def embedding_noise(rng: np.random.Generator, shape: tuple, norm: float) -> np.ndarray:
    """Isotropic Gaussian noise whose rows have norm ≈ ``norm``: CALVIN's held-out instruction of a task sits at
    cosine ≈ 0.9 from its training paraphrases (distance ≈ 0.45), where a policy that saw only a few exact points
    per task has never been; noise teaches it the neighbourhood."""
    return (rng.standard_normal(shape) * (norm / np.sqrt(shape[-1]))).astype(np.float32)


def rewording_shift(rng: np.random.Generator, lang: np.ndarray, paraphrases: np.ndarray, scale: float) -> np.ndarray:
    """Each row of ``lang`` moved by ``scale`` times a rewording, renormalised: the difference between two training
    paraphrases of one randomly drawn task (``paraphrases``: (n_tasks, n_paraphrases, dim)). Two wordings of one
    task differ in style, not meaning; carried over to another task's instruction, the difference is a rewording
    the policy never saw, along the directions in which real rewordings move the embedding (a held-out
    instruction differs from its training paraphrases in wording only, not in any isotropic direction)."""
    n_tasks, n_paraphrases = paraphrases.shape[:2]
    donors = rng.integers(n_tasks, size=len(lang))
    first, second = rng.integers(n_paraphrases, size=(2, len(lang)))
    shifted = lang + scale * (paraphrases[donors, first] - paraphrases[donors, second])
    return (shifted / np.linalg.norm(shifted, axis=1, keepdims=True)).astype(np.float32)


def make_env(env_id: str, obs_mode: str, **kwargs):
    """``gym.make(env_id, obs_mode=..., **kwargs)``, with a clear error for an id nobody registered."""
    import gymnasium as gym

    try:
        return gym.make(env_id, obs_mode=obs_mode, **kwargs)
    except gym.error.NameNotFound:
        raise ValueError(f"the recordings were made in {env_id!r}, which is not registered: import the package that "
                         f"registers it first (for the CALVIN replica: import envs)") from None
