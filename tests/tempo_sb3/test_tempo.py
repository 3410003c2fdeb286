"""TEMPO and FlowerRL (tempo_sb3/tempo.py, flower_rl.py, td3_loop.py, buffers.py)."""

from __future__ import annotations

import dataclasses
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

import envs  # noqa: F401
from tempo_sb3 import TEMPO, FlowerRL, VLAPolicy
from tempo_sb3.buffers import sample_batch
from tempo_sb3.tempo import parse_ratio, update_frequencies

th.set_num_threads(1)
SMALL_POLICY = dict(latent_dim=16, backbone_kwargs=dict(token_dim=16, hidden=32, state_tokens=2),
                    expert_kwargs=dict(width=16, layers=1))
FAST = dict(learning_starts=20, batch_size=16, buffer_size=2000, actor_warmup_steps=0, seed=0)


def make_env(obs_mode="state"):
    return gym.make("CalvinReplica-D-v0", obs_mode=obs_mode, action_chunk=10, static_resolution=32,
                    gripper_resolution=32)


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    env = make_env()
    th.manual_seed(0)
    policy = VLAPolicy(env.observation_space, env.action_space, None, **SMALL_POLICY)
    path = tmp_path_factory.mktemp("pretrained") / "policy.pt"
    policy.save(str(path))
    return str(path)


def snapshot(module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def changed(before: dict, module) -> bool:
    return any(not th.equal(before[k], v) for k, v in module.state_dict().items())


def filled(model, steps=40):
    model.learn(steps)  # learning_starts 20: collects 40 transitions, trains from step 21
    return model


def test_each_actor_step_moves_only_its_module(pretrained):
    model = filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, **FAST))
    parts = {name: snapshot(getattr(model.policy, name)) for name in ("backbone", "projection", "expert")}
    batch = sample_batch(model.buffers["semantic"], model.semantic.stores, 16, model.z_shape, model.a_shape)
    model.semantic.actor_step(batch)
    assert changed(parts["projection"], model.policy.projection)
    assert not changed(parts["expert"], model.policy.expert) and not changed(parts["backbone"], model.policy.backbone)
    parts = {name: snapshot(getattr(model.policy, name)) for name in ("backbone", "projection", "expert")}
    batch = sample_batch(model.buffers["action"], model.action.stores, 16, model.z_shape, model.a_shape)
    model.action.actor_step(batch)
    assert changed(parts["expert"], model.policy.expert)
    assert not changed(parts["projection"], model.policy.projection)
    assert not changed(parts["backbone"], model.policy.backbone)


def test_bc_weight_is_alpha_over_mean_abs_q_floored(pretrained):
    """lambda = bc_alpha / max(mean|Q|, bc_q_floor): a huge floor leaves the BC term alone in the actor loss."""
    model = filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, **FAST))
    batch = sample_batch(model.buffers["action"], model.action.stores, 16, model.z_shape, model.a_shape)
    loop = model.action
    _, output, reference = loop.actor_input(batch)
    q = loop.critic.q1_forward(loop.actor_input(batch)[0], output).detach()
    bc = th.nn.functional.mse_loss(output, reference).item()
    for floor in (1e-6, 1.0, 1e9):
        loop.config.recipe = dataclasses.replace(loop.recipe, bc_q_floor=floor)
        loss, stats = loop.actor_loss(batch)
        lam = loop.recipe.bc_alpha / max(q.abs().mean().item(), floor)
        assert loss.item() == pytest.approx(-lam * q.mean().item() + bc, rel=1e-4, abs=1e-9)
    assert loss.item() == pytest.approx(stats["bc_loss"], abs=1e-9)


@pytest.mark.parametrize("algo", [TEMPO, FlowerRL])
def test_recipe_sets_every_loop_and_a_given_value_wins(pretrained, algo):
    """recipe='default' floors mean|Q| at 1.0 in the BC weight; paper_plain has no BC anchor; bc_q_floor overrides."""
    loops = lambda model: [getattr(model, name).recipe for name in model.loop_names]  # noqa: E731
    default = algo("VLAPolicy", make_env(), pretrained=pretrained, **FAST)
    assert [(c.bc_alpha, c.bc_q_floor, c.target_clip) for c in loops(default)] == \
        [(0.02, 1.0, (0.0, 1.0))] * len(default.loop_names)
    plain = algo("VLAPolicy", make_env(), pretrained=pretrained, recipe="paper_plain", **FAST)
    assert all(c.bc_alpha is None and c.target_clip is None and c.actor_grad_clip is None for c in loops(plain))
    given = algo("VLAPolicy", make_env(), pretrained=pretrained, bc_q_floor=1e-6, bc_alpha="none", **FAST)
    assert all(c.bc_q_floor == 1e-6 and c.bc_alpha is None and c.target_clip == (0.0, 1.0) for c in loops(given))
    eps = algo("VLAPolicy", make_env(), pretrained=pretrained, actor_adam_eps=1e-3, **FAST)
    assert [getattr(eps, name).actor_optimizer.defaults["eps"] for name in eps.loop_names] == [1e-3] * len(loops(eps))
    assert all(getattr(eps, name).critic_optimizer.defaults["eps"] == 1e-8 for name in eps.loop_names)


def test_learning_never_changes_the_backbone(pretrained):
    saved = VLAPolicy.load(pretrained)
    model = filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, **FAST))
    for key, value in saved.backbone.state_dict().items():
        assert th.equal(model.policy.backbone.state_dict()[key], value), key
    assert not model.policy.backbone.training
    assert changed(saved.projection.state_dict(), model.policy.projection)
    assert changed(saved.expert.state_dict(), model.policy.expert)


@pytest.mark.parametrize("n_a, n_s, d_a, ratio, warmup",
                         [(1, 1, 2, "5:1", 0), (2, 1, 2, "5:1", 7), (3, 2, 3, "1:1", 4)])
def test_update_counts_follow_the_schedule(pretrained, n_a, n_s, d_a, ratio, warmup):
    model = filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, n_action_updates=n_a,
                         n_semantic_updates=n_s, action_policy_delay=d_a, update_ratio=ratio,
                         **{**FAST, "learning_starts": 1000}), steps=30)  # collects only
    model.set_logger(configure(None, []))
    rounds = 37
    model.train(gradient_steps=rounds, batch_size=8)
    d_s = model.semantic_policy_delay
    assert model.semantic.critic_updates == rounds * n_s and model.action.critic_updates == rounds * n_a
    model2 = TEMPO("VLAPolicy", make_env(), pretrained=pretrained, n_action_updates=n_a, n_semantic_updates=n_s,
                   action_policy_delay=d_a, update_ratio=ratio, **{**FAST, "actor_warmup_steps": warmup})
    filled(model2, steps=30)
    for model_, w in ((model, 0), (model2, warmup)):
        for loop, delay, n in ((model_.semantic, d_s, n_s), (model_.action, d_a, n_a)):
            updates = int(loop.critic_updates)
            expected = sum(1 for k in range(1, updates + 1) if k % delay == 0 and k > w)
            assert loop.actor_updates == expected, (loop.name, updates, delay, w)
    assert float(update_frequencies(n_a, n_s, d_a, d_s)["rho"]) == float(parse_ratio(ratio))


def test_both_buffers_hold_the_same_transitions_at_the_same_indices(pretrained):
    model = filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, **FAST))
    s, a = model.buffers["semantic"], model.buffers["action"]
    assert s.pos == a.pos == 40
    z_size = int(np.prod(model.z_shape))
    np.testing.assert_array_equal(s.observations, a.observations)  # h, and h' (optimize_memory_usage: h of t+1)
    np.testing.assert_array_equal(s.actions, a.actions[..., :z_size])  # z
    np.testing.assert_array_equal(s.rewards, a.rewards)
    np.testing.assert_array_equal(s.dones, a.dones)
    assert s.observations.shape[-2:] == model.h_shape  # features, never images


def test_task_set_keeps_only_the_listed_subtasks(pretrained):
    class RecordTasks(BaseCallback):
        def __init__(self):
            super().__init__()
            self.tasks = []

        def _on_step(self):
            self.tasks.append(self.locals["infos"][0]["task"])
            return True

    def run(task_set):
        model = TEMPO("VLAPolicy", make_env(), pretrained=pretrained, task_set=task_set,
                      **{**FAST, "learning_starts": 500})  # collect only: the same trajectory both times
        recorder = RecordTasks()
        model.learn(80, callback=recorder)
        return model, recorder.tasks

    everything, tasks = run(None)
    task = tasks[0]
    model, same_tasks = run([task])
    assert same_tasks == tasks and 0 < tasks.count(task) < len(tasks)  # 80 chunks span several instructions
    assert model.buffers["semantic"].pos == model.buffers["action"].pos == tasks.count(task)
    assert everything.buffers["semantic"].pos == len(tasks)


def test_flower_rl_moves_projection_and_expert_with_one_optimizer(pretrained):
    model = filled(FlowerRL("VLAPolicy", make_env(), pretrained=pretrained, **FAST))
    optimizer_params = {id(p) for group in model.joint.actor_optimizer.param_groups for p in group["params"]}
    policy = model.policy
    assert optimizer_params == {id(p) for p in (*policy.projection.parameters(), *policy.expert.parameters())}
    before = {name: snapshot(getattr(model.policy, name)) for name in ("backbone", "projection", "expert")}
    batch = sample_batch(model.buffers["joint"], model.joint.stores, 16, model.z_shape, model.a_shape)
    model.joint.actor_step(batch)
    assert changed(before["projection"], model.policy.projection) and changed(before["expert"], model.policy.expert)
    assert not changed(before["backbone"], model.policy.backbone)


@pytest.mark.parametrize("algo", [TEMPO, FlowerRL])
def test_save_load_predicts_the_same_and_learning_continues(algo, pretrained, tmp_path):
    model = filled(algo("VLAPolicy", make_env(), pretrained=pretrained, **FAST))
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = algo.load(tmp_path / "model.zip", env=make_env())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    obs, _ = make_env().reset(seed=3)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    for name, loop in model.loops.items():
        for key, value in loop.state_dict().items():
            assert th.equal(loaded.loops[name].state_dict()[key], value), (name, key)
        optimizer_state = loaded.loops[name].critic_optimizer.state_dict()["state"]
        assert optimizer_state.keys() == loop.critic_optimizer.state_dict()["state"].keys()
    counts = {name: int(loop.critic_updates) for name, loop in loaded.loops.items()}
    steps = loaded.num_timesteps
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.num_timesteps == steps + 10
    assert all(int(loop.critic_updates) == counts[name] + 10 for name, loop in loaded.loops.items())
    assert all(b.pos == 50 for b in loaded.buffers.values())


@pytest.mark.parametrize("n_steps", [1, 3])
def test_demonstrations_are_chunked_into_replay_and_mixed_into_every_minibatch(pretrained, recording, n_steps):
    from tempo_sb3.recordings import iter_segments

    model = filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, demonstrations=str(recording),
                         demo_fraction=0.25, n_steps=n_steps, **FAST))
    segments = list(iter_segments(recording, success=True))
    chunks = [int(np.ceil((s["end"] - s["start"]) / 10)) for s in segments]
    demo_s, demo_a = model.demo_buffers["semantic"], model.demo_buffers["action"]
    assert demo_s.size() == demo_a.size() == sum(chunks)
    # one reward, and the end of bootstrapping, at the chunk holding each segment's last action
    ends = np.cumsum(chunks) - 1
    np.testing.assert_array_equal(np.flatnonzero(demo_a.rewards[:sum(chunks), 0]), ends)
    np.testing.assert_array_equal(demo_a.dones, demo_a.rewards)
    # the action loop's demo chunk is the recorded one; z is the pretrained projection's, the same in D_S and D_A
    z_size = int(np.prod(model.z_shape))
    np.testing.assert_allclose(demo_a.actions[0, 0, z_size:].reshape(10, 7), segments[0]["rel_actions"][:10])
    np.testing.assert_array_equal(demo_a.actions[:, 0, :z_size], demo_s.actions[:, 0])
    h = th.as_tensor(demo_a.observations[:3, 0])
    with th.no_grad():
        expected_z = model.reference_projection()(h).flatten(1).numpy()
    np.testing.assert_allclose(demo_a.actions[:3, 0, :z_size], expected_z, atol=1e-6)
    # a minibatch of 16: 12 online transitions, then 4 demonstrations
    batch = model._sample("action", 16)
    demo_h = th.as_tensor(demo_a.observations[:demo_a.size(), 0]).flatten(1)
    is_demo = [bool((demo_h == row.flatten()).all(1).any()) for row in batch.h]
    assert is_demo == [False] * 12 + [True] * 4


def test_demo_inversion_stores_the_z_under_which_the_pretrained_expert_emits_the_chunk(pretrained, recording):
    model = filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, demonstrations=str(recording),
                         demo_inversion_steps=100, **FAST))
    demo_s, demo_a = model.demo_buffers["semantic"], model.demo_buffers["action"]
    n, z_size = demo_a.size(), int(np.prod(model.z_shape))
    np.testing.assert_array_equal(demo_a.actions[:n, 0, :z_size], demo_s.actions[:n, 0])  # one z in D_S and D_A
    z = th.as_tensor(demo_a.actions[:n, 0, :z_size]).reshape(n, *model.z_shape)
    chunks = th.as_tensor(demo_a.actions[:n, 0, z_size:]).reshape(n, *model.a_shape)
    expert = VLAPolicy.load(pretrained).expert
    with th.no_grad():
        z_projection = model.reference_projection()(th.as_tensor(demo_a.observations[:n, 0]))
        error = {name: (expert.act(latent) - chunks).pow(2).mean().item()
                 for name, latent in (("inverted", z), ("projection", z_projection))}
    assert error["inverted"] < 0.8 * error["projection"]
    assert not th.allclose(z, z_projection)


def test_invert_expert_treats_rows_alone_and_leaves_the_expert(pretrained):
    from tempo_sb3.demo_replay import invert_expert

    expert = VLAPolicy.load(pretrained).expert.requires_grad_(False)
    before = snapshot(expert)
    g = th.Generator().manual_seed(0)
    z, chunks = th.randn(6, 2, 16, generator=g), th.rand(6, 10, 7, generator=g) * 2 - 1
    together = invert_expert(expert, z, chunks, steps=5)
    apart = th.cat([invert_expert(expert, z[i:i + 1], chunks[i:i + 1], steps=5) for i in range(6)])
    th.testing.assert_close(together, apart, rtol=1e-4, atol=1e-5)
    th.testing.assert_close(invert_expert(expert, z, chunks, steps=0), z)
    assert not changed(before, expert) and not th.allclose(together, z)


def test_n_step_returns_sum_rewards_up_to_the_instructions_end():
    from tempo_sb3.buffers import latent_buffer

    buffer = latent_buffer(100, (1, 1), 2, n_steps=3, gamma=0.9)
    for t, (reward, done) in enumerate([(0, 0), (0, 0), (1, 1), (0, 0), (0, 0)]):  # an instruction ends at t = 2
        buffer.add(np.full((1, 1, 1), t, np.float32), np.full((1, 1, 1), t + 1, np.float32), np.zeros((1, 2)),
                   np.array([reward]), np.array([done]), [{}])
    s = buffer._get_samples(np.array([0, 1, 2, 3]))
    np.testing.assert_allclose(s.rewards.flatten(), [0.81, 0.9, 1.0, 0.0], rtol=1e-6)  # discounted sum, cut at d = 1
    np.testing.assert_allclose(s.discounts.flatten(), [0.729, 0.81, 0.9, 0.81], rtol=1e-6)  # gamma^k, k rewards summed
    np.testing.assert_array_equal(s.dones.flatten(), [1, 1, 1, 0])
    np.testing.assert_array_equal(s.next_observations.flatten(), [3, 3, 3, 5])  # h' of the last step summed


@pytest.mark.parametrize("algo", [TEMPO, FlowerRL])
def test_n_step_training_bootstraps_with_the_samples_discount(algo, pretrained, tmp_path):
    model = filled(algo("VLAPolicy", make_env(), pretrained=pretrained, n_steps=3, **FAST))
    name = model.loop_names[0]
    batch = model._sample(name, 16)
    assert batch.discount is not None
    k = th.log(batch.discount) / np.log(0.99)  # how many rewards each return sums: 1 to 3
    assert th.allclose(k, k.round(), atol=1e-4) and set(k.round().int().flatten().tolist()) <= {1, 2, 3}
    loop = model.loops[model.loop_names[-1]]
    y = loop.bellman_target(dataclasses.replace(batch, discount=th.zeros_like(batch.discount)))
    th.testing.assert_close(y, batch.reward.clamp(0, 1))  # no bootstrapping at discount 0
    assert all(int(loop.critic_updates) > 0 for loop in model.loops.values())
    model.save(tmp_path / "model.zip")
    assert algo.load(tmp_path / "model.zip").n_steps == 3


def test_same_seed_gives_identical_training(pretrained):
    runs = [filled(TEMPO("VLAPolicy", make_env(), pretrained=pretrained, **FAST)) for _ in range(2)]
    for key, value in runs[0].policy.state_dict().items():
        assert th.equal(runs[1].policy.state_dict()[key], value), key
    np.testing.assert_array_equal(runs[0].buffers["action"].actions, runs[1].buffers["action"].actions)


@pytest.mark.parametrize("kwargs, message", [
    (dict(update_ratio="0:1"), "update_ratio must be > 0"),
    (dict(update_ratio="-5:1"), "is not a ratio like '5:1'"),
    (dict(update_ratio="fast"), "is not a ratio like '5:1'"),
    (dict(update_ratio="5:0"), "the semantic side must be > 0"),
    (dict(update_ratio="3:1", n_action_updates=2, action_policy_delay=1), r"it needs d_s = 3/2"),
    (dict(update_ratio="5:1", semantic_policy_delay=3), "needs semantic_policy_delay=10, got 3"),
    (dict(task_set=["open_drawer", "fly_away"]), r"\['fly_away'\] not among the env's 34 tasks"),
    (dict(n_action_updates=0), "n_action_updates must be a positive int, got 0"),
    (dict(recipe="fancy"), r"recipe must be one of \['default', 'paper_plain'\], got 'fancy'"),
    (dict(bc_alfa=0.1), r"unknown recipe switches \['bc_alfa'\]"),
    (dict(demonstrations="nowhere"), r"demonstrations: \['nowhere'\] are not recordings"),
    (dict(demo_fraction=1.0), r"demo_fraction must be in \(0, 1\), got 1.0"),
    (dict(bc_q_floor=0), "bc_q_floor must be a number > 0, got 0"),
    (dict(actor_adam_eps=-1.0), "actor_adam_eps must be a number > 0, got -1.0"),
    (dict(n_steps=0), "n_steps must be a positive int, got 0"),
    (dict(demo_inversion_steps=-1), "demo_inversion_steps must be a non-negative int, got -1"),
    (dict(gamma=2.0), r"gamma must be a number in \[0.0, 1.0\], got 2.0"),
    (dict(latent_noise=-0.1), "latent_noise must be a number >= 0.0, got -0.1"),
    (dict(batch_size="sixty-four"), "batch_size must be a positive int, got 'sixty-four'"),
    (dict(tau=0.0), r"tau must be in \(0, 1\], got 0.0"),
    (dict(learning_starts=-1), "learning_starts must be a non-negative int, got -1"),
    (dict(gradient_steps=0), r"gradient_steps \(or -1\) must be a positive int, got 0"),
    (dict(critic_lr="3e-4"), "critic_lr must be a number > 0, got '3e-4'"),
])
def test_bad_settings_give_one_clear_error(pretrained, kwargs, message):
    with pytest.raises(ValueError, match=message):
        TEMPO("VLAPolicy", make_env(), pretrained=pretrained, **kwargs)


def test_pretrained_policy_for_other_observations_is_refused(tmp_path):
    rgb = make_env("rgb")
    policy = VLAPolicy(rgb.observation_space, rgb.action_space, None, backbone="rgb")
    policy.save(str(tmp_path / "rgb.pt"))
    with pytest.raises(ValueError, match=r"was built for observations \['lang', 'rgb_gripper', 'rgb_static'"):
        TEMPO("VLAPolicy", make_env("state"), pretrained=str(tmp_path / "rgb.pt"))
    with pytest.raises(ValueError, match="policy with a 'backbone' module"):
        from stable_baselines3.td3.policies import MultiInputPolicy

        class NoParts(TEMPO):
            policy_aliases = {"MultiInputPolicy": MultiInputPolicy}

        NoParts("MultiInputPolicy", make_env())


@pytest.mark.parametrize("algo", [TEMPO, FlowerRL])
def test_post_training_without_a_pretrained_policy_warns_and_a_loaded_model_does_not(algo, pretrained, tmp_path):
    import warnings

    with pytest.warns(UserWarning, match="without pretrained= post-trains a randomly initialised VLAPolicy"):
        algo("VLAPolicy", make_env(), policy_kwargs=SMALL_POLICY, **FAST)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model = algo("VLAPolicy", make_env(), pretrained=pretrained, **FAST)
        model.save(tmp_path / "model.zip")
        algo.load(tmp_path / "model.zip", env=make_env())


def test_loop_scalars_are_logged_under_train_and_rho_once_per_learn(pretrained, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = TEMPO("VLAPolicy", make_env(), pretrained=pretrained, **FAST)
    model.set_logger(configure(str(tmp_path), ["tensorboard"]))
    model.learn(40, log_interval=1)
    model.logger.dump(model.num_timesteps)
    accumulator = EventAccumulator(str(tmp_path), size_guidance={"scalars": 0})
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    loops = {tag for tag in tags if tag.split("/")[0] in ("semantic", "action", "joint", "rho")}
    assert loops == set(), f"loop scalars outside train/: {sorted(loops)}"
    for name in ("semantic", "action"):
        assert {f"train/{name}/critic_loss", f"train/{name}/critic_updates"} <= tags
    assert len(accumulator.Scalars("train/rho")) == 1 and accumulator.Scalars("train/rho")[0].value == 5.0
