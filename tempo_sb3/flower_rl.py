"""FlowerRL: the paper's single-loop baseline. One TD3 over the composite actor pi^a(pi^s(.)), one critic Q(h, a),
one buffer D = (h, a, r, h', d); the same collector, noise and recipe switches as TEMPO, so the comparison is fair.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from envs.checks import positive_int
from tempo_sb3.td3_loop import JointLoop, ProjectedExpert
from tempo_sb3.tempo import LatentCollector


class FlowerRL(LatentCollector):
    """Projection and expert trained together by one actor optimizer, every ``policy_delay`` critic updates."""

    loop_names: ClassVar[tuple[str, ...]] = ("joint",)

    def __init__(self, policy, env, policy_delay: int = 2, n_critic_updates: int = 1, **kwargs):
        positive_int("policy_delay", policy_delay)
        positive_int("n_critic_updates", n_critic_updates)
        self.policy_delay, self.n_critic_updates = policy_delay, n_critic_updates
        super().__init__(policy, env, **kwargs)

    def _buffer_names(self):
        return ("joint",)

    def _build_loops(self) -> None:
        import dataclasses

        config = dataclasses.replace(self._loop_config(), policy_delay=self.policy_delay)
        actor = ProjectedExpert(self.policy.projection, self.policy.expert)
        self.joint = JointLoop(actor, int(np.prod(self.h_shape)), int(np.prod(self.a_shape)), config).to(self.device)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        self.policy.backbone.eval()
        stats: dict[str, list] = {}
        for _ in range(gradient_steps):
            for _ in range(self.n_critic_updates):
                batch = self._sample("joint", batch_size)
                for key, value in self.joint.update(batch).items():
                    stats.setdefault(f"joint/{key}", []).append(value)
            self._n_updates += 1
        self._record(stats)
        self.logger.record("joint/critic_updates", int(self.joint.critic_updates))
        self.logger.record("joint/actor_updates", int(self.joint.actor_updates))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def learn(self, total_timesteps: int, callback=None, log_interval: int = 4, tb_log_name: str = "FlowerRL",
              reset_num_timesteps: bool = True, progress_bar: bool = False):
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
