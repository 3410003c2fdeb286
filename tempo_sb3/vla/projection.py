"""The semantic projection layer pi^s_theta (eq. 2): h -> z, FLOWER's RMSNorm + Linear applied to every token."""

from __future__ import annotations

import torch as th
from torch import nn


class SemanticProjection(nn.Module):
    """z_t = pi^s_theta(h_t): per-token RMSNorm then Linear, (B, N, token_dim) -> (B, N, latent_dim).

    This is the module TEMPO's semantic loop trains (theta); it is small on purpose, as FLOWER's.
    """

    def __init__(self, token_dim: int, latent_dim: int | None = None):
        super().__init__()
        self.token_dim = token_dim
        self.latent_dim = latent_dim or token_dim
        self.norm = nn.RMSNorm(token_dim)
        self.linear = nn.Linear(token_dim, self.latent_dim)

    def forward(self, h: th.Tensor) -> th.Tensor:
        return self.linear(self.norm(h))
