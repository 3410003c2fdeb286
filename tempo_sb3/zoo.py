"""TEMPO and FlowerRL in rl-zoo3: ``register()`` adds them to rl-zoo3's algorithm table, and ``python -m
tempo_sb3.zoo SCRIPT ARGS...`` runs one of rl-zoo3's own scripts after registering. The library knows no benchmark:
rl-zoo3's ``--gym-packages envs`` registers the CALVIN replica's env ids, as for any other env package.

    python -m tempo_sb3.zoo train --algo tempo --env CalvinReplica-D-v0 --gym-packages envs \
        -conf zoo_configs/tempo.yml -n 4000
    python -m tempo_sb3.zoo enjoy --algo tempo --env CalvinReplica-D-v0 --gym-packages envs -f logs --exp-id 1 \
        -n 200 --no-render
    python -m tempo_sb3.zoo plot_train --algo tempo --env CalvinReplica-D-v0 -f logs

rl-zoo3's scripts fix their ``--algo`` choices from its table when they parse their arguments, so the table must
hold TEMPO and FlowerRL before the script starts: ``python -m rl_zoo3.train --algo tempo`` alone says "invalid
choice". ``train.py`` remains the project's own entry (resumable runs, config checks, the SFT mode); this module is
for the rl-zoo3 commands a zoo user types from habit.
"""

from __future__ import annotations

import runpy
import sys

# script name -> rl-zoo3 module run as __main__ (rl-zoo3's ``python -m rl_zoo3.cli`` names, plus its other scripts)
SCRIPTS = {"train": "rl_zoo3.train", "enjoy": "rl_zoo3.enjoy", "record_video": "rl_zoo3.record_video",
           "record_training": "rl_zoo3.record_training", "all_plots": "rl_zoo3.plots.all_plots",
           "plot_train": "rl_zoo3.plots.plot_train", "plot_from_file": "rl_zoo3.plots.plot_from_file"}


def algorithms() -> dict:
    """rl-zoo3's ``--algo`` names of this package's algorithms."""
    from tempo_sb3 import TEMPO, FlowerRL

    return {"tempo": TEMPO, "flower_rl": FlowerRL}


def register() -> None:
    """Put TEMPO and FlowerRL into ``rl_zoo3.ALGOS`` (the one table its train, enjoy and record scripts read).
    Calling it again changes nothing."""
    import rl_zoo3

    rl_zoo3.ALGOS.update(algorithms())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        print(f"\nscripts: {', '.join(SCRIPTS)}")
        return 0 if argv else 2
    script, rest = argv[0], argv[1:]
    if script not in SCRIPTS:
        print(f"tempo_sb3.zoo: unknown script {script!r}; expected one of {', '.join(SCRIPTS)}", file=sys.stderr)
        return 2
    register()
    sys.argv = [f"{SCRIPTS[script]}", *rest]
    runpy.run_module(SCRIPTS[script], run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
