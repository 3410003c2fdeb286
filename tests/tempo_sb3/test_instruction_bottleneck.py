"""The task-recognition bottleneck on the instruction (tempo_sb3/vla/instruction.py) and SFT's options for it:
``task_bottleneck``, ``task_loss`` and ``init_from`` (a run started from a saved policy's weights)."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import envs  # noqa: F401  (registers the env ids)
from tempo_sb3.policies import VLAPolicy
from tempo_sb3.sft import DemoDataset, SFTConfig, recognition_loss, train_sft
from tempo_sb3.vla.backbone import StateBackbone
from tempo_sb3.vla.instruction import InstructionBottleneck

SMALL = dict(latent_dim=32, backbone_kwargs=dict(token_dim=32, hidden=64), expert_kwargs=dict(width=32, layers=1))


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _clusters(rng, n_tasks=3, n=6, dim=384, spread=0.3):
    """Unit-norm 'paraphrases' scattered around one random direction per task."""
    centres = _unit(rng.standard_normal((n_tasks, dim)))
    return centres, _unit(centres[:, None] + spread * rng.standard_normal((n_tasks, n, dim)) / np.sqrt(dim) * 3)


def test_the_bottleneck_starts_as_the_nearest_mean_classifier_and_reads_out_its_prototype():
    rng = np.random.default_rng(0)
    centres, paraphrases = _clusters(rng)
    bottleneck = InstructionBottleneck(384, ["a", "b", "c"])
    bottleneck.set_prototypes({name: rows for name, rows in zip("abc", paraphrases)})
    reworded = th.as_tensor(_unit(centres + 0.2 * rng.standard_normal(centres.shape) / np.sqrt(384) * 3), dtype=th.float32)
    with th.no_grad():
        assert bottleneck.logits(reworded).argmax(1).tolist() == [0, 1, 2]
        out = bottleneck(reworded)
    means = th.as_tensor(paraphrases.mean(1), dtype=th.float32)
    nearest = th.cdist(out, means).argmin(1)
    assert nearest.tolist() == [0, 1, 2]  # the mixture sits nearest its own task's prototype


def test_a_recognised_rewording_conditions_the_backbone_as_the_training_wording_does():
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)
    env.reset(seed=0)
    obs = {k: th.as_tensor(v)[None] for k, v in env.step(env.action_space.sample())[0].items()}
    env.close()
    rng = np.random.default_rng(1)
    centres, paraphrases = _clusters(rng)
    th.manual_seed(0)
    plain = StateBackbone(env.observation_space, film=True)
    with_bottleneck = StateBackbone(env.observation_space, film=True, instruction_classes=["a", "b", "c"])
    with_bottleneck.load_state_dict(plain.state_dict(), strict=False)
    for backbone in (plain, with_bottleneck):  # FiLM away from its identity start, so the instruction matters
        th.nn.init.normal_(backbone.film_layer.weight, std=0.5)
    with_bottleneck.film_layer.load_state_dict(plain.film_layer.state_dict())
    with th.no_grad():
        with_bottleneck.instruction_bottleneck.set_prototypes({n: r for n, r in zip("abc", paraphrases)})
        with_bottleneck.instruction_bottleneck.classifier.weight.mul_(10)  # a confident classifier
    training, reworded = (th.as_tensor(x[None], dtype=th.float32) for x in (paraphrases[0, 0], centres[0]))
    with th.no_grad():
        outputs = {name: [b({**obs, "lang": lang}) for lang in (training, reworded)]
                   for name, b in (("plain", plain), ("bottleneck", with_bottleneck))}
    plain_gap = (outputs["plain"][0] - outputs["plain"][1]).abs().max()
    bottleneck_gap = (outputs["bottleneck"][0] - outputs["bottleneck"][1]).abs().max()
    assert bottleneck_gap < 0.01 * plain_gap


def test_the_task_loss_reaches_only_the_bottlenecks_classifier(recording):
    data = DemoDataset([recording], "state", chunk=10)
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)
    policy = VLAPolicy(env.observation_space, env.action_space, None, backbone_kwargs=dict(
        token_dim=32, hidden=64, film=True, instruction_classes=sorted(data.task_names)), latent_dim=32)
    env.close()
    obs, _ = data.batch(np.arange(8), np.random.default_rng(0))
    classes = th.as_tensor(policy.backbone.instruction_bottleneck.class_index(data.task_names))[data.tasks[:8]]
    recognition_loss(policy, th.as_tensor(obs["lang"]), classes).backward()
    reached = {name for name, p in policy.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert reached == {"backbone.instruction_bottleneck.classifier.weight",
                       "backbone.instruction_bottleneck.classifier.bias"}


def _config(recording, out, **overrides) -> SFTConfig:
    base = dict(demos=[str(recording)], out=str(out), backbone="state", steps=40, batch_size=32, save_every=20,
                log_every=10, warmup_steps=10, threads=1, policy_kwargs=SMALL)
    return SFTConfig(**{**base, **overrides})


def test_sft_with_the_bottleneck_trains_its_classifier_and_saves_its_classes(recording, tmp_path):
    summary = train_sft(_config(recording, tmp_path / "run", steps=100, lr=1e-3, task_bottleneck=True,
                                task_loss=1.0), progress=False)
    policy = VLAPolicy.load(summary["policy"])
    names = DemoDataset([recording], "state", chunk=10).task_names
    assert list(policy.backbone.instruction_bottleneck.classes) == sorted(names)
    with open(tmp_path / "run" / "tb" / "progress.csv") as f:
        task_losses = [float(row["sft/task_loss"]) for row in csv.DictReader(f)]
    assert len(task_losses) == 10 and task_losses[-1] < task_losses[0]


def test_a_run_from_a_saved_policy_starts_at_its_weights_and_adds_the_bottleneck(recording, tmp_path):
    first = train_sft(_config(recording, tmp_path / "first", steps=20), progress=False)
    # lr so small that the one step leaves every weight where it started
    summary = train_sft(_config(recording, tmp_path / "second", steps=1, warmup_steps=1, lr=1e-12,
                                task_bottleneck=True, init_from=first["policy"]), progress=False)
    before, after = VLAPolicy.load(first["policy"]).state_dict(), VLAPolicy.load(summary["policy"]).state_dict()
    added = {k for k in after if k not in before}
    assert added == {f"backbone.instruction_bottleneck.{k}" for k in ("prototypes", "classifier.weight",
                                                                        "classifier.bias")}
    for key in before:
        th.testing.assert_close(after[key], before[key], rtol=0, atol=1e-9, msg=key)
    data = DemoDataset([recording], "state", chunk=10)
    order = np.argsort(data.task_names)
    th.testing.assert_close(after["backbone.instruction_bottleneck.prototypes"],
                            th.as_tensor(data.paraphrases.mean(1)[order]), rtol=0, atol=1e-6)


def test_bad_bottleneck_and_init_settings_are_refused(recording, tmp_path):
    with pytest.raises(ValueError, match="task_loss=0.5 .* needs task_bottleneck=True"):
        train_sft(_config(recording, tmp_path / "a", task_loss=0.5), progress=False)
    with pytest.raises(ValueError, match="task_bottleneck needs the state backbone"):
        train_sft(_config(recording, tmp_path / "a", backbone="rgb", task_bottleneck=True), progress=False)
    with pytest.raises(ValueError, match="task_loss must be a number >= 0, got -1"):
        train_sft(_config(recording, tmp_path / "a", task_bottleneck=True, task_loss=-1), progress=False)
    with pytest.raises(ValueError, match="init_from .*nowhere.pt: no such policy file"):
        train_sft(_config(recording, tmp_path / "a", init_from=str(tmp_path / "nowhere.pt")), progress=False)
    other = train_sft(_config(recording, tmp_path / "wide", steps=1, policy_kwargs={
        **SMALL, "backbone_kwargs": dict(token_dim=32, hidden=32)}), progress=False)
    with pytest.raises(ValueError, match="was built for other spaces or sizes"):
        train_sft(_config(recording, tmp_path / "b", init_from=other["policy"]), progress=False)
    assert not (tmp_path / "b" / "policy.pt").exists() and not (tmp_path / "b" / "sft_config.json").exists()
    with pytest.raises(ValueError, match="non-empty list of task names"):
        InstructionBottleneck(384, [])
    with pytest.raises(ValueError, match="names a task twice"):
        InstructionBottleneck(384, ["a", "a"])
    with pytest.raises(ValueError, match=r"tasks \['z'\] are not among"):
        InstructionBottleneck(384, ["a"]).class_index(["z"])
