"""The policy's options for a base in the paper's regime: a layout-aware egocentric state, FiLM language
conditioning, per-dimension action standardisation, padded steps masked from the loss, an MSE chunk head, and the
env options a policy carries to its evaluation."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import envs  # noqa: F401  (registers the env ids)
from envs.evaluation import env_settings
from tempo_sb3.policies import VLAPolicy, load_model
from tempo_sb3.vla.backbone import StateBackbone
from tempo_sb3.vla.flow_expert import masked_mean

ROOT = Path(__file__).resolve().parents[2]
SMALL = dict(latent_dim=8, backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8))


@pytest.fixture(scope="module")
def layout_env():
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, layout_obs=True)
    yield env
    env.close()


def _batch(env, n=4, seed=0):
    env.reset(seed=seed)
    rows = [env.step(env.action_space.sample())[0] for _ in range(n)]
    return {k: th.as_tensor(np.stack([r[k] for r in rows])) for k in rows[0]}


def test_egocentric_state_is_the_same_wherever_the_whole_scene_stands(layout_env):
    """Blocks and parts are read relative to the TCP: moving the TCP, the blocks and the parts together by one
    offset changes only the TCP's own (absolute) entries of the features."""
    backbone = StateBackbone(layout_env.observation_space, egocentric=True)
    obs = _batch(layout_env)
    shift = th.tensor([0.07, -0.03, 0.02])
    moved = {k: v.clone() for k, v in obs.items()}
    moved["robot_obs"][:, :3] += shift
    for start in (6, 12, 18):
        moved["scene_obs"][:, start:start + 3] += shift
    moved["layout_obs"] = (moved["layout_obs"].view(-1, 6, 3) + shift).view(-1, 18)
    before, after = backbone.raw_features(obs), backbone.raw_features(moved)
    changed = (before - after).abs().max(0).values > 1e-5
    assert changed[:3].all() and not changed[3:].any()
    absolute = StateBackbone(layout_env.observation_space, egocentric=False)
    assert ((absolute.raw_features(obs) - absolute.raw_features(moved)).abs().max(0).values > 1e-5).sum() > 3


def test_film_lets_the_instruction_reach_the_state_pathway(layout_env):
    """Without FiLM the state MLP never sees the instruction; with it (once trained away from its identity start)
    the same state under another instruction gives another hidden layer."""
    obs = _batch(layout_env)
    other = {**obs, "lang": th.roll(obs["lang"], 1, dims=-1)}
    th.manual_seed(0)
    plain = StateBackbone(layout_env.observation_space, film=False)
    assert th.equal(plain.state_hidden(obs), plain.state_hidden(other))
    film = StateBackbone(layout_env.observation_space, film=True)
    assert th.equal(film.state_hidden(obs), film.state_hidden(other))  # identity at the start
    th.nn.init.normal_(film.film_layer.weight, std=0.1)
    assert not th.allclose(film.state_hidden(obs), film.state_hidden(other))


@pytest.mark.parametrize("expert", ["flow", "mse"])
def test_action_standardisation_round_trips_through_save_and_load(tmp_path, layout_env, expert):
    th.manual_seed(0)
    policy = VLAPolicy(layout_env.observation_space, layout_env.action_space, None, expert=expert,
                       **{**SMALL, "expert_kwargs": dict(width=8, standardize=True)},
                       env_options={"action_reference": "clamped"})
    policy.expert.set_action_normalization(np.linspace(-0.2, 0.3, 7), np.linspace(0.05, 0.9, 7))
    obs = {k: v.numpy() for k, v in _batch(layout_env).items()}
    before = policy.predict(obs, deterministic=True)[0]
    policy.save(str(tmp_path / "p.pt"))
    loaded = load_model(tmp_path / "p.pt")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], before)
    np.testing.assert_allclose(loaded.expert.action_std.numpy(), np.linspace(0.05, 0.9, 7), rtol=1e-6)
    assert loaded.env_options == {"action_reference": "clamped"}
    assert env_settings(loaded)["action_reference"] == "clamped" and env_settings(loaded)["layout_obs"] is True


def test_standardised_actions_come_out_in_env_units(layout_env):
    th.manual_seed(0)
    policy = VLAPolicy(layout_env.observation_space, layout_env.action_space, None,
                       **{**SMALL, "expert_kwargs": dict(width=8, standardize=True)})
    z = th.zeros(2, 2, 8)
    with th.no_grad():
        x = policy.expert.act(z)
    policy.expert.set_action_normalization(np.full(7, 0.5), np.full(7, 1e-3))  # every chunk squeezed onto 0.5
    with th.no_grad():
        squeezed = policy.expert.act(z)
    np.testing.assert_allclose(squeezed.numpy(), 0.5, atol=5e-3)
    assert not th.allclose(x, squeezed)


def test_masked_mean_counts_only_the_kept_steps():
    error = th.arange(2 * 3 * 2, dtype=th.float32).view(2, 3, 2)
    mask = th.tensor([[True, True, False], [True, False, False]])
    assert masked_mean(error, mask).item() == pytest.approx(error[mask].mean().item())
    assert masked_mean(error, None).item() == pytest.approx(error.mean().item())


def test_masked_steps_do_not_reach_the_regression_loss(layout_env):
    """The MSE head reads no target as input, so a masked step's target gets no gradient at all. (In the flow a
    target also enters the noisy input x_tau that every step attends to; there the mask removes its error term.)"""
    th.manual_seed(0)
    policy = VLAPolicy(layout_env.observation_space, layout_env.action_space, None, expert="mse", **SMALL)
    actions = th.zeros(3, 10, 7, requires_grad=True)
    mask = th.ones(3, 10, dtype=th.bool)
    mask[:, 6:] = False
    policy.flow_loss(_batch(layout_env, n=3), actions, mask).backward()
    assert actions.grad[:, 6:].abs().max() == 0 and actions.grad[:, :6].abs().max() > 0


def test_the_mse_head_fits_a_chunk_and_acts_deterministically(layout_env):
    th.manual_seed(0)
    policy = VLAPolicy(layout_env.observation_space, layout_env.action_space, None, expert="mse", **SMALL)
    obs = _batch(layout_env, n=8)
    target = th.linspace(-0.5, 0.5, 70).view(1, 10, 7).expand(8, -1, -1)
    optimizer = th.optim.Adam(policy.parameters(), lr=3e-3)
    first = policy.flow_loss(obs, target).item()
    for _ in range(150):
        loss = policy.flow_loss(obs, target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.1 * first
    with th.no_grad():
        assert th.equal(policy(obs, deterministic=False), policy(obs, deterministic=True))


def test_unknown_expert_name_is_a_clear_error(layout_env):
    with pytest.raises(ValueError, match="unknown expert 'diffusion'"):
        VLAPolicy(layout_env.observation_space, layout_env.action_space, None, expert="diffusion", **SMALL)


def test_a_policy_saved_before_the_film_option_loads_with_its_weights():
    """The committed real-robot bases were saved with the state MLP as ``state_mlp.0`` / ``state_mlp.2``."""
    path = ROOT / "checkpoints" / "sft_state_blockslide" / "policy.pt"
    saved = th.load(path, weights_only=False)["state_dict"]
    policy = load_model(path)
    assert th.equal(policy.backbone.state_in.weight, saved["backbone.state_mlp.0.weight"])
    assert th.equal(policy.backbone.state_out.bias, saved["backbone.state_mlp.2.bias"])


def test_post_training_refuses_an_env_under_another_action_reference(tmp_path, layout_env):
    from tempo_sb3.tempo import TEMPO

    policy = VLAPolicy(layout_env.observation_space, layout_env.action_space, None, **SMALL,
                       env_options={"action_reference": "clamped"})
    policy.save(str(tmp_path / "clamped.pt"))
    with pytest.raises(ValueError, match="action_reference='clamped'"):
        TEMPO("VLAPolicy", layout_env, pretrained=str(tmp_path / "clamped.pt"), buffer_size=100, learning_starts=10)
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, layout_obs=True,
                   action_reference="clamped")
    try:
        model = TEMPO("VLAPolicy", env, pretrained=str(tmp_path / "clamped.pt"), buffer_size=100, learning_starts=10)
        assert model.get_env().get_attr("action_reference") == ["clamped"]
    finally:
        env.close()


def test_a_deeper_state_mlp_saves_loads_and_leaves_the_default_as_it_was(tmp_path, layout_env):
    th.manual_seed(0)
    kwargs = {**SMALL, "backbone_kwargs": {**SMALL["backbone_kwargs"], "state_layers": 3, "film": True}}
    deep = VLAPolicy(layout_env.observation_space, layout_env.action_space, None, **kwargs)
    assert len(deep.backbone.state_deep) == 2
    obs = {k: v.numpy() for k, v in _batch(layout_env).items()}
    before = deep.predict(obs, deterministic=True)[0]
    deep.save(str(tmp_path / "deep.pt"))
    np.testing.assert_array_equal(load_model(tmp_path / "deep.pt").predict(obs, deterministic=True)[0], before)
    # the second and third layers shape the state tokens: their gradients are not zero
    deep.flow_loss({k: th.as_tensor(v) for k, v in obs.items()}, th.zeros(len(obs["robot_obs"]), 10, 7)).backward()
    assert all(layer.weight.grad.abs().sum() > 0 for layer in deep.backbone.state_deep)
    plain = VLAPolicy(layout_env.observation_space, layout_env.action_space, None, **SMALL)
    assert not any("state_deep" in key for key in plain.state_dict())  # policies saved before the option still load
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="state_layers"):
            StateBackbone(layout_env.observation_space, state_layers=bad)
