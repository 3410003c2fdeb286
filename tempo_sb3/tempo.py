"""TEMPO: semantic-action decoupled, two-timescale TD3 post-training of a VLA policy (§III of the paper).

    model = TEMPO("VLAPolicy", env, pretrained="runs/sft_state_abc/policy.pt", update_ratio="5:1")
    model.learn(50_000)

One collector (SB3's ``OffPolicyAlgorithm.collect_rollouts``) runs the policy h -> z -> a with exploration noise on
z and on the chunk; each transition goes to both buffers (D_S, D_A) as h, z, a, r, h', d, the backbone staying
frozen. Each training round runs N_s semantic critic updates (actor every d_s) and N_a action critic updates
(actor every d_a): f_a = N_a / d_a, f_s = N_s / d_s, rho = f_a / f_s (eqs. 13-14).
"""

from __future__ import annotations

import copy
import dataclasses
import re
from fractions import Fraction
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from envs.checks import non_negative_int, positive_int, positive_number
from tempo_sb3.buffers import add_transition, latent_buffer, sample_batch
from tempo_sb3.demo_replay import demo_buffers, invert_expert
from tempo_sb3.policies import VLAPolicy
from tempo_sb3.td3_loop import ActionLoop, Batch, JointLoop, LoopConfig, ProjectedExpert, SemanticLoop

# bc_alpha: TD3+BC's 2.5 let both algorithms wreck the SFT policy on the replica within 4000 chunks; 0.02 kept
# it near its start (README, "Measured: post-training"). bc_q_floor 1.0: TD3+BC's lambda = alpha / mean|Q| is
# largest while the critic's Q is still ~0, just when the actors start; flooring mean|Q| at the reward's scale
# stopped the collapse on BlockSlide (README, "Measured: why the policy collapses").
RECIPE_DEFAULTS = dict(actor_warmup_steps=2000, target_clip=(0.0, 1.0), bc_alpha=0.02, bc_q_floor=1.0,
                       actor_grad_clip=1.0, actor_lr=3e-5)
PAPER_PLAIN = dict(actor_warmup_steps=0, target_clip=None, bc_alpha=None, bc_q_floor=1e-6, actor_grad_clip=None,
                   actor_lr=3e-4)


def update_frequencies(n_action: int, n_semantic: int, action_delay: int, semantic_delay: int) -> dict:
    """f_a = N_a / d_a, f_s = N_s / d_s   (eq. 13);   rho = f_a / f_s = N_a d_s / (N_s d_a)   (eq. 14)"""
    f_a, f_s = Fraction(n_action, action_delay), Fraction(n_semantic, semantic_delay)
    return {"f_a": f_a, "f_s": f_s, "rho": f_a / f_s}


def parse_ratio(ratio) -> Fraction:
    """'5:1', '10:1', 5, 0.5 -> rho as a fraction; anything else or rho <= 0 is a ValueError naming it."""
    if isinstance(ratio, str):
        match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*:\s*(\d+(?:\.\d+)?)\s*", ratio)
        if not match:
            raise ValueError(f"update_ratio {ratio!r} is not a ratio like '5:1'")
        a, s = Fraction(match[1]), Fraction(match[2])
        if s == 0:
            raise ValueError(f"update_ratio {ratio!r}: the semantic side must be > 0")
        value = a / s
    elif isinstance(ratio, (int, float, Fraction)) and not isinstance(ratio, bool):
        value = Fraction(ratio).limit_denominator(1000)
    else:
        raise ValueError(f"update_ratio must be a ratio like '5:1' or a number, got {ratio!r}")
    if value <= 0:
        raise ValueError(f"update_ratio must be > 0, got {ratio!r}")
    return value


def semantic_delay_for(rho: Fraction, n_action: int, n_semantic: int, action_delay: int) -> int:
    """The d_s that gives rho with the other three fixed: d_s = rho N_s d_a / N_a (eq. 14 solved for d_s)."""
    d_s = rho * n_semantic * action_delay / n_action
    if d_s.denominator != 1 or d_s < 1:
        raise ValueError(f"update_ratio {rho} cannot be met with N_a={n_action}, N_s={n_semantic}, d_a={action_delay}:"
                         f" it needs d_s = {d_s}, not a positive integer; change the update counts or the delay")
    return int(d_s)


class LatentCollector(OffPolicyAlgorithm):
    """The collector TEMPO and FlowerRL share: acts h -> z (+ noise) -> a (+ noise), stores (h, z, a, r, h', d).

    Subclasses build their loops (``_build_loops``) and buffers (``_buffer_layouts``) and implement ``train``.
    """

    policy_aliases: ClassVar[dict] = {"VLAPolicy": VLAPolicy}
    loop_names: ClassVar[tuple[str, ...]] = ()

    def __init__(self, policy, env, pretrained: str | None = None, buffer_size: int = 100_000,
                 learning_starts: int = 500, batch_size: int = 256, tau: float = 0.005, gamma: float = 0.99,
                 train_freq=1, gradient_steps: int = 1, latent_noise: float = 0.05, action_noise_std: float = 0.1,
                 target_noise: float = 0.2, target_noise_clip: float = 0.5, latent_target_noise: float = 0.05,
                 latent_target_noise_clip: float = 0.1, critic_lr: float = 3e-4, recipe: str = "default",
                 actor_warmup_steps: int | None = None, target_clip=None, bc_alpha=None, actor_grad_clip=None,
                 actor_lr: float | None = None, bc_q_floor: float | None = None, actor_adam_eps: float = 1e-8,
                 n_steps: int = 1, task_set=None, demonstrations=None, demo_fraction: float = 0.25,
                 drift_probe_size: int = 256,
                 policy_kwargs: dict | None = None, tensorboard_log: str | None = None, verbose: int = 0,
                 seed: int | None = None, device="cpu", _init_setup_model: bool = True):
        if recipe not in ("default", "paper_plain"):
            raise ValueError(f"recipe must be 'default' or 'paper_plain', got {recipe!r}")
        recipe_values = dict(RECIPE_DEFAULTS if recipe == "default" else PAPER_PLAIN)
        given = dict(actor_warmup_steps=actor_warmup_steps, target_clip=target_clip, bc_alpha=bc_alpha,
                     bc_q_floor=bc_q_floor, actor_grad_clip=actor_grad_clip, actor_lr=actor_lr)
        recipe_values.update({k: v for k, v in given.items() if v is not None and v != "none"})
        recipe_values.update({k: None for k, v in given.items() if v == "none"})
        self.recipe, self.recipe_values = recipe, recipe_values
        self.latent_noise, self.action_noise_std = latent_noise, action_noise_std
        self.target_noise, self.target_noise_clip = target_noise, target_noise_clip
        self.latent_target_noise, self.latent_target_noise_clip = latent_target_noise, latent_target_noise_clip
        self.critic_lr, self.drift_probe_size = critic_lr, drift_probe_size
        positive_number("bc_q_floor", recipe_values["bc_q_floor"])
        self.actor_adam_eps = positive_number("actor_adam_eps", actor_adam_eps)
        self.task_set = _check_task_set(task_set)
        self.demonstrations = _check_demonstrations(demonstrations)
        if not 0 < demo_fraction < 1:
            raise ValueError(f"demo_fraction must be in (0, 1), got {demo_fraction!r}")
        self.demo_fraction = demo_fraction
        policy_kwargs = dict(policy_kwargs or {})
        self._pretrained_state = None
        if pretrained is not None:
            policy_kwargs, self._pretrained_state = _pretrained_parts(pretrained, policy_kwargs, env)
        super().__init__(policy, env, learning_rate=critic_lr, buffer_size=buffer_size,
                         learning_starts=learning_starts, batch_size=batch_size, tau=tau, gamma=gamma,
                         train_freq=train_freq, gradient_steps=gradient_steps, n_steps=positive_int("n_steps", n_steps),
                         policy_kwargs=policy_kwargs,
                         tensorboard_log=tensorboard_log, verbose=verbose, device=device, seed=seed,
                         sde_support=False, supported_action_spaces=(spaces.Box,), support_multi_env=False)
        self.buffers: dict = {}
        self._last_h = None
        self.drift_probe = None
        if _init_setup_model:
            self._setup_model()

    # --- construction --------------------------------------------------------------------------------------------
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
        self._build_loops()
        z_size, a_size = int(np.prod(self.z_shape)), int(np.prod(self.a_shape))
        sizes = {"semantic": z_size, "action": z_size + a_size, "joint": a_size}
        self.buffers = {name: latent_buffer(self.buffer_size, self.h_shape, sizes[name], self.device,
                                            n_steps=self.n_steps, gamma=self.gamma)
                        for name in self._buffer_names()}
        self._layout_sizes = sizes
        self.demo_buffers = {}  # built from the recordings when learning starts (also after a load), never saved
        self.replay_buffer = self.buffers[self._buffer_names()[0]]  # what SB3's base class reads (e.g. its size)
        self._convert_train_freq()

    def _loop_config(self) -> LoopConfig:
        return LoopConfig(gamma=self.gamma, tau=self.tau, critic_lr=self.critic_lr,
                          target_noise=self.target_noise, target_noise_clip=self.target_noise_clip,
                          actor_adam_eps=self.actor_adam_eps, **self.recipe_values)

    def _build_loops(self) -> None:
        raise NotImplementedError

    def _buffer_names(self) -> tuple[str, ...]:
        raise NotImplementedError

    @property
    def loops(self) -> dict:
        return {name: getattr(self, name) for name in self.loop_names}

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
            add_transition(self.buffers, self._last_h.cpu().numpy(), self._last_z.cpu().numpy(), buffer_action,
                           reward, next_h.cpu().numpy(), dones, infos)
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
            self.demo_buffers = demo_buffers(self.policy, self.demo_latents, self.demonstrations,
                                             self._buffer_names(), self._layout_sizes, self.n_steps, self.gamma)
        return result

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
        if not self.demo_buffers:
            return sample_batch(self.buffers[name], name, batch_size, self.z_shape, self.a_shape)
        n_demo = max(1, round(self.demo_fraction * batch_size))
        parts = [sample_batch(self.buffers[name], name, batch_size - n_demo, self.z_shape, self.a_shape),
                 sample_batch(self.demo_buffers[name], name, n_demo, self.z_shape, self.a_shape)]
        return Batch(*(None if getattr(parts[0], f.name) is None else th.cat([getattr(p, f.name) for p in parts])
                       for f in dataclasses.fields(Batch)))

    # --- logging helpers --------------------------------------------------------------------------------------------
    def latent_drift(self) -> float | None:
        """Mean per-token || pi^s(h) - pi^s_pretrained(h) || on a fixed probe set of replayed h (beyond the paper)."""
        if self.drift_probe is None:
            return None
        with th.no_grad():
            probe = self.drift_probe.to(self.device)
            now, before = self.policy.projection(probe), self.reference_projection()(probe)
        return float((now - before).norm(dim=-1).mean())

    def _record(self, stats: dict[str, list]) -> None:
        for key, values in stats.items():
            if values:
                self.logger.record(key, float(np.mean(values)))
        drift = self.latent_drift()
        if drift is not None:
            self.logger.record("semantic/latent_drift", drift)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "buffers", "demo_buffers", *self.loop_names, "_last_h", "_last_z",
                "_pretrained_state"]

    def _get_torch_save_params(self):
        names = ["policy"]
        for name in self.loop_names:
            names += [name, f"{name}.critic_optimizer", f"{name}.actor_optimizer"]
        return names, []

    # --- one file for all buffers (rl-zoo3 and CheckpointCallback pass a single path) ------------------------------
    def save_replay_buffer(self, path) -> None:
        from stable_baselines3.common.save_util import save_to_pkl

        save_to_pkl(path, {"buffers": self.buffers, "drift_probe": self.drift_probe}, self.verbose)

    def load_replay_buffer(self, path, truncate_last_traj: bool = True) -> None:
        from stable_baselines3.common.save_util import load_from_pkl

        data = load_from_pkl(path, self.verbose)
        if not isinstance(data, dict) or set(data.get("buffers", {})) != set(self.buffers):
            raise ValueError(f"{path} does not hold the buffers {sorted(self.buffers)} of a {type(self).__name__}")
        self.buffers, self.drift_probe = data["buffers"], data["drift_probe"]
        for buffer in self.buffers.values():
            buffer.device = self.device
        self.replay_buffer = self.buffers[self._buffer_names()[0]]


class TEMPO(LatentCollector):
    """Two module-level TD3 loops over one collector: semantic (Q^s(h, z), trains pi^s) and action (Q^a(z, a),
    trains pi^a), updated at the ratio rho = f_a / f_s.

    :param update_ratio: rho, e.g. "5:1" (the paper's); sets d_s from N_a, N_s and d_a (eq. 14). None: use
        ``semantic_policy_delay`` as given.
    :param n_action_updates: N_a, action critic updates per round; ``n_semantic_updates``: N_s
    :param action_policy_delay: d_a; ``semantic_policy_delay``: d_s
    :param update_projection / update_expert: Table II's ablations (a loop whose actor never moves; its critic
        still learns)
    :param demo_inversion_steps: with ``demonstrations``, 0 gives each demonstration chunk the pretrained
        projection's z; N > 0 gives it the z under which the pretrained expert emits that chunk, found by N Adam
        steps on z from there (``demo_replay.invert_expert``; beyond the paper)
    """

    loop_names: ClassVar[tuple[str, ...]] = ("semantic", "action")

    def __init__(self, policy, env, update_ratio="5:1", n_action_updates: int = 1, n_semantic_updates: int = 1,
                 action_policy_delay: int = 2, semantic_policy_delay: int | None = None,
                 update_projection: bool = True, update_expert: bool = True, demo_inversion_steps: int = 0,
                 **kwargs):
        for name, value in (("n_action_updates", n_action_updates), ("n_semantic_updates", n_semantic_updates),
                            ("action_policy_delay", action_policy_delay)):
            positive_int(name, value)
        if update_ratio is not None:
            rho = parse_ratio(update_ratio)
            d_s = semantic_delay_for(rho, n_action_updates, n_semantic_updates, action_policy_delay)
            if semantic_policy_delay is not None and semantic_policy_delay != d_s:
                raise ValueError(f"update_ratio {update_ratio!r} needs semantic_policy_delay={d_s}, "
                                 f"got {semantic_policy_delay}; give one of the two")
            semantic_policy_delay = d_s
        else:
            positive_int("semantic_policy_delay", semantic_policy_delay)
        self.update_ratio = update_ratio
        self.n_action_updates, self.n_semantic_updates = n_action_updates, n_semantic_updates
        self.action_policy_delay, self.semantic_policy_delay = action_policy_delay, semantic_policy_delay
        self.update_projection, self.update_expert = update_projection, update_expert
        self.demo_inversion_steps = non_negative_int("demo_inversion_steps", demo_inversion_steps)
        self.frequencies = update_frequencies(n_action_updates, n_semantic_updates, action_policy_delay,
                                              semantic_policy_delay)
        super().__init__(policy, env, **kwargs)

    def _buffer_names(self):
        return ("semantic", "action")

    def demo_latents(self, h: th.Tensor, chunks: th.Tensor) -> th.Tensor:
        z = super().demo_latents(h, chunks)
        if self.demo_inversion_steps == 0:
            return z
        return invert_expert(self.action.reference, z, chunks, self.demo_inversion_steps)  # the pretrained expert

    def _build_loops(self) -> None:
        config = self._loop_config()
        h_dim, z_dim = int(np.prod(self.h_shape)), int(np.prod(self.z_shape))
        semantic = dataclasses.replace(config, policy_delay=self.semantic_policy_delay)
        action = dataclasses.replace(config, policy_delay=self.action_policy_delay)
        self.semantic = SemanticLoop(self.policy.projection, h_dim, z_dim, semantic, self.update_projection,
                                     self.latent_target_noise, self.latent_target_noise_clip).to(self.device)
        self.action = ActionLoop(self.policy.expert, self.policy.projection, self.semantic.actor_target, z_dim,
                                 int(np.prod(self.a_shape)), action, self.update_expert).to(self.device)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """``gradient_steps`` rounds; each: N_s semantic updates, then N_a action updates (eqs. 3-14)."""
        self.policy.set_training_mode(True)
        self.policy.backbone.eval()
        stats: dict[str, list] = {}
        for _ in range(gradient_steps):
            for name, count in (("semantic", self.n_semantic_updates), ("action", self.n_action_updates)):
                for _ in range(count):
                    batch = self._sample(name, batch_size)
                    for key, value in self.loops[name].update(batch).items():
                        stats.setdefault(f"{name}/{key}", []).append(value)
            self._n_updates += 1
        self._record(stats)
        for name, loop in self.loops.items():
            self.logger.record(f"{name}/critic_updates", int(loop.critic_updates))
            self.logger.record(f"{name}/actor_updates", int(loop.actor_updates))
        self.logger.record("rho", float(self.frequencies["rho"]))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def learn(self, total_timesteps: int, callback=None, log_interval: int = 4, tb_log_name: str = "TEMPO",
              reset_num_timesteps: bool = True, progress_bar: bool = False):
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)


def _check_task_set(task_set):
    if task_set is None:
        return None
    from envs.tasks import CALVIN_TASKS

    tasks = [task_set] if isinstance(task_set, str) else list(task_set)
    unknown = [t for t in tasks if t not in CALVIN_TASKS]
    if unknown or not tasks:
        raise ValueError(f"task_set: {unknown or task_set!r} not in CALVIN's 34 subtasks")
    return frozenset(tasks)


def _check_demonstrations(demonstrations) -> list[str] | None:
    if demonstrations is None:
        return None
    folders = [demonstrations] if isinstance(demonstrations, (str, Path)) else list(demonstrations)
    missing = [str(f) for f in folders if not (Path(f) / "manifest.json").is_file()]
    if missing or not folders:
        raise ValueError(f"demonstrations: {missing or demonstrations!r} are not recordings (envs.demos output)")
    return [str(f) for f in folders]


def _pretrained_parts(path, policy_kwargs: dict, env) -> tuple[dict, dict]:
    """The constructor arguments and weights of a saved VLAPolicy (train.py --algo sft), for TEMPO's own policy."""
    from tempo_sb3.evaluation import load_model

    saved = load_model(path)
    theirs, ours = sorted(saved.observation_space.spaces), sorted(env.observation_space.spaces)
    if theirs != ours or saved.action_space.shape != env.action_space.shape:
        raise ValueError(f"the pretrained policy {path} was built for observations {theirs} and "
                         f"{saved.action_space.shape} chunks; the env gives {ours} and {env.action_space.shape}")
    kwargs = {k: v for k, v in saved._get_constructor_parameters().items()
              if k not in ("observation_space", "action_space", "normalize_images")}
    clash = {k for k in policy_kwargs if k in kwargs and policy_kwargs[k] != kwargs[k]}
    if clash:
        raise ValueError(f"policy_kwargs {sorted(clash)} differ from the pretrained policy's")
    return {**kwargs, **policy_kwargs}, saved.state_dict()
