"""experiments/critic_alignment.py: the cosine of the critic's chunk gradient with the way to the demonstrated chunk."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from torch import nn

import envs  # noqa: F401
from conftest import load_experiment
from tempo_sb3 import TEMPO, FlowerRL, VLAPolicy

th.set_num_threads(1)
SMALL_POLICY = dict(latent_dim=8, backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1),
                    expert_kwargs=dict(width=8, layers=1))


def load_script():
    return load_experiment("critic_alignment")


class DistanceCritic(nn.Module):
    """Q_1 = sign * -||a - a*||^2 on the last ``a*.numel()`` inputs of the critic's (state, action) concatenation."""

    def __init__(self, best: th.Tensor, sign: float = 1.0):
        super().__init__()
        self.best, self.sign = best.flatten(), sign

    def forward(self, x: th.Tensor) -> th.Tensor:
        action = x[:, -self.best.numel():]
        return -self.sign * ((action - self.best) ** 2).sum(dim=1, keepdim=True)


@pytest.fixture(scope="module")
def env():
    return gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)


@pytest.fixture(scope="module")
def pretrained(env, tmp_path_factory):
    th.manual_seed(0)
    path = tmp_path_factory.mktemp("alignment") / "policy.pt"
    VLAPolicy(env.observation_space, env.action_space, None, **SMALL_POLICY).save(str(path))
    return str(path)


def frames(env, n=8):
    env.observation_space.seed(0)
    samples = [env.observation_space.sample() for _ in range(n)]
    return {k: np.stack([s[k] for s in samples]) for k in samples[0]}


@pytest.mark.parametrize("algo, loop", [(TEMPO, "action"), (FlowerRL, "joint")])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_cosine_is_one_toward_the_critics_optimum_and_minus_one_away(env, pretrained, algo, loop, sign):
    script = load_script()
    model = algo("VLAPolicy", env, pretrained=pretrained, learning_starts=10, buffer_size=100, seed=0)
    demo = np.full((8, 10, 7), 0.5, np.float32)  # the critic's optimum (sign +1) or its worst point (sign -1)
    model.loops[loop].critic.q1 = DistanceCritic(th.as_tensor(demo[0]), sign)
    row = script.alignment(model, frames(env), demo)
    assert row["cos"] == pytest.approx(sign, abs=1e-5)
    assert row["cos_positive"] == (1.0 if sign > 0 else 0.0)
    assert row["demo_preferred"] == (1.0 if sign > 0 else 0.0)
    assert (row["q_demo"] > row["q_policy"]) == (sign > 0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_semantic_cosine_points_at_the_latent_that_inverts_the_expert(env, pretrained, sign):
    from tempo_sb3.demo_replay import invert_expert

    script = load_script()
    model = TEMPO("VLAPolicy", env, pretrained=pretrained, learning_starts=10, buffer_size=100, seed=0)
    one = {k: np.repeat(v[:1], 8, axis=0) for k, v in frames(env).items()}  # one frame, so one z_demo for all rows
    demo = np.full((8, 10, 7), 0.5, np.float32)
    with th.no_grad():
        z = model.policy.projection(model.policy.backbone(model.policy.obs_to_tensor(one)[0]))
    z_demo = invert_expert(model.loops["action"].reference, z[:1], th.as_tensor(demo[:1]), steps=10)
    model.loops["semantic"].critic.q1 = DistanceCritic(z_demo[0], sign)
    row = script.alignment(model, one, demo, inversion_steps=10)["semantic"]
    assert row["cos"] == pytest.approx(sign, abs=1e-4)
    assert row["demo_preferred"] == (1.0 if sign > 0 else 0.0)
    assert "semantic" not in script.alignment(model, one, demo, inversion_steps=0)


def test_the_command_scores_saved_models_and_refuses_a_policy_file(env, pretrained, recording, tmp_path, capsys):
    script = load_script()
    for algo in (TEMPO, FlowerRL):
        algo("VLAPolicy", env, pretrained=pretrained, learning_starts=10, buffer_size=100, seed=0).save(
            tmp_path / f"{algo.__name__}.zip")
    models = [str(tmp_path / "TEMPO.zip"), str(tmp_path / "FlowerRL.zip")]
    assert script.main(["--model", *models, "--demos", str(recording), "--frames", "4"]) == 0
    out = capsys.readouterr().out
    assert "TEMPO" in out and "FlowerRL" in out and "cos" in out and "Q^s(h, z)" in out
    assert script.main(["--model", pretrained, "--demos", str(recording), "--frames", "4"]) == 2
    assert "not a saved TEMPO / FlowerRL model" in " ".join(capsys.readouterr().err.split())  # rich wraps lines
    with pytest.raises(SystemExit):
        script.main(["--model", *models, "--demos", str(recording), "--frames", "0"])
    with pytest.raises(SystemExit):
        script.main(["--model", *models, "--demos", str(recording), "--inversion-steps", "-1"])
    assert "--inversion-steps must be a non-negative int, got -1" in capsys.readouterr().err
