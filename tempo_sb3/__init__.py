"""tempo-sb3: TEMPO two-timescale RL post-training for VLA policies, on Stable-Baselines3."""

__version__ = "0.1.0"

from tempo_sb3.flower_rl import FlowerRL  # noqa: E402
from tempo_sb3.policies import VLAPolicy  # noqa: E402
from tempo_sb3.tempo import TEMPO  # noqa: E402
from tempo_sb3.zoo import register  # noqa: E402

__all__ = ["TEMPO", "FlowerRL", "VLAPolicy", "register"]
