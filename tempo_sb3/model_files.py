"""Saving and loading the library's files: atomic, checksummed, and never running code from the file.

- ``atomic_write_bytes`` / ``atomic_write_json``: a temporary file in the same folder, fsynced, renamed over the name
  (the benchmark has its own, envs/files.py: neither package imports the other, tests/test_boundaries.py).
- ``save_torch(obj, path)`` writes atomically and puts ``PATH.sha256`` beside the file, in
  ``sha256sum``'s format (``sha256sum -c policy.pt.sha256`` checks it by hand).
- ``load_torch(path)`` checks that sum where there is one (a file saved before the sums were written has none) and
  reads with ``torch.load(weights_only=True)``: tensors, containers and numbers, plus exactly the classes a saved
  ``VLAPolicy`` names (``safe_globals()``: its observation and action spaces, its parts' classes, its optimizer's
  class). A file that needs anything else, a damaged file and a checksum mismatch each give one ``ValueError``
  naming the file. A policy built with a class of your own (your backbone, say) loads once you trust that class
  the way torch asks: ``torch.serialization.add_safe_globals([MyBackbone])``.
- ``save_checked`` / ``read_checked``: the same atomic write and checksum for other files (TEMPO's model zips).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces


def atomic_write(path, write) -> Path:
    """Call ``write(f)`` on a temporary binary file beside ``path``, fsync it, rename it to ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path, data: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path, obj) -> Path:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2) + "\n").encode())


def _numpy_globals() -> list:
    """What numpy arrays, dtypes and the spaces' random generators pickle as (numpy 1 and 2 name them apart)."""
    from numpy.random import _pickle, bit_generator

    core = getattr(np, "_core", None) or np.core
    found = [core.multiarray._reconstruct, np.ndarray, np.dtype, np.random.PCG64, np.random.Generator,
             bit_generator.SeedSequence]
    found += [v for v in vars(np.dtypes).values() if isinstance(v, type) and v is not np.dtypes.ObjectDType]
    for module, name in ((_pickle, "__generator_ctor"), (_pickle, "__bit_generator_ctor"),
                         (bit_generator, "__pyx_unpickle_SeedSequence")):
        if hasattr(module, name):
            found.append(getattr(module, name))
    return [g for g in found if callable(g)]


def safe_globals() -> list:
    """The classes and constructors a saved VLAPolicy's file may name; nothing else is loaded."""
    from tempo_sb3.policies import EXPERTS
    from tempo_sb3.vla.backbone import BACKBONES
    from tempo_sb3.vla.projection import SemanticProjection

    space_classes = [spaces.Box, spaces.Dict, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary]
    optimizers = [th.optim.AdamW, th.optim.Adam, th.optim.SGD, th.optim.RMSprop]
    return [*_numpy_globals(), *space_classes, *optimizers, SemanticProjection, *BACKBONES.values(),
            *EXPERTS.values()]


def checksum_path(path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".sha256")


def sha256_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def save_checked(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, with its sha256 beside it."""
    path = Path(path)
    atomic_write_bytes(path, data)
    atomic_write_bytes(checksum_path(path), f"{sha256_of(data)}  {path.name}\n".encode())
    return path


def read_checked(path) -> bytes:
    """The bytes of ``path``, checked against its sha256 where one was written beside it."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist")
    data = path.read_bytes()
    sums = checksum_path(path)
    if sums.is_file():
        expected = (sums.read_text().split() or [""])[0]
        if sha256_of(data) != expected:
            raise ValueError(f"{path} does not match its checksum in {sums.name} (the file changed or is damaged)")
    return data


def save_torch(obj, path) -> Path:
    """``torch.save(obj)`` to ``path`` atomically, with its sha256 beside it."""
    buffer = io.BytesIO()
    th.save(obj, buffer)
    return save_checked(path, buffer.getvalue())


def load_torch(path, map_location="cpu"):
    """The object ``save_torch`` wrote (or a plain ``torch.save`` file of tensors and spaces), safely."""
    data = read_checked(path)
    try:
        with th.serialization.safe_globals(safe_globals()):
            return th.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except Exception as error:  # torch's UnpicklingError for a foreign global, or a damaged archive
        foreign = re.search(r"GLOBAL (\S+) was not an allowed global", str(error))
        if foreign:
            name = foreign.group(1)
            raise ValueError(f"{path} cannot be loaded safely: it names {name}, which a saved VLAPolicy does not "
                             f"hold by default; if it is your own class and you trust the file, call "
                             f"torch.serialization.add_safe_globals([{name.rsplit('.', 1)[-1]}]) before "
                             f"loading") from error
        first_line = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ValueError(f"{path} cannot be loaded safely ({type(error).__name__}: {first_line})") from error
