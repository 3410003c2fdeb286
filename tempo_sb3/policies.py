"""VLAPolicy: a FLOWER-shaped hierarchical policy as an SB3 policy (alias "VLAPolicy").

    h = VL(o, l)          policy.backbone     (frozen during RL post-training)
    z = pi^s_theta(h)     policy.projection   (TEMPO's semantic loop trains theta)
    a = pi^a_phi(z)       policy.expert       (TEMPO's action loop trains phi)            -- eq. (2)

The action space is the chunk env's (chunk, 7) box. ``predict(obs, deterministic=True)`` runs the expert's
deterministic flow (fixed initial noise); ``deterministic=False`` draws fresh noise. A user's own VLA plugs in by
passing its three modules (classes, or instances) with the same interfaces: ``backbone(obs) -> (B, N, D)`` with
``n_tokens`` / ``token_dim``; ``projection(h) -> (B, N, latent_dim)``; ``expert.act(z, deterministic)`` ->
(B, chunk, action_dim) and ``expert.flow_loss(z, actions)``. Save / load are SB3's ``BasePolicy.save`` / ``load``;
``load_model`` reads either a saved policy or the policy inside a saved TEMPO / FlowerRL model.
"""

from __future__ import annotations

import inspect
import io
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from tempo_sb3.vla.backbone import BACKBONES
from tempo_sb3.vla.flow_expert import FlowActionExpert
from tempo_sb3.vla.mse_expert import MSEActionExpert
from tempo_sb3.vla.projection import SemanticProjection

EXPERTS = {"flow": FlowActionExpert, "mse": MSEActionExpert}  # the action experts a name selects


def _build(part: str, spec, default_kwargs: dict, kwargs: dict | None, *args) -> nn.Module:
    if isinstance(spec, nn.Module):
        if kwargs:
            raise ValueError(f"{part}_kwargs given with a ready {part} module: {sorted(kwargs)}")
        return spec
    if inspect.isclass(spec) and issubclass(spec, nn.Module):
        return spec(*args, **{**default_kwargs, **(kwargs or {})})
    raise ValueError(f"{part} must be an nn.Module class or instance, got {spec!r}")


class VLAPolicy(BasePolicy):
    """SB3 policy over the CALVIN replica's Dict observation, predicting a (chunk, action_dim) action chunk.

    :param backbone: "state", "rgb", or a module class / instance (see the module docstring)
    :param latent_dim: size of each latent token z (the projection's output)
    :param expert: "flow" (FlowActionExpert, FLOWER's), "mse" (MSEActionExpert, a regression head), or a module
    :param expert_kwargs: e.g. ``width``, ``layers``, ``n_steps`` (Euler steps, 4), ``noise_seed``, ``standardize``
    """

    def __init__(self, observation_space: spaces.Dict, action_space: spaces.Box, lr_schedule=None,
                 backbone: str | type | nn.Module = "state", backbone_kwargs: dict | None = None,
                 projection: type | nn.Module = SemanticProjection, projection_kwargs: dict | None = None,
                 expert: str | type | nn.Module = FlowActionExpert, expert_kwargs: dict | None = None,
                 latent_dim: int = 64, optimizer_class: type[th.optim.Optimizer] = th.optim.AdamW,
                 optimizer_kwargs: dict | None = None, normalize_images: bool = True, env_options: dict | None = None):
        # normalize_images is SB3's constructor argument; the backbones scale their own images to [0, 1].
        if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 2:
            raise ValueError(f"VLAPolicy predicts action chunks: it needs a 2-D Box action space (chunk, dim), "
                             f"got {action_space} (use the chunk env, action_chunk=10)")
        if not isinstance(observation_space, spaces.Dict):
            raise ValueError(f"VLAPolicy needs a Dict observation space, got {observation_space}")
        super().__init__(observation_space, action_space, optimizer_class=optimizer_class,
                         optimizer_kwargs=optimizer_kwargs, squash_output=True)
        self.backbone_spec, self.backbone_kwargs = backbone, backbone_kwargs
        self.projection_spec, self.projection_kwargs = projection, projection_kwargs
        self.expert_spec, self.expert_kwargs = expert, expert_kwargs
        self.latent_dim = latent_dim
        # env keywords the policy was trained under that its spaces do not show (e.g. action_reference): saved with
        # it, so that an evaluation builds the same env (envs.evaluation.env_settings)
        if env_options is not None and not isinstance(env_options, dict):
            raise ValueError(f"env_options must be a dict of env keywords, got {env_options!r}")
        self.env_options = dict(env_options or {})
        if isinstance(backbone, str):
            if backbone not in BACKBONES:
                raise ValueError(f"unknown backbone {backbone!r}; choose one of {sorted(BACKBONES)} or pass a module")
            backbone = BACKBONES[backbone]
        self.backbone = _build("backbone", backbone, {}, backbone_kwargs, observation_space)
        for attr in ("n_tokens", "token_dim"):
            if not hasattr(self.backbone, attr):
                raise ValueError(f"the backbone must expose {attr!r} (see VLAPolicy's docstring)")
        self.projection = _build("projection", projection, {"latent_dim": latent_dim}, projection_kwargs,
                                 self.backbone.token_dim)
        chunk, action_dim = action_space.shape
        if isinstance(expert, str):
            if expert not in EXPERTS:
                raise ValueError(f"unknown expert {expert!r}; choose one of {sorted(EXPERTS)} or pass a module")
            expert = EXPERTS[expert]
        self.expert = _build("expert", expert, {"chunk": chunk, "action_dim": action_dim}, expert_kwargs, latent_dim)
        self._check_parts()
        lr = 3e-4 if lr_schedule is None else lr_schedule(1)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr, **self.optimizer_kwargs)

    def _check_parts(self) -> None:
        """One dry forward on a sampled observation: each part's output must have the shape the next one needs."""
        obs = {k: th.as_tensor(np.asarray(v))[None] for k, v in self.observation_space.sample().items()}
        with th.no_grad():
            h = self.backbone(obs)
            if h.dim() != 3 or h.shape[1:] != (self.backbone.n_tokens, self.backbone.token_dim):
                raise ValueError(f"backbone output must be (B, n_tokens, token_dim) = (1, {self.backbone.n_tokens}, "
                                 f"{self.backbone.token_dim}), got {tuple(h.shape)}")
            z = self.projection(h)
            if z.dim() != 3 or z.shape[-1] != self.latent_dim:
                raise ValueError(f"projection output must be (B, N, latent_dim={self.latent_dim}), "
                                 f"got {tuple(z.shape)}")
            a = self.expert.act(z, deterministic=True)
            if tuple(a.shape[1:]) != tuple(self.action_space.shape):
                raise ValueError(f"expert output must be (B, {self.action_space.shape}), got {tuple(a.shape)}")

    # --- eq. (2) ---------------------------------------------------------------------------------------------
    def semantic(self, obs: dict) -> th.Tensor:
        """h = VL(o, l)."""
        return self.backbone(obs)

    def latent(self, h: th.Tensor) -> th.Tensor:
        """z = pi^s_theta(h)."""
        return self.projection(h)

    def act(self, z: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """a = pi^a_phi(z), a chunk in [-1, 1]."""
        return self.expert.act(z, deterministic=deterministic)

    def forward(self, obs: dict, deterministic: bool = True) -> th.Tensor:
        return self.act(self.latent(self.semantic(obs)), deterministic)

    def _predict(self, observation: dict, deterministic: bool = False) -> th.Tensor:
        return self(observation, deterministic)

    def flow_loss(self, obs: dict, actions: th.Tensor, mask: th.Tensor | None = None) -> th.Tensor:
        """The SFT objective: flow matching of the demonstrated chunk, end to end through all three parts, over
        the chunk steps ``mask`` (B, chunk) keeps (all by default)."""
        z = self.latent(self.semantic(obs))
        return self.expert.flow_loss(z, actions) if mask is None else self.expert.flow_loss(z, actions, mask)

    @property
    def obs_mode(self) -> str:
        return "rgb" if "rgb_static" in self.observation_space.spaces else "state"

    def save(self, path) -> None:
        """SB3's policy file (``state_dict`` and the constructor's ``data``), written atomically with its sha256
        beside it (tempo_sb3/model_files.py)."""
        from tempo_sb3.model_files import save_torch

        save_torch({"state_dict": self.state_dict(), "data": self._get_constructor_parameters()}, path)

    @classmethod
    def load(cls, path, device="auto") -> "VLAPolicy":
        """SB3's ``BasePolicy.load``, read without running code from the file (tempo_sb3/model_files.py)."""
        from stable_baselines3.common.utils import get_device

        from tempo_sb3.model_files import load_torch

        saved = load_torch(path)
        model = cls(**saved["data"])
        model.load_state_dict(saved["state_dict"])
        return model.to(get_device(device))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(backbone=self.backbone_spec, backbone_kwargs=self.backbone_kwargs,
                    projection=self.projection_spec, projection_kwargs=self.projection_kwargs,
                    expert=self.expert_spec, expert_kwargs=self.expert_kwargs, latent_dim=self.latent_dim,
                    optimizer_class=self.optimizer_class, optimizer_kwargs=self.optimizer_kwargs,
                    **({"env_options": self.env_options} if self.env_options else {}))
        return data


def load_model(path) -> VLAPolicy:
    """The VLAPolicy of a saved policy (``VLAPolicy.save``, e.g. SFT's policy.pt) or of a saved TEMPO / FlowerRL
    model (``model.save``, a .zip), with a clear error for a missing or foreign file. A VLAPolicy already loaded
    is returned as it is, so a caller that loaded one once can hand it on."""
    from stable_baselines3.common.save_util import load_from_zip_file

    if isinstance(path, VLAPolicy):
        return path
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model file {path} does not exist")
    try:
        if path.suffix == ".zip":
            from tempo_sb3.model_files import read_checked

            data, params, _ = load_from_zip_file(io.BytesIO(read_checked(path)), device="cpu")
            policy = VLAPolicy(data["observation_space"], data["action_space"], None, **data["policy_kwargs"])
            policy.load_state_dict(params["policy"])
            return policy
        return VLAPolicy.load(str(path), device="cpu")
    except Exception as error:  # a truncated file, another class's checkpoint
        raise ValueError(f"{path} is not a saved VLAPolicy ({type(error).__name__}: {error})") from error
