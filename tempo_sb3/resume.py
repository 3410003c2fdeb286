"""Resumable TEMPO / FlowerRL runs: every N chunks, a checkpoint that holds what the run needs to go on.

A checkpoint is a folder ``step_<num_timesteps>`` in the run's ``resume/``: the model zip (weights, both loops'
optimizers and update counters, ``num_timesteps``), both replay buffers and ``checkpoint.json`` (the step and the
run's budget). It is written into a hidden folder beside it and renamed into place, so a kill at any moment, in the
middle of writing included, leaves every earlier checkpoint whole; the last ``keep`` (two) are kept.

``train.py`` writes them (``--checkpoint-freq``) and marks its run folder with the command that made it
(``command.json``: a fingerprint of the algorithm, env, config file's text, overrides, pretrained file, seed and
budget). Rerun with the same command, it finds the unfinished run and continues its newest checkpoint in the same
folder with ``num_timesteps`` and the loops' counters intact (SB3's ``learn(remaining, reset_num_timesteps=False)``),
so ``learning_starts`` does not apply again and the budget is the original one. Not restored: the envs' and the
random generators' states (the continued run is a run from that checkpoint, not the bit-identical continuation of
one never stopped), and rl-zoo3's monitor log and ``evaluations.npz`` start again at the resumed step.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

from tempo_sb3.model_files import atomic_write_json

RESUME_FOLDER = "resume"  # in the run folder
COMMAND_FILE = "command.json"  # in the run folder: which command made it, and whether it finished
CHECKPOINT_FILE = "checkpoint.json"  # in a checkpoint folder, written last
MODEL, BUFFERS = "model.zip", "replay_buffer.pkl"  # the names rl-zoo3's -i reads (the buffers beside the zip)


def command_fingerprint(settings: dict) -> str:
    """A short sha256 of the settings that define a run (JSON, keys sorted)."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


def mark_run(run: Path, fingerprint: str) -> None:
    atomic_write_json(Path(run) / COMMAND_FILE, {"fingerprint": fingerprint, "finished": False})


def mark_finished(run: Path) -> None:
    """The run reached its budget: record it and drop its resume checkpoints (the buffers are large)."""
    record = json.loads((Path(run) / COMMAND_FILE).read_text())
    atomic_write_json(Path(run) / COMMAND_FILE, {**record, "finished": True})
    shutil.rmtree(Path(run) / RESUME_FOLDER, ignore_errors=True)


def write_checkpoint(model, folder, total_timesteps: int, keep: int = 2) -> Path:
    """The model, its buffers and ``checkpoint.json`` into ``folder/step_<num_timesteps>``, atomically; then all but
    the newest ``keep`` complete checkpoints are removed."""
    folder = Path(folder)
    final = folder / f"step_{model.num_timesteps:010d}"
    partial = folder / f".{final.name}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    model.save(partial / MODEL)
    model.save_replay_buffer(partial / BUFFERS)
    atomic_write_json(partial / CHECKPOINT_FILE, {"num_timesteps": int(model.num_timesteps),
                                            "total_timesteps": int(total_timesteps)})
    shutil.rmtree(final, ignore_errors=True)
    os.replace(partial, final)
    _fsync_folder(folder)
    for old in complete_checkpoints(folder)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _fsync_folder(folder: Path) -> None:
    descriptor = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def complete_checkpoints(folder) -> list[Path]:
    """The checkpoints in ``folder`` that were written to the end, oldest first (a hidden partial one never counts)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [path for path in folder.glob("step_*")
             if all((path / name).is_file() for name in (MODEL, BUFFERS, CHECKPOINT_FILE))]
    return sorted(found, key=lambda path: path.name)


def find_resumable(log_path, env_name: str, fingerprint: str) -> tuple[int, Path] | None:
    """(N, newest checkpoint) of the unfinished run ``log_path/<env_name>_N`` made by the command with this
    fingerprint, the newest such run if several; None when there is none with a complete checkpoint."""
    runs = []
    for run in Path(log_path).glob(f"{env_name}_*"):
        suffix = run.name[len(env_name) + 1:]
        if not suffix.isdigit() or not (run / COMMAND_FILE).is_file():
            continue
        try:
            record = json.loads((run / COMMAND_FILE).read_text())
        except json.JSONDecodeError:
            continue
        checkpoints = complete_checkpoints(run / RESUME_FOLDER)
        if record.get("fingerprint") == fingerprint and not record.get("finished") and checkpoints:
            runs.append((int(suffix), checkpoints[-1]))
    return max(runs) if runs else None


class CheckpointEvery(BaseCallback):
    """A resume checkpoint (``write_checkpoint``) every ``every`` env steps, counted on ``num_timesteps`` so that a
    resumed run keeps the same schedule. It is written when the next collection starts, that is after the training
    round of the step it is named for: the state an uninterrupted run has there, updates included."""

    def __init__(self, folder, every: int, total_timesteps: int, keep: int = 2):
        super().__init__()
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"checkpoint interval must be a positive int, got {every!r}")
        self.folder, self.every, self.total_timesteps, self.keep = Path(folder), every, int(total_timesteps), keep
        self.next_step = every

    def _due_after(self, step: int) -> int:
        return (step // self.every + 1) * self.every

    def _on_training_start(self) -> None:
        self.next_step = self._due_after(self.model.num_timesteps)

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self.next_step:
            write_checkpoint(self.model, self.folder, self.total_timesteps, self.keep)
            self.next_step = self._due_after(self.model.num_timesteps)

    def _on_step(self) -> bool:
        return True
