"""The rollout collector TEMPO and FlowerRL share, and the one ``train`` that runs the loops an algorithm declares.

The collector is SB3's ``OffPolicyAlgorithm.collect_rollouts``: it acts h -> z (+ noise) -> a (+ noise) with the
frozen backbone's h = VL(o, l) (eq. 2) and stores each transition (h, z, a, r, h', d) in every loop's buffer, in the
layout that loop's view declares (``TD3Loop.stores``). An algorithm says only which loops it has
(``_build_loops``) and how many updates of each one training round runs (``schedule``); ``train`` runs that
schedule ``gradient_steps`` times. Beyond the paper: demonstrations mixed into every minibatch (``demo_fraction``),
a ``task_set`` that keeps only the transitions of some of the env's tasks, n-step returns, and the drift of the
projection's latents from the pretrained ones (docs/design.md, "3b. Extensions beyond the paper").
"""

from __future__ import annotations

import copy
import dataclasses
import io
import os
import warnings
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from tempo_sb3.buffers import add_transition, latent_buffer, layout_size, sample_batch
from tempo_sb3.checks import non_negative_int, number_in, positive_int, positive_number
from tempo_sb3.demo_replay import demo_buffers
from tempo_sb3.model_files import atomic_write, save_checked
from tempo_sb3.policies import VLAPolicy, load_model
from tempo_sb3.recipe import Recipe, resolve_recipe
from tempo_sb3.recordings import is_recording
from tempo_sb3.td3_loop import Batch, LoopConfig, TD3Loop


class LatentCollector(OffPolicyAlgorithm):
    """The shared collector; a subclass builds its loops (``_build_loops`` -> {name: TD3Loop}) and says how many
    updates of each a training round runs (``schedule`` -> ((name, count), ...)).

    :param pretrained: a saved VLAPolicy (policy.pt) or TEMPO / FlowerRL model (.zip) to post-train
    :param latent_noise / action_noise_std: exploration noise on z and on the chunk
    :param recipe: "default" or "paper_plain" (tempo_sb3/recipe.py); any recipe switch given as a keyword
        (``actor_warmup_steps``, ``bc_alpha``, ...) overrides the recipe's value ("none" turns it off)
    :param task_set: keep only the transitions of these tasks (names among the env's ``tasks``)
    :param demonstrations: recording folders whose successful segments are mixed into every minibatch
        (``demo_fraction`` of it)
    """

    policy_aliases: ClassVar[dict] = {"VLAPolicy": VLAPolicy}
    loop_names: ClassVar[tuple[str, ...]] = ()

    def __init__(self, policy, env, pretrained: str | None = None, buffer_size: int = 100_000,
                 learning_starts: int = 500, batch_size: int = 256, tau: float = 0.005, gamma: float = 0.99,
                 train_freq=1, gradient_steps: int = 1, latent_noise: float = 0.05, action_noise_std: float = 0.1,
                 target_noise: float = 0.2, target_noise_clip: float = 0.5, latent_target_noise: float = 0.05,
                 latent_target_noise_clip: float = 0.1, critic_lr: float = 3e-4, recipe: str = "default",
                 n_steps: int = 1, task_set=None, demonstrations=None, demo_fraction: float = 0.25,
                 drift_probe_size: int = 256,
                 policy_kwargs: dict | None = None, tensorboard_log: str | None = None, verbose: int = 0,
                 seed: int | None = None, device="cpu", _init_setup_model: bool = True, **recipe_switches):
        _check_sb3_arguments(buffer_size=buffer_size, learning_starts=learning_starts, batch_size=batch_size,
                             tau=tau, gamma=gamma, gradient_steps=gradient_steps, critic_lr=critic_lr,
                             drift_probe_size=drift_probe_size)
        for name, value in dict(latent_noise=latent_noise, action_noise_std=action_noise_std, target_noise=target_noise,
                                target_noise_clip=target_noise_clip, latent_target_noise=latent_target_noise,
                                latent_target_noise_clip=latent_target_noise_clip).items():
            number_in(name, value, 0.0)  # noise scales and clips: 0 turns one off, below 0 means nothing
        self.recipe = recipe
        self.recipe_values = dataclasses.asdict(resolve_recipe(recipe, recipe_switches))  # JSON-able when saved
        self.latent_noise, self.action_noise_std = latent_noise, action_noise_std
        self.target_noise, self.target_noise_clip = target_noise, target_noise_clip
        self.latent_target_noise, self.latent_target_noise_clip = latent_target_noise, latent_target_noise_clip
        self.critic_lr, self.drift_probe_size = critic_lr, drift_probe_size
        self.demonstrations = _check_demonstrations(demonstrations)
        if not 0 < demo_fraction < 1:
            raise ValueError(f"demo_fraction must be in (0, 1), got {demo_fraction!r}")
        self.demo_fraction = demo_fraction
        policy_kwargs = dict(policy_kwargs or {})
        self._pretrained_state = None
        if pretrained is not None:
            policy_kwargs, self._pretrained_state = _pretrained_parts(pretrained, policy_kwargs, env)
        elif _init_setup_model:  # (``load`` builds the model without it, then reads the saved weights)
            warnings.warn(f"{type(self).__name__} without pretrained= post-trains a randomly initialised VLAPolicy; "
                          f"pass the SFT policy to start from (the committed base: "
                          f"pretrained='checkpoints/sft_markov_abc_bottleneck/policy.pt')", UserWarning, stacklevel=3)
        super().__init__(policy, env, learning_rate=critic_lr, buffer_size=buffer_size,
                         learning_starts=learning_starts, batch_size=batch_size, tau=tau, gamma=gamma,
                         train_freq=train_freq, gradient_steps=gradient_steps, n_steps=positive_int("n_steps", n_steps),
                         policy_kwargs=policy_kwargs,
                         tensorboard_log=tensorboard_log, verbose=verbose, device=device, seed=seed,
                         sde_support=False, supported_action_spaces=(spaces.Box,), support_multi_env=False)
        self.task_set = _check_task_set(task_set, self.env)
        self.buffers: dict = {}
        self._last_h = None
        self.drift_probe = None
        if _init_setup_model:
            self._setup_model()

    # --- construction --------------------------------------------------------------------------------------------
    @property
    def recipe_settings(self) -> Recipe:
        return Recipe(**self.recipe_values)

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)  # python, numpy, torch, the action space and the env
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule,
                                        **self.policy_kwargs).to(self.device)
        for part in ("backbone", "projection", "expert"):
            if not isinstance(getattr(self.policy, part, None), th.nn.Module):
                raise ValueError(f"{type(self).__name__} needs a policy with a {part!r} module (VLAPolicy's parts)")
        if self._pretrained_state is not None:
            self.policy.load_state_dict(self._pretrained_state)
            self._pretrained_state = None
        self.policy.backbone.requires_grad_(False).eval()  # frozen VL backbone, eval mode, out of every optimizer
        self.h_shape = (self.policy.backbone.n_tokens, self.policy.backbone.token_dim)
        with th.no_grad():
            z = self.policy.projection(th.zeros(1, *self.h_shape))
        self.z_shape = tuple(z.shape[1:])
        self.a_shape = tuple(self.action_space.shape)
        for name, loop in self._build_loops().items():
            setattr(self, name, loop.to(self.device))
        self.buffers = {name: latent_buffer(self.buffer_size, self.h_shape, self._layout_size(name), self.device,
                                            n_steps=self.n_steps, gamma=self.gamma)
                        for name in self.loop_names}
        self.demo_buffers = {}  # built from the recordings when learning starts (also after a load), never saved
        self.replay_buffer = self.buffers[self.loop_names[0]]  # what SB3's base class reads (e.g. its size)
        self._convert_train_freq()

    def _loop_config(self, policy_delay: int) -> LoopConfig:
        return LoopConfig(gamma=self.gamma, tau=self.tau, policy_delay=policy_delay, critic_lr=self.critic_lr,
                          target_noise=self.target_noise, target_noise_clip=self.target_noise_clip,
                          recipe=self.recipe_settings)

    def _build_loops(self) -> dict[str, TD3Loop]:
        raise NotImplementedError

    def schedule(self) -> tuple[tuple[str, int], ...]:
        """((loop name, updates per training round), ...), in the order they run."""
        raise NotImplementedError

    @property
    def loops(self) -> dict[str, TD3Loop]:
        return {name: getattr(self, name) for name in self.loop_names}

    @property
    def layouts(self) -> dict[str, tuple[str, ...]]:
        """What each loop's buffer stores, as its view declares it."""
        return {name: loop.stores for name, loop in self.loops.items()}

    def _layout_size(self, name: str) -> int:
        return layout_size(self.loops[name].stores, self.z_shape, self.a_shape)

    # --- the collector ----------------------------------------------------------------------------------------------
    def _features(self, obs) -> th.Tensor:
        """h = VL(o, l), frozen (eq. 2)."""
        tensor, _ = self.policy.obs_to_tensor(obs)
        with th.no_grad():
            return self.policy.backbone(tensor)

    def _sample_action(self, learning_starts, action_noise=None, n_envs: int = 1):
        """z = pi^s(h) + N(0, sigma_z); a = clip(pi^a(z) + N(0, sigma_a)). Also during learning_starts: a
        pretrained policy explores better than uniform random chunks."""
        h = self._last_h if self._last_h is not None else self._features(self._last_obs)
        with th.no_grad():
            z = self.policy.projection(h)
            z = z + self.latent_noise * th.randn_like(z)
            a = self.policy.expert.act(z, deterministic=True)
            a = (a + self.action_noise_std * th.randn_like(a)).clamp(-1, 1)
        self._last_h, self._last_z = h, z
        scaled = a.cpu().numpy()
        return self.policy.unscale_action(scaled), scaled

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        next_obs = new_obs
        if dones[0] and infos[0].get("terminal_observation") is not None:  # copy only when it differs
            next_obs = copy.deepcopy(new_obs)
            for key, value in infos[0]["terminal_observation"].items():
                next_obs[key][0] = value
        next_h = self._features(next_obs)
        if self.task_set is None or infos[0].get("task") in self.task_set:
            add_transition(self.buffers, self.layouts, self._last_h.cpu().numpy(), self._last_z.cpu().numpy(),
                           buffer_action, reward, next_h.cpu().numpy(), dones, infos)
            if self.drift_probe is None or len(self.drift_probe) < self.drift_probe_size:
                probe = self._last_h.cpu()
                self.drift_probe = probe if self.drift_probe is None else th.cat([self.drift_probe, probe])
        self._last_h = next_h if not dones[0] else self._features(new_obs)
        self._last_obs = new_obs
        self._last_original_obs = new_obs

    def _setup_learn(self, *args, **kwargs):
        result = super()._setup_learn(*args, **kwargs)
        self._last_h = None  # the env may have been reset
        if self.demonstrations and not self.demo_buffers:
            sizes = {name: self._layout_size(name) for name in self.loop_names}
            self.demo_buffers = demo_buffers(self.policy, self.demo_latents, self.demonstrations, self.layouts,
                                             sizes, self._instruction_embedder(), self.n_steps, self.gamma)
        return result

    def _instruction_embedder(self):
        """The env's ``embed_instruction`` (what its ``lang`` observation holds), for recorded instructions."""
        if "lang" not in self.observation_space.spaces:
            return None
        try:
            return self.env.get_attr("embed_instruction")[0]
        except AttributeError:
            raise ValueError("demonstrations with a 'lang' observation need an env that offers "
                             "embed_instruction(text) (docs/design.md, 5. The library and an env)") from None

    def demo_latents(self, h: th.Tensor, chunks: th.Tensor) -> th.Tensor:
        """z of demonstration chunks (a demonstration has none of its own): the pretrained projection's."""
        return self.reference_projection()(h)

    def reference_projection(self) -> th.nn.Module:
        """The frozen copy of the pretrained projection pi^s (saved with the loops)."""
        if "semantic" in self.loops:
            return self.loops["semantic"].reference
        return self.loops["joint"].reference.projection

    def _sample(self, name: str, batch_size: int) -> Batch:
        """A minibatch of loop ``name``: with demonstrations, ``demo_fraction`` of it comes from them."""
        stores = self.loops[name].stores
        if not self.demo_buffers:
            return sample_batch(self.buffers[name], stores, batch_size, self.z_shape, self.a_shape)
        n_demo = max(1, round(self.demo_fraction * batch_size))
        parts = [sample_batch(self.buffers[name], stores, batch_size - n_demo, self.z_shape, self.a_shape),
                 sample_batch(self.demo_buffers[name], stores, n_demo, self.z_shape, self.a_shape)]
        return Batch(*(None if getattr(parts[0], f.name) is None else th.cat([getattr(p, f.name) for p in parts])
                       for f in dataclasses.fields(Batch)))

    # --- training -------------------------------------------------------------------------------------------------
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """``gradient_steps`` training rounds; each runs the algorithm's ``schedule``: so many updates of each loop,
        in order (one update: a critic step, and every ``policy_delay`` of them an actor step; td3_loop.py)."""
        self.policy.set_training_mode(True)
        self.policy.backbone.eval()
        stats: dict[str, list] = {}
        for _ in range(gradient_steps):
            for name, count in self.schedule():
                for _ in range(count):
                    batch = self._sample(name, batch_size)
                    for key, value in self.loops[name].update(batch).items():
                        stats.setdefault(f"train/{name}/{key}", []).append(value)
            self._n_updates += 1
        self._record(stats)

    def _record(self, stats: dict[str, list]) -> None:
        for key, values in stats.items():
            if values:
                self.logger.record(key, float(np.mean(values)))
        drift = self.latent_drift()
        if drift is not None:
            self.logger.record("train/semantic/latent_drift", drift)
        for name, loop in self.loops.items():
            self.logger.record(f"train/{name}/critic_updates", int(loop.critic_updates))
            self.logger.record(f"train/{name}/actor_updates", int(loop.actor_updates))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def latent_drift(self) -> float | None:
        """Mean per-token || pi^s(h) - pi^s_pretrained(h) || on a fixed probe set of replayed h (beyond the paper)."""
        if self.drift_probe is None:
            return None
        with th.no_grad():
            probe = self.drift_probe.to(self.device)
            now, before = self.policy.projection(probe), self.reference_projection()(probe)
        return float((now - before).norm(dim=-1).mean())

    # --- saving: the loops with the model, all buffers in one file (rl-zoo3 and CheckpointCallback pass one path) ---
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "buffers", "demo_buffers", *self.loop_names, "_last_h", "_last_z",
                "_pretrained_state"]

    def _get_torch_save_params(self):
        names = ["policy"]
        for name in self.loop_names:
            names += [name, f"{name}.critic_optimizer", f"{name}.actor_optimizer"]
        return names, []

    def save(self, path, exclude=None, include=None) -> None:
        """SB3's save, written atomically with its sha256 beside it: a kill while saving leaves the last zip whole."""
        if not isinstance(path, (str, os.PathLike)):
            return super().save(path, exclude, include)
        buffer = io.BytesIO()
        super().save(buffer, exclude, include)
        save_checked(_with_default_suffix(path, ".zip"), buffer.getvalue())

    def save_replay_buffer(self, path) -> None:
        """Both buffers and the drift probe, written atomically (the pickle can be hundreds of MB)."""
        from stable_baselines3.common.save_util import save_to_pkl

        data = {"buffers": self.buffers, "drift_probe": self.drift_probe}
        atomic_write(_with_default_suffix(path, ".pkl"), lambda f: save_to_pkl(f, data, self.verbose))

    def load_replay_buffer(self, path, truncate_last_traj: bool = True) -> None:
        from stable_baselines3.common.save_util import load_from_pkl

        data = load_from_pkl(path, self.verbose)
        if not isinstance(data, dict) or set(data.get("buffers", {})) != set(self.buffers):
            raise ValueError(f"{path} does not hold the buffers {sorted(self.buffers)} of a {type(self).__name__}")
        self.buffers, self.drift_probe = data["buffers"], data["drift_probe"]
        for buffer in self.buffers.values():
            buffer.device = self.device
        self.replay_buffer = self.buffers[self.loop_names[0]]


def _with_default_suffix(path, suffix: str) -> Path:
    """SB3's rule for a save path without an extension: add the file type's own."""
    path = Path(path)
    return path if path.suffix else path.with_suffix(suffix)


def _check_sb3_arguments(buffer_size, learning_starts, batch_size, tau, gamma, gradient_steps, critic_lr,
                         drift_probe_size) -> None:
    """SB3's constructor takes these unchecked (``gamma=2.0`` or ``batch_size="64"`` would fail deep in a run, or
    never); each gets a ValueError naming it."""
    positive_int("buffer_size", buffer_size)
    positive_int("batch_size", batch_size)
    positive_int("drift_probe_size", drift_probe_size)
    non_negative_int("learning_starts", learning_starts)
    number_in("gamma", gamma, 0.0, 1.0)
    if number_in("tau", tau, 0.0, 1.0) == 0:  # 0 would freeze the target networks
        raise ValueError(f"tau must be in (0, 1], got {tau!r}")
    positive_number("critic_lr", critic_lr)
    if gradient_steps != -1:  # SB3's -1: as many gradient steps as env steps collected
        positive_int("gradient_steps (or -1)", gradient_steps)


def _check_task_set(task_set, env) -> frozenset | None:
    """``task_set`` as a set of the env's task names (``env.tasks``, what its steps' ``info["task"]`` name)."""
    if task_set is None:
        return None
    if env is None:
        raise ValueError(f"task_set {task_set!r} needs an env to check its tasks against")
    tasks = [task_set] if isinstance(task_set, str) else list(task_set)
    try:
        declared = tuple(env.get_attr("tasks")[0])
    except AttributeError:
        raise ValueError(f"task_set {task_set!r}: the env declares no tasks (an env attribute `tasks`, the names "
                         f"its steps' info['task'] use)") from None
    unknown = [t for t in tasks if t not in declared]
    if unknown or not tasks:
        raise ValueError(f"task_set: {unknown or task_set!r} not among the env's {len(declared)} tasks")
    return frozenset(tasks)


def _check_demonstrations(demonstrations) -> list[str] | None:
    if demonstrations is None:
        return None
    folders = [demonstrations] if isinstance(demonstrations, (str, Path)) else list(demonstrations)
    missing = [str(f) for f in folders if not is_recording(f)]
    if missing or not folders:
        raise ValueError(f"demonstrations: {missing or demonstrations!r} are not recordings (envs.demos output)")
    return [str(f) for f in folders]


def _pretrained_parts(path, policy_kwargs: dict, env) -> tuple[dict, dict]:
    """The constructor arguments and weights of a saved VLAPolicy (train.py --algo sft), for this model's policy."""
    saved = load_model(path)
    theirs, ours = sorted(saved.observation_space.spaces), sorted(env.observation_space.spaces)
    if theirs != ours or saved.action_space.shape != env.action_space.shape:
        raise ValueError(f"the pretrained policy {path} was built for observations {theirs} and "
                         f"{saved.action_space.shape} chunks; the env gives {ours} and {env.action_space.shape}")
    _check_action_reference(path, saved, env)
    kwargs = {k: v for k, v in saved._get_constructor_parameters().items()
              if k not in ("observation_space", "action_space", "normalize_images")}
    clash = {k for k in policy_kwargs if k in kwargs and policy_kwargs[k] != kwargs[k]}
    if clash:
        raise ValueError(f"policy_kwargs {sorted(clash)} differ from the pretrained policy's")
    return {**kwargs, **policy_kwargs}, saved.state_dict()


def _check_action_reference(path, saved, env) -> None:
    """A policy trained under one relative-action reference (its ``env_options``) means other motions under another:
    refused rather than post-trained on actions it never learned. Envs without the option (the real-robot replicas)
    pass."""
    wanted = (getattr(saved, "env_options", None) or {}).get("action_reference", "target")
    try:
        given = env.get_attr("action_reference")[0] if hasattr(env, "get_attr") else env.get_wrapper_attr(
            "action_reference")
    except AttributeError:
        return
    if given != wanted:
        raise ValueError(f"the pretrained policy {path} was trained under action_reference={wanted!r}; the env uses "
                         f"{given!r} (pass env_kwargs {{'action_reference': {wanted!r}}})")
