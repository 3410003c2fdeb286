"""Training curves from SB3 Monitor files: success against training steps, mean ± 1 std over seeds (PNG).

    python -m analysis.plots --run TEMPO runs/rl/tempo/CalvinReplica-D-v0_1 \\
                              --run FlowerRL runs/rl/flower_rl/CalvinReplica-D-v0_1 --out curves.png

Each ``--run LABEL DIR [DIR ...]`` is one curve; several DIRs are seeds. A DIR holds SB3 ``*.monitor.csv`` files
(rl-zoo3 writes ``0.monitor.csv`` into each run folder): one row per episode with its reward ``r`` and length ``l``
in env steps (chunks). A seed's curve is the success rate (r > 0) over a sliding window of ``--window``
episodes, placed at the env step where the window's last episode ended; seeds are put on one grid of steps by
linear interpolation before their mean and standard deviation are taken.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from envs.checks import positive_int, require


def episodes(run_dir) -> tuple[np.ndarray, np.ndarray]:
    """(end step, success) per episode of a run folder's monitor files, in the order they ended."""
    run_dir = Path(run_dir)
    files = sorted(run_dir.glob("*monitor.csv")) if run_dir.is_dir() else []
    if not files:
        raise ValueError(f"{run_dir}: no *monitor.csv (an SB3 Monitor / rl-zoo3 run folder)")
    rows = []
    for path in files:  # a '#{json}' header line, then the columns r, l, t
        with path.open() as handle:
            handle.readline()
            rows += [(float(row["t"]), float(row["r"]), int(row["l"])) for row in csv.DictReader(handle)]
    rows.sort()
    return np.cumsum([row[2] for row in rows]), np.array([float(row[1] > 0) for row in rows])


def success_curve(ends: np.ndarray, success: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Success rate over a sliding window of episodes, at the step each window ends."""
    if len(success) < window:
        raise ValueError(f"a run has {len(success)} episodes, fewer than --window {window}")
    rate = np.convolve(success, np.ones(window) / window, mode="valid")
    return ends[window - 1:], rate


def seed_band(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 200):
    """Mean and std over seeds on a common grid spanning the steps every seed covers."""
    low, high = max(c[0][0] for c in curves), min(c[0][-1] for c in curves)
    grid = np.linspace(low, high, points)
    values = np.stack([np.interp(grid, steps, rate) for steps, rate in curves])
    return grid, values.mean(0), values.std(0)


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out, dpi: int = 120) -> Path:
    out = Path(out)
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    pyplot().close(fig)
    return out


def plot(runs: dict[str, list[str]], out, window: int = 20, title: str = "Training success") -> Path:
    fig, ax = pyplot().subplots(figsize=(6, 3.6))
    for label, dirs in runs.items():
        grid, mean, std = seed_band([success_curve(*episodes(d), window) for d in dirs])
        ax.plot(grid, mean, label=f"{label} ({len(dirs)} seed{'s' * (len(dirs) > 1)})")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("training steps (chunks)")
    ax.set_ylabel(f"success, last {window} episodes")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return save_figure(fig, out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", nargs="+", action="append", required=True, metavar=("LABEL", "DIR"),
                        help="a curve: its label, then one run folder per seed")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--window", type=int, default=20, help="episodes per success-rate window")
    parser.add_argument("--title", default="Training success")
    args = parser.parse_args(argv)
    runs = {}
    for entry in args.run:
        if len(entry) < 2:
            parser.error(f"--run {' '.join(entry)}: give a label and at least one run folder")
        runs[entry[0]] = entry[1:]
    require(parser, positive_int, args, "--window")
    try:
        print(f"wrote {plot(runs, args.out, args.window, args.title)}")
    except ValueError as error:
        parser.error(str(error))
    return 0


if __name__ == "__main__":
    sys.exit(main())
