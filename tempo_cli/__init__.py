"""The command-line tools of the CALVIN replica and the learner together: ``tempo-train`` (SFT, TEMPO, FlowerRL),
``tempo-evaluate``, ``tempo-record`` and ``tempo-demo``, with the zoo configs and the committed SFT checkpoints they
default to (``zoo_configs/``, ``checkpoints/``, shipped as package data). The only package that imports both the
benchmark (``envs``) and the library (``tempo_sb3``); from a clone, ``python train.py`` etc. run the same tools."""

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
ZOO_CONFIGS = PACKAGE_DIR / "zoo_configs"
CHECKPOINTS = PACKAGE_DIR / "checkpoints"
