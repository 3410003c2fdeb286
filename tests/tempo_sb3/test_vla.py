"""VLAPolicy and its three parts (tempo_sb3/policies.py, tempo_sb3/vla/)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from torch import nn

import envs  # noqa: F401
from tempo_sb3.policies import VLAPolicy
from tempo_sb3.vla.backbone import StateBackbone
from tempo_sb3.vla.flow_expert import FlowActionExpert

th.set_num_threads(1)


@pytest.fixture(scope="module", params=["state", "rgb"])
def env_and_policy(request):
    env = gym.make("CalvinReplica-D-v0", obs_mode=request.param, action_chunk=10, static_resolution=32,
                   gripper_resolution=32)
    th.manual_seed(0)
    policy = VLAPolicy(env.observation_space, env.action_space, None, backbone=request.param)
    obs, _ = env.reset(seed=0)
    yield env, policy, obs
    env.close()


def _batch(obs: dict) -> dict:
    return {k: th.as_tensor(np.asarray(v))[None] for k, v in obs.items()}


def test_predict_gives_a_chunk_in_the_action_space(env_and_policy):
    env, policy, obs = env_and_policy
    chunk, _ = policy.predict(obs, deterministic=True)
    assert chunk.shape == env.action_space.shape == (10, 7)
    assert env.action_space.contains(chunk.astype(np.float32))


def test_save_load_gives_identical_chunks(env_and_policy, tmp_path):
    _, policy, obs = env_and_policy
    policy.save(str(tmp_path / "policy.pt"))
    loaded = VLAPolicy.load(str(tmp_path / "policy.pt"))
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0],
                                  loaded.predict(obs, deterministic=True)[0])
    for key, value in policy.state_dict().items():  # the fixed flow noise and the normalisers included
        th.testing.assert_close(loaded.state_dict()[key], value, rtol=0, atol=0)


def test_the_three_parts_compose_to_the_whole(env_and_policy):
    _, policy, obs = env_and_policy
    with th.no_grad():
        h = policy.backbone(_batch(obs))
        z = policy.projection(h)
        a = policy.expert.act(z, deterministic=True)
    assert h.shape == (1, policy.backbone.n_tokens, policy.backbone.token_dim)
    assert z.shape == (1, policy.backbone.n_tokens, policy.latent_dim)
    np.testing.assert_allclose(a[0].numpy(), policy.predict(obs, deterministic=True)[0], atol=1e-6)


def test_deterministic_mode_is_deterministic_and_stochastic_mode_is_not(env_and_policy):
    _, policy, obs = env_and_policy
    first, second = (policy.predict(obs, deterministic=True)[0] for _ in range(2))
    np.testing.assert_array_equal(first, second)
    th.manual_seed(1)
    noisy = policy.predict(obs, deterministic=False)[0]
    assert not np.allclose(noisy, first)


def test_deterministic_expert_is_differentiable_through_the_euler_steps():
    expert = FlowActionExpert(latent_dim=16, chunk=10, action_dim=7, width=32, n_steps=4)
    z = th.randn(3, 4, 16, requires_grad=True)
    expert.act(z, deterministic=True).mul(0.1).sum().backward()  # x0.1: stay inside the clamp
    assert z.grad is not None and z.grad.abs().sum() > 0
    grads = {name: p.grad for name, p in expert.named_parameters()}
    assert all(g is not None for g in grads.values()), [n for n, g in grads.items() if g is None]
    assert grads["action_in.weight"].abs().sum() > 0 and grads["layers.0.multihead_attn.in_proj_weight"].abs().sum() > 0


def test_flow_loss_reaches_all_three_parts(env_and_policy):
    env, policy, obs = env_and_policy
    policy.zero_grad()
    policy.flow_loss(_batch(obs), th.zeros(1, 10, 7)).backward()
    for part in (policy.backbone, policy.projection, policy.expert):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters()), type(part).__name__


def test_a_users_own_modules_plug_in():
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)

    class TinyProjection(nn.Module):
        def __init__(self, token_dim, latent_dim):
            super().__init__()
            self.linear = nn.Linear(token_dim, latent_dim)

        def forward(self, h):
            return self.linear(h)

    backbone = StateBackbone(env.observation_space, token_dim=32, state_tokens=2)
    policy = VLAPolicy(env.observation_space, env.action_space, None, backbone=backbone, projection=TinyProjection,
                       latent_dim=24, expert_kwargs=dict(width=32))
    assert policy.backbone is backbone and isinstance(policy.projection, TinyProjection)
    obs, _ = env.reset(seed=0)
    assert policy.predict(obs)[0].shape == (10, 7)


def test_bad_parts_and_spaces_give_one_clear_error():
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)
    with pytest.raises(ValueError, match="unknown backbone 'vit'"):
        VLAPolicy(env.observation_space, env.action_space, None, backbone="vit")
    with pytest.raises(ValueError, match="2-D Box action space"):
        VLAPolicy(env.observation_space, gym.spaces.Box(-1, 1, (7,)), None)
    with pytest.raises(ValueError, match=r"needs observation keys .*missing \['rgb_static', 'rgb_gripper'\]"):
        VLAPolicy(env.observation_space, env.action_space, None, backbone="rgb")

    class WrongWidth(nn.Module):
        def __init__(self, token_dim, latent_dim):
            super().__init__()
            self.linear = nn.Linear(token_dim, latent_dim + 1)

        def forward(self, h):
            return self.linear(h)

    with pytest.raises(ValueError, match=r"projection output must be \(B, N, latent_dim=64\)"):
        VLAPolicy(env.observation_space, env.action_space, None, projection=WrongWidth)
    with pytest.raises(ValueError, match="must be an nn.Module class or instance"):
        VLAPolicy(env.observation_space, env.action_space, None, expert=42)
