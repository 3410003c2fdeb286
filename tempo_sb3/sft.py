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
from tempo_sb3.demo_dataset import (IMAGE_KEYS, TARGETS, DemoDataset, make_env, recording_env_id,
                                    recording_env_options)
from tempo_sb3.model_files import atomic_write_json, load_torch, save_torch
from tempo_sb3.progress import LoggedProgress

CHECKPOINT, POLICY, CONFIG = "checkpoint.pt", "policy.pt", "sft_config.json"
LR_SCHEDULES = ("constant", "cosine")
# what a run started from another policy's weights (init_from) may add to it: these keep their start
NEW_PARTS = ("backbone.instruction_bottleneck.",)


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
    lang_shift: float = 0.0  # > 0: add this times a rewording (two paraphrases of a random task, subtracted), 0 = off
    action_history: int = 0  # > 0: the policy also sees the last N actions sent (the env's action_history); state only
    paraphrases: int | None = None  # train on the first N training paraphrases of each CALVIN task (None: all 12)
    targets: str = "executed"  # or "expert": the Markov expert's label at every frame (DAgger), see DemoDataset
    layout_obs: bool | None = None  # the policy sees the recordings' layout_obs: None as they hold it, False never
    layout_mixing: bool = False  # vary the layout parts a sample's task does not depend on (DemoDataset)
    expert: str = "flow"  # the action expert: "flow" (FLOWER's rectified flow) or "mse" (a regression head)
    standardize_actions: bool = False  # the expert works in per-dimension standardised action units
    mask_padding: bool = False  # a chunk's "hold still" steps past its segment's end are left out of the loss
    task_bottleneck: bool = False  # state backbone: read the instruction through a task classifier (vla/instruction.py)
    task_loss: float = 0.0  # weight of that classifier's cross-entropy against each sample's task, 0 = off
    init_from: str | None = None  # a fresh run starts from this saved policy's weights (new parts keep their start)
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
        if self.expert not in ("flow", "mse"):
            raise ValueError(f"expert must be 'flow' or 'mse', got {self.expert!r}")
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
        if isinstance(self.lang_shift, bool) or not isinstance(self.lang_shift, (int, float)) \
                or not 0 <= self.lang_shift <= 2:
            raise ValueError(f"lang_shift must be a number in [0, 2], got {self.lang_shift!r}")
        if self.ema is not None and not 0 < self.ema < 1:
            raise ValueError(f"ema must be in (0, 1), got {self.ema!r}")
        if self.minutes is not None and not (isinstance(self.minutes, (int, float)) and self.minutes > 0):
            raise ValueError(f"minutes must be > 0 (or None: no time limit), got {self.minutes!r}")
        if self.task_bottleneck and self.backbone != "state":
            raise ValueError(f"task_bottleneck needs the state backbone, got backbone {self.backbone!r}")
        if isinstance(self.task_loss, bool) or not isinstance(self.task_loss, (int, float)) or not self.task_loss >= 0:
            raise ValueError(f"task_loss must be a number >= 0, got {self.task_loss!r}")
        if self.task_loss and not self.task_bottleneck:
            raise ValueError(f"task_loss={self.task_loss} trains the task bottleneck's classifier: it needs "
                             "task_bottleneck=True")
        if self.init_from is not None and not Path(self.init_from).is_file():
            raise ValueError(f"init_from {self.init_from}: no such policy file")
        if not self.demos:
            raise ValueError("no demonstration folders given")


# --- the dataset -----------------------------------------------------------------------------------------------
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
def make_policy(config: SFTConfig, observation_space, action_space, env_options: dict | None = None,
                task_names: Sequence[str] = ()):
    """The policy SFT trains; ``task_names``: the bottleneck's classes when ``config.task_bottleneck``."""
    from tempo_sb3.policies import VLAPolicy

    kwargs = dict(config.policy_kwargs)
    kwargs.setdefault("expert", config.expert)
    if config.task_bottleneck:
        kwargs["backbone_kwargs"] = {**kwargs.get("backbone_kwargs", {}), "instruction_classes": sorted(task_names)}
    if config.standardize_actions:
        kwargs["expert_kwargs"] = {**kwargs.get("expert_kwargs", {}), "standardize": True}
    if env_options:
        kwargs["env_options"] = env_options
    return VLAPolicy(observation_space, action_space, None, backbone=config.backbone, **kwargs)


def env_spaces(env_id: str, obs_mode: str, chunk: int, static_resolution: int = 64, gripper_resolution: int = 64,
               action_history: int = 0, layout_obs: bool = False):
    """The chunk env's observation and action spaces (the policy is built for them)."""
    history = dict(action_history=action_history) if action_history else {}
    if layout_obs:
        history["layout_obs"] = True
    env = make_env(env_id, obs_mode, action_chunk=chunk, static_resolution=static_resolution,
                   gripper_resolution=gripper_resolution, **history)
    spaces = env.observation_space, env.action_space
    env.close()
    return spaces


def initialise_from(policy, path: str | Path) -> list[str]:
    """Copy a saved policy's weights into ``policy`` (same spaces and parts; parts the saved one lacks, such as a
    task bottleneck added now, keep their start, and nothing else may be missing). Returns the names of the
    parameters left at their start."""
    saved = load_torch(path)
    if not isinstance(saved, dict) or "state_dict" not in saved:
        raise ValueError(f"init_from {path} is not a saved VLAPolicy (policy.pt)")
    try:
        missing, unexpected = policy.load_state_dict(saved["state_dict"], strict=False)
    except RuntimeError as error:  # a parameter of another shape: another observation layout or size
        raise ValueError(f"init_from {path} was built for other spaces or sizes: {error}") from None
    if unexpected:
        raise ValueError(f"init_from {path} holds parameters this policy does not have: {unexpected[:5]}")
    foreign = [name for name in missing if not name.startswith(NEW_PARTS)]
    if foreign:
        raise ValueError(f"init_from {path} lacks parameters of this policy beyond the parts it may add "
                         f"{list(NEW_PARTS)}: {foreign[:5]}")
    return list(missing)


def recognition_loss(policy, lang: th.Tensor, classes: th.Tensor) -> th.Tensor:
    """The task bottleneck's cross-entropy: its classifier's logits against each sample's task."""
    return th.nn.functional.cross_entropy(policy.backbone.instruction_bottleneck.logits(lang), classes)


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
    # atomic: an interrupted save never leaves a broken checkpoint
    save_torch({"policy": policy.state_dict(), "optimizer": policy.optimizer.state_dict(),
                "ema": None if ema is None else ema.state_dict(), "step": step, "elapsed": elapsed,
                "numpy_rng": rng.bit_generator.state,
                "torch_rng": generator.get_state(), "global_torch_rng": th.get_rng_state()}, path)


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
        # what runs made before these settings had
        defaults = {"action_history": 0, "targets": "executed", "layout_obs": None, "expert": "flow",
                    "standardize_actions": False, "mask_padding": False, "task_bottleneck": False}
        mismatched = {k for k in ("backbone", "chunk", "action_history", "policy_kwargs", "seed", *defaults)
                      if previous.get(k, defaults.get(k)) != asdict(config)[k]}
        if mismatched:
            raise ValueError(f"{out} holds a run with other settings ({sorted(mismatched)}); use a new --out")
    th.set_num_threads(config.threads)
    th.manual_seed(config.seed)

    env_id = recording_env_id(config.demos)
    recorded = recording_env_options(config.demos)
    layout = recorded["layout_obs"] if config.layout_obs is None else config.layout_obs
    if layout and not recorded["layout_obs"]:
        raise ValueError("layout_obs=True: the recordings hold no layout_obs (record with --layout-obs)")
    dataset = DemoDataset(config.demos, config.backbone, config.chunk, config.action_history, config.paraphrases,
                          targets=config.targets, layout_obs=layout, layout_mixing=config.layout_mixing)
    observation_space, action_space = env_spaces(
        env_id, config.backbone, config.chunk,
        *(dataset.obs[k].shape[1] for k in IMAGE_KEYS) if config.backbone == "rgb" else (64, 64),
        action_history=config.action_history, layout_obs=layout)
    # the recorded actions were added to this reference: the policy's actions must be too, wherever it runs
    reference = recorded["action_reference"]
    policy = make_policy(config, observation_space, action_space,
                         env_options={"action_reference": reference} if reference != "target" else None,
                         task_names=dataset.task_names)
    features = policy.backbone.raw_features({k: th.as_tensor(v[:200_000]) for k, v in dataset.obs.items()})
    policy.backbone.set_normalization(features.mean(0).numpy(), features.std(0).numpy())
    if config.standardize_actions:
        flat = dataset.actions[dataset.masks]  # the real steps of every chunk, (N, action_dim)
        policy.expert.set_action_normalization(flat.mean(0), flat.std(0))
    bottleneck = getattr(policy.backbone, "instruction_bottleneck", None)
    task_class = None
    if bottleneck is not None:
        bottleneck.set_prototypes(dict(zip(dataset.task_names, dataset.paraphrases)))
        task_class = th.as_tensor(bottleneck.class_index(dataset.task_names))  # dataset task index -> class
    checkpoint = out / CHECKPOINT
    if config.init_from is not None and not checkpoint.exists():
        initialise_from(policy, config.init_from)
    ema = copy.deepcopy(policy) if config.ema else None
    # written once the inputs have been read: a run refused for its inputs leaves an earlier run's config alone
    atomic_write_json(config_path, {**asdict(config), "demos": list(map(str, config.demos))})

    rng, generator, step, before = np.random.default_rng(config.seed), th.Generator().manual_seed(config.seed), 0, 0.0
    if checkpoint.exists():
        state = load_torch(checkpoint)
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
    start, losses, task_losses = time.time(), [], []
    columns = (TextColumn("SFT"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.4f}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with LoggedProgress(*columns, disable=not progress) as bar:
        task = bar.add_task("sft", total=config.steps, completed=step, loss=float("nan"))
        while step < config.steps:
            if config.minutes is not None and before + time.time() - start > 60 * config.minutes:
                break
            index = rng.integers(len(dataset), size=config.batch_size)
            obs, actions = _to_tensors(*dataset.batch(index, rng, config.lang_noise, config.lang_shift))
            mask = th.as_tensor(dataset.masks[index]) if config.mask_padding else None
            if config.backbone == "rgb":
                for key in IMAGE_KEYS:
                    obs[key] = random_shift(obs[key], config.augment_shift, generator)
            for group in policy.optimizer.param_groups:
                group["lr"] = _learning_rate(config, step)
            loss = flow = policy.flow_loss(obs, actions, mask)
            if config.task_loss:
                recognition = recognition_loss(policy, obs["lang"], task_class[dataset.tasks[index]])
                loss = flow + config.task_loss * recognition
                task_losses.append(recognition.item())
            if not th.isfinite(loss):  # stop before the step spoils the weights; the last checkpoint stays as it was
                raise FloatingPointError(f"SFT loss is {loss.item()} at step {step + 1}: training stopped, "
                                         f"{checkpoint} (if any) holds the last good state")
            policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            policy.optimizer.step()
            if ema is not None:
                with th.no_grad():
                    for p_ema, p in zip(ema.parameters(), policy.parameters()):
                        p_ema.lerp_(p, 1 - config.ema)
            step += 1
            losses.append(flow.item())
            bar.update(task, completed=step, loss=float(np.mean(losses[-50:])))
            if step % config.log_every == 0:
                logger.record("sft/flow_loss", float(np.mean(losses[-config.log_every:])))
                logger.record("sft/learning_rate", _learning_rate(config, step))
                if task_losses:
                    logger.record("sft/task_loss", float(np.mean(task_losses[-config.log_every:])))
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
    atomic_write_json(out / "sft_summary.json", summary)
    return summary
