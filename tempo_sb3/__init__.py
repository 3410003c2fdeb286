"""tempo-sb3: TEMPO two-timescale RL post-training for VLA policies, on Stable-Baselines3."""

__version__ = "0.1.0"
