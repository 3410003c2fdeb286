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

from tempo_sb3.vla.flow_expert import StandardizedActions, decoder_layers, masked_mean


class MSEActionExpert(StandardizedActions):
    def __init__(self, latent_dim: int, chunk: int = 10, action_dim: int = 7, width: int = 64, layers: int = 2,
                 heads: int = 4, standardize: bool = False):
        super().__init__()
        self.latent_dim, self.chunk, self.action_dim = latent_dim, chunk, action_dim
        self.queries = nn.Parameter(th.zeros(1, chunk, width))
        nn.init.normal_(self.queries, std=0.02)
        self.latent_in = nn.Linear(latent_dim, width)
        self.layers = decoder_layers(width, heads, layers)
        self.out_norm = nn.LayerNorm(width)
        self.action_out = nn.Linear(width, action_dim)
        self._init_standardization(action_dim, standardize)

    def _chunk(self, z: th.Tensor) -> th.Tensor:
        """The chunk in the units it is trained in (standardised when ``standardize``)."""
        tokens = self.queries.expand(z.shape[0], -1, -1)
        memory = self.latent_in(z)
        for layer in self.layers:
            tokens = layer(tokens, memory)
        return self.action_out(self.out_norm(tokens))

    def act(self, z: th.Tensor, deterministic: bool = True, noise: th.Tensor | None = None) -> th.Tensor:
        return self.from_flow_units(self._chunk(z)).clamp(-1.0, 1.0)

    def forward(self, z: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self.act(z, deterministic)

    def flow_loss(self, z: th.Tensor, actions: th.Tensor, mask: th.Tensor | None = None) -> th.Tensor:
        """The squared error of the chunk (named as the flow expert's loss, so SFT calls either alike)."""
        return masked_mean((self._chunk(z) - self.to_flow_units(actions)).pow(2), mask)
