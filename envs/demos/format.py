"""The recording format the recorder writes: a folder of ``manifest.json`` and one compressed shard per episode.

Storage: one compressed shard per episode (``shard_000123.npz``, written to a temporary file then renamed) and
``manifest.json`` (config, per shard: file, episode, scene, frames, bytes, end_reason, start, segments), rewritten atomically
after each shard. Rerunning the same command resumes: shards listed in the manifest and present on disk are kept,
the others recorded. Episode i is seeded from (seed, i) alone, so resumed data equals an uninterrupted run; a larger
``--episodes`` extends a recording. A manifest written under another config (or another set of skills) is refused.

Shard keys, T frames (frame t = the observation before action t, and that action): ``rgb_static`` (T, S, S, 3)
uint8, ``rgb_gripper`` (T, G, G, 3) uint8, ``robot_obs`` (T, 15) float32, ``scene_obs`` (T, 24) float32,
``rel_actions`` (T, 7) float32 (CALVIN's name for the 7-D relative action, as executed: clipped to [-1, 1]),
``perturbed`` (T,) bool; with the Markov expert also ``expert_actions`` (T, 7) float32, the expert's own action at
every frame, the executed one or not (what DAgger trains on), and with the env's ``layout_obs`` option
``layout_obs`` (T, 18) float32 (envs/scene.py's ``LAYOUT_PARTS``); per segment ``seg_start``, ``seg_end`` (frame range [start, end)), ``seg_task``,
``seg_instruction``, ``seg_success``, ``seg_perturbed``, ``seg_also`` (comma-joined); and ``scene``, ``episode``,
``end_reason``, ``start_stream`` / ``start_index`` (the training chain it started from, see
``recorder.TrainStarts``). Segments are contiguous: the observation after a segment's last action is the next
segment's first frame; the observation after the episode's last action is not stored. Shards hold no Python objects
(they load with ``allow_pickle=False``); the benchmark writes them and only reads a manifest back (to resume), the
learner reads them with its own reader of this format.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from envs.files import atomic_write, atomic_write_text

FORMAT = 1
MANIFEST = "manifest.json"
FRAME_KEYS = ("rgb_static", "rgb_gripper", "robot_obs", "scene_obs", "rel_actions", "perturbed")
OPTIONAL_FRAME_KEYS = {"expert_actions": 7, "layout_obs": 18}  # key -> width; a shard holds one for all frames or not


# --- one episode in memory -----------------------------------------------------------------------------------------
@dataclass
class Segment:
    start: int
    end: int
    task: str
    instruction: str
    success: bool
    perturbed: bool
    also: list[str]  # other tasks whose oracles fired over the segment


class Episode:
    """Frames and segments of one episode, collected in memory; ``arrays()`` is its shard."""

    def __init__(self, scene: str, index: int, start: tuple[int, int], start_state: dict, static_resolution: int,
                 gripper_resolution: int):
        self.scene, self.index, self.start, self.start_state = scene, index, start, start_state
        self.resolutions = static_resolution, gripper_resolution
        self.frames: dict[str, list] = {key: [] for key in (*FRAME_KEYS, *OPTIONAL_FRAME_KEYS)}
        self.segments: list[Segment] = []
        self.end_reason = ""

    def __len__(self) -> int:
        return len(self.frames["rel_actions"])

    def add(self, obs: dict, action: np.ndarray, perturbed: bool, expert_action: np.ndarray | None = None) -> None:
        """One frame: the observation, the executed action, whether it was perturbed, and (Markov expert) the
        expert's own action there."""
        for key in ("rgb_static", "rgb_gripper", "robot_obs", "scene_obs"):
            self.frames[key].append(obs[key])
        self.frames["rel_actions"].append(action)
        self.frames["perturbed"].append(perturbed)
        for key, value in (("expert_actions", expert_action), ("layout_obs", obs.get("layout_obs"))):
            if value is not None:
                self.frames[key].append(value)
        if len({len(self.frames[k]) for k in ("rel_actions", *OPTIONAL_FRAME_KEYS) if self.frames[k]}) > 1:
            raise ValueError("an optional frame key (expert_actions, layout_obs) must be given at every frame or never")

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
        for key in OPTIONAL_FRAME_KEYS:
            if self.frames[key]:
                out[key] = np.asarray(self.frames[key], dtype=np.float32)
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


# --- writing -------------------------------------------------------------------------------------------------------
def shard_name(index: int) -> str:
    return f"shard_{index:06d}.npz"


def write_shard(path: Path, episode: Episode) -> int:
    """Write ``episode`` compressed, atomically; returns the size in bytes."""
    arrays = episode.arrays()
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))
    return Path(path).stat().st_size


def add_shard(out: Path, manifest: dict, index: int, scene: str, episode: Episode) -> None:
    """Write episode ``index`` as its shard and list it in the manifest (rewritten at once, so a resume keeps it)."""
    size = write_shard(out / shard_name(index), episode)
    manifest["shards"].append(dict(
        file=shard_name(index), episode=index, scene=scene, frames=len(episode), bytes=size,
        end_reason=episode.end_reason,
        start=dict(stream=episode.start[0], index=episode.start[1], state=episode.start_state),
        segments=[asdict(seg) for seg in episode.segments]))
    write_manifest(out, manifest)


def write_manifest(out: Path, manifest: dict) -> None:
    """Sort the shards by episode, update the totals and rewrite ``out``/manifest.json atomically."""
    manifest["shards"].sort(key=lambda e: e["episode"])
    segments = [s for e in manifest["shards"] for s in e["segments"]]
    manifest["totals"] = dict(shards=len(manifest["shards"]), frames=sum(e["frames"] for e in manifest["shards"]),
                              bytes=sum(e["bytes"] for e in manifest["shards"]), segments=len(segments),
                              successful_segments=sum(s["success"] for s in segments))
    text = json.dumps(manifest, indent=1)
    atomic_write_text(out / MANIFEST, text)


# --- a recording's folder ------------------------------------------------------------------------------------------
def read_manifest(directory) -> dict:
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no {MANIFEST} in {directory}: not a recording")
    return json.loads(path.read_text())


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
