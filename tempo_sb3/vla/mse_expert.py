"""A regression chunk head beside the flow expert: the fast baseline the flow's extra work is measured against.

``MSEActionExpert`` has the flow expert's interface (``act(z, deterministic)``, ``flow_loss(z, actions, mask)``,
``chunk``, ``action_dim``, the ``standardize`` option) with the same decoder layers, but it reads the chunk out in
one pass from learned query tokens and trains on the squared error: no noise, no Euler steps, one network
evaluation per chunk. ``act`` is deterministic whatever ``deterministic`` says, and differentiable, so TEMPO's
action loop trains it as it trains the flow (select it with ``VLAPolicy(expert="mse")``).
"""

from __future__ import annotations

import torch as th
from torch import nn

from tempo_sb3.vla.flow_expert import masked_mean


class MSEActionExpert(nn.Module):
    def __init__(self, latent_dim: int, chunk: int = 10, action_dim: int = 7, width: int = 64, layers: int = 2,
                 heads: int = 4, standardize: bool = False):
        super().__init__()
        self.latent_dim, self.chunk, self.action_dim = latent_dim, chunk, action_dim
        self.queries = nn.Parameter(th.zeros(1, chunk, width))
        nn.init.normal_(self.queries, std=0.02)
        self.latent_in = nn.Linear(latent_dim, width)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True,
                                       norm_first=True)
            for _ in range(layers)
        )
        self.out_norm = nn.LayerNorm(width)
        self.action_out = nn.Linear(width, action_dim)
        self.standardize = bool(standardize)
        if self.standardize:
            self.register_buffer("action_mean", th.zeros(action_dim))
            self.register_buffer("action_std", th.ones(action_dim))

    def set_action_normalization(self, mean, std) -> None:
        if not self.standardize:
            raise ValueError("set_action_normalization needs an expert built with standardize=True")
        self.action_mean.copy_(th.as_tensor(mean, dtype=th.float32).flatten())
        self.action_std.copy_(th.as_tensor(std, dtype=th.float32).flatten().clamp_min(1e-3))

    def _chunk(self, z: th.Tensor) -> th.Tensor:
        """The chunk in the units it is trained in (standardised when ``standardize``)."""
        tokens = self.queries.expand(z.shape[0], -1, -1)
        memory = self.latent_in(z)
        for layer in self.layers:
            tokens = layer(tokens, memory)
        return self.action_out(self.out_norm(tokens))

    def act(self, z: th.Tensor, deterministic: bool = True, noise: th.Tensor | None = None) -> th.Tensor:
        x = self._chunk(z)
        if self.standardize:
            x = x * self.action_std + self.action_mean
        return x.clamp(-1.0, 1.0)

    def forward(self, z: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self.act(z, deterministic)

    def flow_loss(self, z: th.Tensor, actions: th.Tensor, mask: th.Tensor | None = None) -> th.Tensor:
        """The squared error of the chunk (named as the flow expert's loss, so SFT calls either alike)."""
        if self.standardize:
            actions = (actions - self.action_mean) / self.action_std
        return masked_mean((self._chunk(z) - actions).pow(2), mask)
