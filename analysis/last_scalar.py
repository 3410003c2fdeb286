#!/usr/bin/env python
"""The last logged value of a TensorBoard scalar, one row per run, as a table.

The README's latent-drift columns are the value of `train/semantic/latent_drift` at the end of each post-training
run (runs logged before 2026-12-24 have their loops' tags without the `train/` prefix: pass `--tag
semantic/latent_drift` for them):

    python analysis/last_scalar.py runs/post_training/default_s*/tb_* --tag train/semantic/latent_drift

Each path is searched recursively for event files; every directory holding one is a run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def run_directories(paths: list[Path]) -> list[Path]:
    """Every directory under `paths` that holds a TensorBoard event file, sorted."""
    found = set()
    for path in paths:
        if not path.exists():
            raise ValueError(f"no such path: {str(path)!r}")
        events = [path] if path.is_file() else path.rglob("events.out.tfevents.*")
        found.update(event.parent for event in events)
    if not found:
        raise ValueError(f"no TensorBoard event files under {[str(p) for p in paths]}")
    return sorted(found)


def last_value(run_dir: Path, tag: str) -> tuple[int, float] | None:
    """(step, value) of the last point of `tag` in `run_dir`, or None where the run never logged it."""
    accumulator = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    accumulator.Reload()
    if tag not in accumulator.Tags()["scalars"]:
        return None
    point = accumulator.Scalars(tag)[-1]
    return point.step, point.value


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", type=Path, help="TensorBoard log folders (searched recursively)")
    parser.add_argument("--tag", default="train/semantic/latent_drift", help="the scalar's tag")
    args = parser.parse_args(argv)
    try:
        runs = run_directories(args.paths)
    except ValueError as error:
        parser.error(str(error))

    table = Table(title=f"last value of {args.tag}")
    for column in ("run", "step", "value"):
        table.add_column(column, justify="left" if column == "run" else "right", overflow="fold")
    for run_dir in runs:
        point = last_value(run_dir, args.tag)
        step, value = ("–", "not logged") if point is None else (str(point[0]), f"{point[1]:.4g}")
        table.add_row(str(run_dir), step, value)
    Console().print(table)


if __name__ == "__main__":
    main()
