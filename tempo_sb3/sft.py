"""Supervised pretraining (SFT) of a VLAPolicy by flow matching on recorded demonstrations.

    python train.py --algo sft --demos data/play_abc --backbone state --out runs/sft_state_abc --minutes 30

Each sample is one frame of a successful demonstration segment: its observation (state or the two cameras, plus
``robot_obs``), the embedding of a random training paraphrase of the segment's task, and the chunk of the next
``chunk`` recorded actions; a chunk that runs past the segment's end is padded with "hold still" (zero motion,
the last gripper command), since the oracle ended the segment there. Frames whose chunk contains an injected
perturbation are not used as targets (the recorder flags them): the learner sees the perturbed states through the
corrections that follow, never imitates the noise itself. Training is end to end through backbone, projection and
expert (the sentence encoder stays frozen: embeddings are precomputed). The run writes TensorBoard scalars,
checkpoints every ``save_every`` steps (``checkpoint.pt``: weights, optimizer, EMA, step, RNG states) and resumes
from it when rerun with the same ``--out``; the final policy is ``policy.pt`` (``VLAPolicy.load``).
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch as th
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from stable_baselines3.common.logger import CSVOutputFormat, configure

from tempo_sb3.checks import positive_int
from tempo_sb3.progress import LoggedProgress
from tempo_sb3.recordings import actions_before, is_recording, iter_segments, read_manifest
from tempo_sb3.vla.backbone import PREVIOUS_ACTIONS

IMAGE_KEYS = ("rgb_static", "rgb_gripper")
UNNAMED_RECORDING_ENV = "CalvinReplica-D-v0"  # what a recording that names no env was made in (CALVIN's scenes)
CHECKPOINT, POLICY, CONFIG = "checkpoint.pt", "policy.pt", "sft_config.json"
LR_SCHEDULES = ("constant", "cosine")
TARGETS = ("executed", "expert")


@dataclass
class SFTConfig:
    demos: Sequence[str]
    out: str
    backbone: str = "state"
    chunk: int = 10
    steps: int = 20_000
    minutes: float | None = None  # stop earlier once the run (resumes included) has trained this long
    batch_size: int = 128
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 500
    lr_schedule: str = "constant"  # or "cosine": decay from lr to lr * min_lr_ratio at ``steps`` (after the warm-up)
    min_lr_ratio: float = 0.05
    ema: float | None = None  # e.g. 0.999: keep an exponential moving average of the weights and export it
    augment_shift: int = 4  # rgb: random shift of up to this many pixels (pad + crop), 0 = off
    lang_noise: float = 0.0  # norm of the Gaussian noise added to each sample's (unit) instruction embedding, 0 = off
    action_history: int = 0  # > 0: the policy also sees the last N actions sent (the env's action_history); state only
    paraphrases: int | None = None  # train on the first N training paraphrases of each CALVIN task (None: all 12)
    targets: str = "executed"  # or "expert": the Markov expert's label at every frame (DAgger), see DemoDataset
    save_every: int = 1000
    log_every: int = 100
    seed: int = 0
    threads: int = 2
    policy_kwargs: dict = field(default_factory=dict)

    def validate(self) -> None:
        if self.backbone not in ("state", "rgb"):
            raise ValueError(f"backbone must be 'state' or 'rgb', got {self.backbone!r}")
        for name in ("chunk", "steps", "batch_size", "save_every", "log_every", "threads"):
            positive_int(name, getattr(self, name))
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr!r}")
        if self.targets not in TARGETS:
            raise ValueError(f"targets must be one of {list(TARGETS)}, got {self.targets!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {list(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if not 0 <= self.min_lr_ratio <= 1:
            raise ValueError(f"min_lr_ratio must be in [0, 1], got {self.min_lr_ratio!r}")
        if isinstance(self.action_history, bool) or not isinstance(self.action_history, int) or self.action_history < 0:
            raise ValueError(f"action_history must be a non-negative int, got {self.action_history!r}")
        if self.action_history and self.backbone != "state":
            raise ValueError(f"action_history={self.action_history} needs the state backbone (the rgb backbone does "
                             f"not read previous actions), got backbone {self.backbone!r}")
        if self.paraphrases is not None and (isinstance(self.paraphrases, bool) or not isinstance(self.paraphrases, int)
                                             or self.paraphrases < 1):
            raise ValueError(f"paraphrases must be a positive int or None (all), got {self.paraphrases!r}")
        if not 0 <= self.lang_noise <= 1:
            raise ValueError(f"lang_noise must be in [0, 1] (the embedding has norm 1), got {self.lang_noise!r}")
        if self.ema is not None and not 0 < self.ema < 1:
            raise ValueError(f"ema must be in (0, 1), got {self.ema!r}")
        if not self.demos:
            raise ValueError("no demonstration folders given")


# --- the dataset -----------------------------------------------------------------------------------------------
def training_instructions(env, task: str, paraphrases: int | None = None) -> tuple[str, ...]:
    """The instructions a task is trained with: the first ``paraphrases`` (None: all) of the env's training
    instructions for it (``env.training_instructions(task)``, docs/design.md §5)."""
    try:
        instructions = env.get_wrapper_attr("training_instructions")
    except AttributeError:
        raise ValueError("SFT needs an env that offers training_instructions(task) and embed_instruction(text) "
                         "(docs/design.md §5)") from None
    return tuple(instructions(task)[:paraphrases])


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
    are left out (no oracle ended it there, so "hold still" is no label)."""

    def __init__(self, directories: Sequence[str | Path], obs_mode: str, chunk: int = 10, action_history: int = 0,
                 paraphrases: int | None = None, env=None, targets: str = "executed"):
        """``env``: where the tasks' training instructions and their embeddings come from; None: an env of the
        recordings' own id (``recording_env_id``)."""
        if targets not in TARGETS:
            raise ValueError(f"targets must be one of {list(TARGETS)}, got {targets!r}")
        labelled = targets == "expert"
        keys = ["robot_obs", "scene_obs"] + (list(IMAGE_KEYS) if obs_mode == "rgb" else [])
        columns = {k: [] for k in keys + ([PREVIOUS_ACTIONS] if action_history else [])}
        shard, shard_end, before = None, 0, np.zeros((action_history, 7), np.float32)
        chunks, tasks, scenes = [], [], []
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
        finally:
            if env is None:
                language.close()

    def __len__(self) -> int:
        return len(self.actions)

    def batch(self, index: np.ndarray, rng: np.random.Generator, lang_noise: float = 0.0) -> tuple[dict, np.ndarray]:
        obs = {k: v[index] for k, v in self.obs.items()}
        choice = rng.integers(self.paraphrases.shape[1], size=len(index))
        obs["lang"] = self.paraphrases[self.tasks[index], choice]
        if lang_noise:
            obs["lang"] = obs["lang"] + embedding_noise(rng, obs["lang"].shape, lang_noise)
        return obs, self.actions[index]


def embedding_noise(rng: np.random.Generator, shape: tuple, norm: float) -> np.ndarray:
    """Isotropic Gaussian noise whose rows have norm ≈ ``norm``: CALVIN's held-out instruction of a task sits at
    cosine ≈ 0.9 from its training paraphrases (distance ≈ 0.45), where a policy that saw only a few exact points
    per task has never been; noise teaches it the neighbourhood."""
    return (rng.standard_normal(shape) * (norm / np.sqrt(shape[-1]))).astype(np.float32)


def random_shift(images: th.Tensor, pad: int, generator: th.Generator) -> th.Tensor:
    """DrQ-style augmentation of (B, H, W, C) images: replicate-pad by ``pad`` and crop back at a random offset."""
    if pad == 0:
        return images
    b, h, w, _ = images.shape
    padded = th.nn.functional.pad(images.permute(0, 3, 1, 2).float(), (pad,) * 4, mode="replicate")
    offsets = th.randint(0, 2 * pad + 1, (b, 2), generator=generator).tolist()
    crops = [padded[i, :, y:y + h, x:x + w] for i, (y, x) in enumerate(offsets)]
    return th.stack(crops).permute(0, 2, 3, 1)


# --- the training loop -----------------------------------------------------------------------------------------
def make_policy(config: SFTConfig, observation_space, action_space):
    from tempo_sb3.policies import VLAPolicy

    return VLAPolicy(observation_space, action_space, None, backbone=config.backbone, **config.policy_kwargs)


def make_env(env_id: str, obs_mode: str, **kwargs):
    """``gym.make(env_id, obs_mode=..., **kwargs)``, with a clear error for an id nobody registered."""
    import gymnasium as gym

    try:
        return gym.make(env_id, obs_mode=obs_mode, **kwargs)
    except gym.error.NameNotFound:
        raise ValueError(f"the recordings were made in {env_id!r}, which is not registered: import the package that "
                         f"registers it first (for the CALVIN replica: import envs)") from None


def env_spaces(env_id: str, obs_mode: str, chunk: int, static_resolution: int = 64, gripper_resolution: int = 64,
               action_history: int = 0):
    """The chunk env's observation and action spaces (the policy is built for them)."""
    history = dict(action_history=action_history) if action_history else {}
    env = make_env(env_id, obs_mode, action_chunk=chunk, static_resolution=static_resolution,
                   gripper_resolution=gripper_resolution, **history)
    spaces = env.observation_space, env.action_space
    env.close()
    return spaces


def _to_tensors(obs: dict, actions: np.ndarray) -> tuple[dict, th.Tensor]:
    return {k: th.as_tensor(v) for k, v in obs.items()}, th.as_tensor(actions)


def _learning_rate(config: SFTConfig, step: int) -> float:
    """Linear warm-up, then constant or a cosine decay to ``lr * min_lr_ratio`` at ``steps``."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    if config.lr_schedule == "constant":
        return config.lr
    progress = min(1.0, (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps))
    floor = config.lr * config.min_lr_ratio
    return floor + 0.5 * (config.lr - floor) * (1 + np.cos(np.pi * progress))


def _save_checkpoint(path: Path, policy, ema, step: int, elapsed: float, rng: np.random.Generator,
                     generator: th.Generator) -> None:
    tmp = path.with_suffix(".tmp")
    th.save({"policy": policy.state_dict(), "optimizer": policy.optimizer.state_dict(),
             "ema": None if ema is None else ema.state_dict(), "step": step, "elapsed": elapsed,
             "numpy_rng": rng.bit_generator.state,
             "torch_rng": generator.get_state(), "global_torch_rng": th.get_rng_state()}, tmp)
    tmp.replace(path)  # atomic: an interrupted save never leaves a broken checkpoint


def _progress_rows_up_to(path: Path, step: int) -> list[str]:
    """The header and rows of an earlier run's progress.csv logged at or before ``step`` (the checkpoint it
    resumes from; rows logged after it are trained again). Empty for a fresh run."""
    if step == 0 or not path.is_file():
        return []
    lines = path.read_text().splitlines()
    if not lines:
        return []
    header = lines[0].split(",")
    if "sft/step" not in header:  # written before the step column existed: keep it all
        return lines
    column = header.index("sft/step")
    return [lines[0], *(line for line in lines[1:] if int(line.split(",")[column]) <= step)]


def _restore_progress_rows(logger, rows: list[str]) -> None:
    """SB3's CSV writer truncates progress.csv when it opens: write the resumed run's earlier rows back first."""
    if not rows:
        return
    csv = next(f for f in logger.output_formats if isinstance(f, CSVOutputFormat))
    csv.keys = rows[0].split(",")
    csv.file.write("\n".join(rows) + "\n")
    csv.file.flush()


def train_sft(config: SFTConfig, progress: bool = True) -> dict:
    """Run (or resume) SFT; returns a summary (steps, final loss, wall time, dataset size)."""
    config.validate()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    config_path = out / CONFIG
    if config_path.exists():
        previous = json.loads(config_path.read_text())
        defaults = {"action_history": 0, "targets": "executed"}  # what runs made before these settings had
        mismatched = {k for k in ("backbone", "chunk", "action_history", "policy_kwargs", "seed", "targets")
                      if previous.get(k, defaults.get(k)) != asdict(config)[k]}
        if mismatched:
            raise ValueError(f"{out} holds a run with other settings ({sorted(mismatched)}); use a new --out")
    config_path.write_text(json.dumps({**asdict(config), "demos": list(map(str, config.demos))}, indent=2))
    th.set_num_threads(config.threads)
    th.manual_seed(config.seed)

    env_id = recording_env_id(config.demos)
    dataset = DemoDataset(config.demos, config.backbone, config.chunk, config.action_history, config.paraphrases,
                          targets=config.targets)
    observation_space, action_space = env_spaces(
        env_id, config.backbone, config.chunk,
        *(dataset.obs[k].shape[1] for k in IMAGE_KEYS) if config.backbone == "rgb" else (64, 64),
        action_history=config.action_history)
    policy = make_policy(config, observation_space, action_space)
    features = policy.backbone.raw_features({k: th.as_tensor(v[:200_000]) for k, v in dataset.obs.items()})
    policy.backbone.set_normalization(features.mean(0).numpy(), features.std(0).numpy())
    ema = copy.deepcopy(policy) if config.ema else None

    rng, generator, step, before = np.random.default_rng(config.seed), th.Generator().manual_seed(config.seed), 0, 0.0
    checkpoint = out / CHECKPOINT
    if checkpoint.exists():
        state = th.load(checkpoint, weights_only=False)
        policy.load_state_dict(state["policy"])
        policy.optimizer.load_state_dict(state["optimizer"])
        if ema is not None and state["ema"] is not None:
            ema.load_state_dict(state["ema"])
        step, before = state["step"], state["elapsed"]
        rng.bit_generator.state = state["numpy_rng"]
        generator.set_state(state["torch_rng"])
        th.set_rng_state(state["global_torch_rng"])
    earlier_rows = _progress_rows_up_to(out / "tb" / "progress.csv", step)
    logger = configure(str(out / "tb"), ["tensorboard", "csv"])
    _restore_progress_rows(logger, earlier_rows)

    policy.set_training_mode(True)
    start, losses = time.time(), []
    columns = (TextColumn("SFT"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.4f}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with LoggedProgress(*columns, disable=not progress) as bar:
        task = bar.add_task("sft", total=config.steps, completed=step, loss=float("nan"))
        while step < config.steps:
            if config.minutes is not None and before + time.time() - start > 60 * config.minutes:
                break
            index = rng.integers(len(dataset), size=config.batch_size)
            obs, actions = _to_tensors(*dataset.batch(index, rng, config.lang_noise))
            if config.backbone == "rgb":
                for key in IMAGE_KEYS:
                    obs[key] = random_shift(obs[key], config.augment_shift, generator)
            for group in policy.optimizer.param_groups:
                group["lr"] = _learning_rate(config, step)
            loss = policy.flow_loss(obs, actions)
            policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            policy.optimizer.step()
            if ema is not None:
                with th.no_grad():
                    for p_ema, p in zip(ema.parameters(), policy.parameters()):
                        p_ema.lerp_(p, 1 - config.ema)
            step += 1
            losses.append(loss.item())
            bar.update(task, completed=step, loss=float(np.mean(losses[-50:])))
            if step % config.log_every == 0:
                logger.record("sft/flow_loss", float(np.mean(losses[-config.log_every:])))
                logger.record("sft/learning_rate", _learning_rate(config, step))
                logger.record("sft/step", step)
                logger.dump(step)
            if step % config.save_every == 0:
                _save_checkpoint(checkpoint, policy, ema, step, before + time.time() - start, rng, generator)
    _save_checkpoint(checkpoint, policy, ema, step, before + time.time() - start, rng, generator)
    exported = ema if ema is not None else policy
    exported.save(str(out / POLICY))
    logger.close()
    summary = dict(steps=step, final_loss=float(np.mean(losses[-100:])) if losses else None,
                   wall_minutes=(before + time.time() - start) / 60, frames=len(dataset), segments=dataset.n_segments,
                   env=env_id, policy=str(out / POLICY))
    (out / "sft_summary.json").write_text(json.dumps(summary, indent=2))
    return summary
