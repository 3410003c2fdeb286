"""The action expert pi^a_phi (eq. 2): a small rectified-flow transformer that turns latent tokens z into an action
chunk, FLOWER-shaped (action tokens attend to z; the flow time conditions every layer).

Rectified flow: x_tau = (1 - tau) x0 + tau a with x0 ~ N(0, I), the network predicts the velocity a - x0, and a
chunk is sampled by integrating dx/dtau = v(x, tau, z) from tau = 0 to 1 with ``n_steps`` Euler steps (4, FLOWER's).

For TD3 the expert must be a deterministic, differentiable function a = pi^a(z) (docs/design.md §3): ``act(z)`` starts
from a fixed initial noise (a buffer drawn once at construction and saved with the weights) and keeps the graph
through the Euler steps, so a critic's gradient reaches phi. ``act(z, deterministic=False)`` draws fresh noise.

``standardize=True``: the flow runs in per-dimension standardised action units, ``(a - mean) / std`` with the
statistics of the training actions (``set_action_normalization``, saved with the weights): unstandardised, the
gripper's variance (~0.85 in CALVIN's recordings, against ~0.07 for a translation) dominates the loss. ``flow_loss``
takes an optional mask of the chunk steps that count (a chunk padded past its segment's end with "hold still").
"""

from __future__ import annotations

import math

import torch as th
from torch import nn


def timestep_embedding(tau: th.Tensor, dim: int) -> th.Tensor:
    """Sinusoidal embedding of the flow time tau in [0, 1], (B,) -> (B, dim)."""
    half = dim // 2
    freqs = th.exp(-math.log(10000.0) * th.arange(half, dtype=tau.dtype, device=tau.device) / half)
    angles = (1000.0 * tau)[:, None] * freqs[None]  # tau scaled to [0, 1000], as for diffusion timesteps
    return th.cat([th.sin(angles), th.cos(angles)], dim=-1)


def decoder_layers(width: int, heads: int, layers: int) -> nn.ModuleList:
    """Pre-norm transformer decoder layers: action tokens self-attend and attend to the latent tokens."""
    return nn.ModuleList(
        nn.TransformerDecoderLayer(width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True,
                                   norm_first=True)
        for _ in range(layers)
    )


class StandardizedActions(nn.Module):
    """Per-dimension action standardisation for an action expert (``standardize=True``): buffers ``action_mean`` and
    ``action_std``, saved with the weights, registered only then, so policies saved without it load as they are."""

    def _init_standardization(self, action_dim: int, standardize: bool) -> None:
        self.standardize = bool(standardize)
        if self.standardize:
            self.register_buffer("action_mean", th.zeros(action_dim))
            self.register_buffer("action_std", th.ones(action_dim))

    def set_action_normalization(self, mean, std) -> None:
        """The per-dimension mean and std of the training actions (``standardize=True`` only)."""
        if not self.standardize:
            raise ValueError("set_action_normalization needs an expert built with standardize=True")
        mean, std = th.as_tensor(mean, dtype=th.float32).flatten(), th.as_tensor(std, dtype=th.float32).flatten()
        if mean.shape != self.action_mean.shape or std.shape != self.action_std.shape:
            raise ValueError(f"action normalisation must have {self.action_mean.shape[0]} entries, "
                             f"got {tuple(mean.shape)}")
        self.action_mean.copy_(mean)
        self.action_std.copy_(std.clamp_min(1e-3))

    def to_flow_units(self, actions: th.Tensor) -> th.Tensor:
        return (actions - self.action_mean) / self.action_std if self.standardize else actions

    def from_flow_units(self, x: th.Tensor) -> th.Tensor:
        return x * self.action_std + self.action_mean if self.standardize else x


class FlowActionExpert(StandardizedActions):
    """v_phi(x_tau, tau, z): (B, chunk, action_dim) noisy chunk, (B,) time, (B, N, latent_dim) latent tokens."""

    def __init__(self, latent_dim: int, chunk: int = 10, action_dim: int = 7, width: int = 64, layers: int = 2,
                 heads: int = 4, n_steps: int = 4, noise_seed: int = 0, standardize: bool = False):
        super().__init__()
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        self.latent_dim, self.chunk, self.action_dim, self.n_steps = latent_dim, chunk, action_dim, n_steps
        self.action_in = nn.Linear(action_dim, width)
        self.position = nn.Parameter(th.zeros(1, chunk, width))
        nn.init.normal_(self.position, std=0.02)
        self.time_mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))
        self.latent_in = nn.Linear(latent_dim, width)
        self.layers = decoder_layers(width, heads, layers)
        self.out_norm = nn.LayerNorm(width)
        self.action_out = nn.Linear(width, action_dim)
        generator = th.Generator().manual_seed(noise_seed)
        self.register_buffer("fixed_noise", th.randn(chunk, action_dim, generator=generator))
        self._init_standardization(action_dim, standardize)

    def velocity(self, x: th.Tensor, tau: th.Tensor, z: th.Tensor) -> th.Tensor:
        time = self.time_mlp(timestep_embedding(tau, self.position.shape[-1]))[:, None]
        tokens = self.action_in(x) + self.position + time
        memory = self.latent_in(z) + time  # the flow time also conditions what the actions attend to
        for layer in self.layers:
            tokens = layer(tokens, memory)
        return self.action_out(self.out_norm(tokens))

    def initial_noise(self, batch: int, deterministic: bool, like: th.Tensor) -> th.Tensor:
        if deterministic:
            return self.fixed_noise.expand(batch, -1, -1).to(like.dtype)
        return th.randn(batch, self.chunk, self.action_dim, dtype=like.dtype, device=like.device)

    def act(self, z: th.Tensor, deterministic: bool = True, noise: th.Tensor | None = None) -> th.Tensor:
        """a = pi^a_phi(z): Euler-integrate the flow from x0 (fixed noise when deterministic); differentiable.
        The chunk is clamped to the action range [-1, 1] at the end."""
        x = self.initial_noise(z.shape[0], deterministic, z) if noise is None else noise
        dt = 1.0 / self.n_steps
        for k in range(self.n_steps):
            tau = th.full((z.shape[0],), k * dt, dtype=z.dtype, device=z.device)
            x = x + dt * self.velocity(x, tau, z)
        return self.from_flow_units(x).clamp(-1.0, 1.0)

    def forward(self, z: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self.act(z, deterministic)

    def flow_loss(self, z: th.Tensor, actions: th.Tensor, mask: th.Tensor | None = None) -> th.Tensor:
        """Rectified-flow matching loss: || v(x_tau, tau, z) - (a - x0) ||^2, tau ~ U[0, 1], averaged over the chunk
        steps where ``mask`` (B, chunk) is true (all by default)."""
        actions = self.to_flow_units(actions)
        x0 = th.randn_like(actions)
        tau = th.rand(actions.shape[0], dtype=actions.dtype, device=actions.device)
        x_tau = (1 - tau[:, None, None]) * x0 + tau[:, None, None] * actions
        return masked_mean((self.velocity(x_tau, tau, z) - (actions - x0)).pow(2), mask)


def masked_mean(error: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
    """The mean of a (B, chunk, dim) error over the steps where ``mask`` (B, chunk) holds (all when None)."""
    if mask is None:
        return error.mean()
    weight = mask.to(error.dtype)[..., None].expand_as(error)
    return (error * weight).sum() / weight.sum().clamp_min(1.0)
