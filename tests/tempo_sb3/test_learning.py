"""A learning test: on a small task TEMPO measurably raises success over its pretrained start.

The task is one decision per episode (a contextual bandit) over the replica's observation and chunk spaces: the
goal's sign sits in ``robot_obs[0]`` and the first action's x-motion must have that sign. The "pretrained" policy
is trained to hold still whatever the goal (projection and expert only, the backbone stays as built, as TEMPO
assumes of a pretrained VLA), so it starts at the share of goals its fixed output happens to match.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from tempo_sb3 import TEMPO, VLAPolicy

th.set_num_threads(1)
SMALL_POLICY = dict(latent_dim=16, backbone_kwargs=dict(token_dim=16, hidden=32, state_tokens=2),
                    expert_kwargs=dict(width=16, layers=1))


class SignTask(gym.Env):
    """Reward 1 (and the episode ends) when the chunk's first x-motion has the sign of the goal, else 0."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "robot_obs": spaces.Box(-np.inf, np.inf, (15,), np.float32),
            "scene_obs": spaces.Box(-np.inf, np.inf, (24,), np.float32),
            "lang": spaces.Box(-1.0, 1.0, (384,), np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (10, 7), np.float32)
        self.goal = 1.0

    def _obs(self) -> dict:
        robot = np.zeros(15, np.float32)
        robot[0] = self.goal
        return {"robot_obs": robot, "scene_obs": np.zeros(24, np.float32), "lang": np.zeros(384, np.float32)}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.goal = float(self.np_random.choice([-1.0, 1.0]))
        return self._obs(), {}

    def step(self, action):
        success = np.sign(action[0, 0]) == self.goal
        return self._obs(), float(success), True, False, {}


def success_rate(policy, episodes: int = 100) -> float:
    env, wins = SignTask(), 0.0
    for i in range(episodes):
        obs, _ = env.reset(seed=1000 + i)
        wins += env.step(policy.predict(obs, deterministic=True)[0])[1]
    return wins / episodes


def hold_still_policy(env, path) -> str:
    th.manual_seed(1)
    policy = VLAPolicy(env.observation_space, env.action_space, None, **SMALL_POLICY)
    optimizer = th.optim.Adam([*policy.projection.parameters(), *policy.expert.parameters()], lr=1e-3)
    obs = {k: th.zeros(64, *space.shape) for k, space in env.observation_space.spaces.items()}
    obs["robot_obs"][:, 0] = th.tensor([-1.0, 1.0]).repeat(32)
    for _ in range(300):
        loss = policy.flow_loss(obs, th.zeros(64, 10, 7))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    policy.save(str(path))
    return str(path)


def test_tempo_raises_success_over_its_pretrained_start(tmp_path):
    env = SignTask()
    model = TEMPO("VLAPolicy", env, pretrained=hold_still_policy(env, tmp_path / "start.pt"), update_ratio="5:1",
                  recipe="paper_plain", learning_starts=64, batch_size=32, buffer_size=5000, actor_warmup_steps=100,
                  action_noise_std=0.3, seed=1)
    start = success_rate(model.policy)
    backbone = {k: v.clone() for k, v in model.policy.backbone.state_dict().items()}
    model.learn(1500)
    assert start <= 0.6  # the start ignores the goal
    assert success_rate(model.policy) >= 0.9
    assert all(th.equal(v, model.policy.backbone.state_dict()[k]) for k, v in backbone.items())
