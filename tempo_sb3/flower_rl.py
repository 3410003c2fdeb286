"""FlowerRL: the paper's single-loop baseline. One TD3 over the composite actor pi^a(pi^s(.)), one critic Q(h, a),
one buffer D = (h, a, r, h', d); the same collector, noise and recipe as TEMPO (tempo_sb3/collector.py), so the
comparison is fair.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from tempo_sb3.checks import positive_int
from tempo_sb3.collector import LatentCollector
from tempo_sb3.td3_loop import JointLoop, ProjectedExpert, TD3Loop


class FlowerRL(LatentCollector):
    """Projection and expert trained together by one actor optimizer, every ``policy_delay`` critic updates."""

    loop_names: ClassVar[tuple[str, ...]] = ("joint",)

    def __init__(self, policy, env, policy_delay: int = 2, n_critic_updates: int = 1, **kwargs):
        positive_int("policy_delay", policy_delay)
        positive_int("n_critic_updates", n_critic_updates)
        self.policy_delay, self.n_critic_updates = policy_delay, n_critic_updates
        super().__init__(policy, env, **kwargs)

    def _build_loops(self) -> dict[str, TD3Loop]:
        actor = ProjectedExpert(self.policy.projection, self.policy.expert)
        joint = JointLoop(actor, int(np.prod(self.h_shape)), int(np.prod(self.a_shape)),
                          self._loop_config(self.policy_delay))
        return {"joint": joint}

    def schedule(self) -> tuple[tuple[str, int], ...]:
        """Each round: ``n_critic_updates`` updates of the one loop."""
        return (("joint", self.n_critic_updates),)

    def learn(self, total_timesteps: int, callback=None, log_interval: int = 4, tb_log_name: str = "FlowerRL",
              reset_num_timesteps: bool = True, progress_bar: bool = False):
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
