"""The recording format the library reads: demonstrations as a folder of ``manifest.json`` and one compressed
``shard_NNNNNN.npz`` per episode (docs/design.md, "The recording format"). ``envs.demos`` writes it; SFT
(``tempo_sb3.sft``) and demonstrations in replay (``tempo_sb3.demo_replay``) read it through this module alone.

A shard holds T frames (frame t = the observation before action t, and that action) under ``FRAME_KEYS`` and one
row per segment under ``seg_*`` (frame range [start, end), task, instruction, success, perturbed, also); the
manifest lists the shards, their segments and the recording's config. Shards are read with ``allow_pickle=False``:
loading a recording never runs code from it.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

MANIFEST = "manifest.json"
FRAME_KEYS = ("rgb_static", "rgb_gripper", "robot_obs", "scene_obs", "rel_actions", "perturbed")
# Held by some recordings: the expert's own action at every frame (a Markov expert's label, also where a policy or
# noise drove) and the layout observation (where the table's parts stand).
OPTIONAL_FRAME_KEYS = ("expert_actions", "layout_obs")


def is_recording(directory) -> bool:
    return (Path(directory) / MANIFEST).is_file()


def read_manifest(directory) -> dict:
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no {MANIFEST} in {directory}: not a recording")
    return json.loads(path.read_text())


def load_shard(path) -> dict:
    """A shard's arrays (FRAME_KEYS, seg_*), ``scene``/``episode``/``seed`` as Python values, and ``segments``: a list
    of dicts with start, end, task, instruction, success, perturbed, also."""
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {key: data[key] for key in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:  # truncated, foreign or pickled content
        raise ValueError(f"{path} is not a readable recording shard ({error})") from error
    for key, values in out.items():  # a NaN frame would train a NaN policy without a word
        bad = ~np.isfinite(values) if values.dtype.kind == "f" else None
        if bad is not None and bad.any():
            frames = int(bad.any(axis=tuple(range(1, values.ndim))).sum())
            raise ValueError(f"{path}: {key} holds non-finite values (NaN or inf) in {frames} frames")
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


def iter_segments(directory, tasks: Sequence[str] | None = None, success: bool | None = None) -> Iterator[dict]:
    """Every segment of a recording, in shard order: its manifest fields (task, instruction, success, perturbed,
    also, start, end), ``scene``, ``shard``, and its frames (FRAME_KEYS, and the OPTIONAL_FRAME_KEYS the shard holds,
    sliced to [start, end)). ``tasks`` / ``success``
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
                frames = {key: shard[key][seg["start"]:seg["end"]] for key in (*FRAME_KEYS, *OPTIONAL_FRAME_KEYS)
                          if key in shard}
                yield {**seg, "scene": shard["scene"], "shard": entry["file"], **frames}


def actions_before(actions: np.ndarray, length: int, earlier: np.ndarray | None = None) -> np.ndarray:
    """(T, length, 7): for each of the T recorded ``actions``, the ``length`` executed before it, oldest first, as an
    env's action history shows them (``PREVIOUS_ACTIONS``, tempo_sb3/vla/backbone.py); ``earlier`` are the
    ``length`` actions before the first (default zeros: a reset)."""
    earlier = np.zeros((length, actions.shape[1]), actions.dtype) if earlier is None else earlier
    lead = np.concatenate([earlier, actions])
    return np.lib.stride_tricks.sliding_window_view(lead[:-1], length, axis=0).transpose(0, 2, 1)
