"""Where generated files (URDFs, sentence embeddings) are kept between runs."""

import os
from pathlib import Path


def cache_dir(sub: str) -> Path:
    """``$TEMPO_SB3_CACHE/sub`` (default ``~/.cache/tempo_sb3/sub``), created on demand."""
    root = Path(os.environ.get("TEMPO_SB3_CACHE", Path.home() / ".cache" / "tempo_sb3"))
    path = root / sub
    path.mkdir(parents=True, exist_ok=True)
    return path
