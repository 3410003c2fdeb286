"""TEMPO and FlowerRL on a small env of this test's own, with a backbone of its own: the library knows no benchmark.

``PointReach`` is a 2-D point that a (2, 2) chunk of velocity commands moves toward a goal; an episode ends with
reward 1 when the point is within reach of the goal. It declares its tasks (``tasks``) as the library's interface
asks (docs/design.md, "5. The library and an env"), and nothing of CALVIN's is imported here.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from tempo_sb3 import TEMPO, FlowerRL, VLAPolicy
from tempo_sb3.policies import load_model


class UndeclaredPointReach(gym.Env):
    """The env without the optional ``tasks`` declaration."""

    def __init__(self):
        self.observation_space = spaces.Dict({"point": spaces.Box(-1, 1, (4,), np.float32)})
        self.action_space = spaces.Box(-1, 1, (2, 2), np.float32)
        self.pos = self.goal = np.zeros(2)
        self.steps = 0

    def _obs(self):
        return {"point": np.r_[self.pos, self.goal].astype(np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.goal = self.np_random.uniform(-0.5, 0.5, 2), self.np_random.uniform(-0.5, 0.5, 2)
        self.steps = 0
        return self._obs(), {"task": "reach"}

    def step(self, chunk):
        for velocity in np.asarray(chunk):
            self.pos = np.clip(self.pos + 0.1 * velocity, -1, 1)
        self.steps += 1
        reached = bool(np.linalg.norm(self.pos - self.goal) < 0.15)
        return self._obs(), float(reached), reached, self.steps >= 20, {"task": "reach"}


class PointReach(UndeclaredPointReach):
    tasks = ("reach", "stay")


class PointBackbone(nn.Module):
    """h: two tokens from an MLP on the observation (what a user's own VL backbone would give)."""

    n_tokens, token_dim = 2, 8

    def __init__(self, observation_space):
        super().__init__()
        self.net = nn.Linear(observation_space["point"].shape[0], self.n_tokens * self.token_dim)

    def forward(self, obs):
        return self.net(obs["point"].float()).view(-1, self.n_tokens, self.token_dim)


# a saved policy names its backbone's class; loading runs no code from the file, so a class of one's own is trusted
# explicitly, as torch asks (tempo_sb3/model_files.py)
th.serialization.add_safe_globals([PointBackbone])


class UntrustedBackbone(PointBackbone):
    pass


POLICY = dict(backbone=PointBackbone, latent_dim=4, expert_kwargs=dict(width=16))
FAST = dict(learning_starts=16, batch_size=8, buffer_size=500, actor_warmup_steps=0, seed=0, policy_kwargs=POLICY)


@pytest.fixture()
def pretrained(tmp_path):
    env = PointReach()
    th.manual_seed(0)
    VLAPolicy(env.observation_space, env.action_space, None, **POLICY).save(str(tmp_path / "point.pt"))
    return str(tmp_path / "point.pt")


@pytest.mark.parametrize("algo", [TEMPO, FlowerRL])
def test_post_training_runs_on_an_env_that_is_not_calvin(algo, pretrained, tmp_path):
    model = algo("VLAPolicy", PointReach(), pretrained=pretrained, task_set=["reach"],
                 **{k: v for k, v in FAST.items() if k != "policy_kwargs"})
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(48)
    updates = 48 - FAST["learning_starts"]
    assert all(int(loop.critic_updates) == updates for loop in model.loops.values())
    backbone = [k for k in before if k.startswith("backbone.")]
    assert all(th.equal(before[k], model.policy.state_dict()[k]) for k in backbone)  # frozen
    assert any(not th.equal(before[k], model.policy.state_dict()[k]) for k in before if k not in backbone)
    model.save(tmp_path / "model.zip")
    loaded, env = load_model(tmp_path / "model.zip"), PointReach()
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                  model.policy.predict(obs, deterministic=True)[0])


def test_tempo_keeps_its_update_ratio_on_its_own_env(pretrained):
    model = TEMPO("VLAPolicy", PointReach(), pretrained=pretrained, update_ratio="5:1",
                  **{k: v for k, v in FAST.items() if k != "policy_kwargs"})
    model.learn(16 + 40)
    assert int(model.action.actor_updates) == 40 // 2 and int(model.semantic.actor_updates) == 40 // 10


def test_task_set_is_checked_against_the_tasks_the_env_declares(pretrained):
    with pytest.raises(ValueError, match=r"\['fly'\] not among the env's 2 tasks"):
        TEMPO("VLAPolicy", PointReach(), pretrained=pretrained, task_set=["reach", "fly"])
    with pytest.raises(ValueError, match="the env declares no tasks"):
        FlowerRL("VLAPolicy", UndeclaredPointReach(), pretrained=pretrained, task_set="reach")
    FlowerRL("VLAPolicy", UndeclaredPointReach(), pretrained=pretrained)  # without a task_set it needs none


def test_a_policy_with_a_class_nobody_trusted_is_refused_by_name(tmp_path):
    env = PointReach()
    VLAPolicy(env.observation_space, env.action_space, None, **{**POLICY, "backbone": UntrustedBackbone}).save(
        tmp_path / "untrusted.pt")
    with pytest.raises(ValueError, match=r"UntrustedBackbone.*add_safe_globals\(\[UntrustedBackbone\]\)"):
        load_model(tmp_path / "untrusted.pt")
