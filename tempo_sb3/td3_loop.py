"""One module-level TD3 learner (twin critics, targets, two optimizers, delayed actor), and the three "views" that
make it TEMPO's semantic loop, TEMPO's action loop, or FlowerRL's single loop (docs/design.md, "2. One TD3
learner, three views").

A view says what the critic sees, what the actor is, and what its replay buffer stores besides (h, r, h', d):

| view     | critic (s, a) | target (s', a~')                       | actor loss input         | trains | stores |
|----------|---------------|----------------------------------------|--------------------------|--------|--------|
| semantic | (h, z)        | (h', pi_bar^s(h'))                (4)  | h -> pi^s(h)        (7)  | theta  | z      |
| action   | (z, a)        | (pi_bar^s(h'), pi_bar^a(.))       (9)  | sg(pi^s(h)) -> pi^a (12) | phi    | z, a   |
| joint    | (h, a)        | (h', pi_bar^a(pi_bar^s(h')))           | h -> pi^a(pi^s(h))       | both   | a      |

``TD3Loop.update(batch)`` is one critic update (eqs. 5-6 / 10-11) and, every ``policy_delay`` critic updates once
the critic warm-up is over, one actor update (eqs. 7 / 12) and the polyak updates of the targets.
Beyond the paper, each a switch of the ``Recipe`` (tempo_sb3/recipe.py): a critic warm-up before the actor moves,
critic targets clipped to the reward's range, a BC anchor that keeps the actor's output near the pretrained one
(TD3+BC's normalised weighting), actor gradient-norm clipping, the actors' step size and Adam eps.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import ClassVar

import torch as th
from stable_baselines3.common.utils import polyak_update
from torch import nn
from torch.nn import functional as F

from tempo_sb3.recipe import Recipe


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    layers, last = [], in_dim
    for width in hidden:
        layers += [nn.Linear(last, width), nn.ReLU()]
        last = width
    return nn.Sequential(*layers, nn.Linear(last, out_dim))


class TwinCritic(nn.Module):
    """Q_1, Q_2 over the flattened (state, action) of a view."""

    def __init__(self, state_dim: int, action_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        self.q1, self.q2 = mlp(state_dim + action_dim, hidden, 1), mlp(state_dim + action_dim, hidden, 1)

    def forward(self, state: th.Tensor, action: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        x = th.cat([state.flatten(1), action.flatten(1)], dim=1)
        return self.q1(x), self.q2(x)

    def q1_forward(self, state: th.Tensor, action: th.Tensor) -> th.Tensor:
        return self.q1(th.cat([state.flatten(1), action.flatten(1)], dim=1))


@dataclass
class Batch:
    """A sampled minibatch of transitions (h, z, a, r, h', d), tokens kept as (B, N, D)."""

    h: th.Tensor
    z: th.Tensor
    a: th.Tensor
    reward: th.Tensor  # (B, 1)
    next_h: th.Tensor
    done: th.Tensor  # (B, 1): 1 where bootstrapping stops (instruction ended, time-outs included)
    discount: th.Tensor | None = None  # (B, 1): gamma^k of an n-step return of k rewards; None: one step, gamma


def smoothed(x: th.Tensor, std: float, clip: float, low: float | None = None, high: float | None = None) -> th.Tensor:
    """Target policy smoothing: x + clip(N(0, std), -clip, clip), optionally clamped to the action range."""
    if std > 0:
        x = x + (th.randn_like(x) * std).clamp(-clip, clip)
    return x if low is None else x.clamp(low, high)


@dataclass
class LoopConfig:
    gamma: float = 0.99
    tau: float = 0.005
    policy_delay: int = 2
    critic_lr: float = 3e-4
    target_noise: float = 0.2
    target_noise_clip: float = 0.5
    critic_hidden: tuple[int, ...] = (256, 256)
    recipe: Recipe = field(default_factory=Recipe)  # the switches beyond the paper (tempo_sb3/recipe.py)


class TD3Loop(nn.Module):
    """A TD3 learner for one view. Its own critic, targets, optimizers and counters (buffers: saved with it).

    ``actor`` is the policy's module that this loop trains; it is not a submodule (it is saved with the policy),
    and its target copy is. ``reference`` is a frozen copy of the pretrained actor, for the BC anchor.
    """

    stores: ClassVar[tuple[str, ...]] = ()  # what the view's buffer holds as its "action": ("z",), ("z", "a"), ("a",)

    def __init__(self, name: str, actor: nn.Module, state_dim: int, action_dim: int, config: LoopConfig,
                 trains: bool = True):
        super().__init__()
        self.name, self.config, self.trains = name, config, trains
        self._actor = (actor,)  # a tuple keeps it out of this module's parameters and state_dict
        self.actor_target = copy.deepcopy(actor).requires_grad_(False)
        self.reference = copy.deepcopy(actor).requires_grad_(False)
        self.critic = TwinCritic(state_dim, action_dim, config.critic_hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.critic_optimizer = th.optim.Adam(self.critic.parameters(), lr=config.critic_lr)
        self.actor_optimizer = th.optim.Adam(actor.parameters(), lr=config.recipe.actor_lr,
                                               eps=config.recipe.actor_adam_eps)
        self.register_buffer("critic_updates", th.zeros((), dtype=th.long))
        self.register_buffer("actor_updates", th.zeros((), dtype=th.long))

    @property
    def actor(self) -> nn.Module:
        return self._actor[0]

    @property
    def recipe(self) -> Recipe:
        return self.config.recipe

    # --- what a view provides (overridden) -----------------------------------------------------------------
    def critic_input(self, batch: Batch) -> tuple[th.Tensor, th.Tensor]:
        raise NotImplementedError

    def target_input(self, batch: Batch) -> tuple[th.Tensor, th.Tensor]:
        raise NotImplementedError

    def actor_input(self, batch: Batch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """(critic state, the actor's output with gradients, the frozen reference output for the BC anchor)."""
        raise NotImplementedError

    # --- the TD3 step -----------------------------------------------------------------------------------------
    def bellman_target(self, batch: Batch) -> th.Tensor:
        """y = r + gamma (1 - d) min_i Q_bar_i(s', a~')   (eqs. 5 / 10); with n-step returns r is the discounted sum
        of k rewards, s' the state k steps on and gamma^k in place of gamma (beyond the paper)."""
        gamma = self.config.gamma if batch.discount is None else batch.discount
        with th.no_grad():
            next_q = th.min(*self.critic_target(*self.target_input(batch)))
            y = batch.reward + gamma * (1 - batch.done) * next_q
            if self.recipe.target_clip is not None:
                y = y.clamp(*self.recipe.target_clip)
        return y

    def critic_loss(self, batch: Batch) -> th.Tensor:
        """L_Q = sum_i E[(Q_i(s, a) - y)^2]   (eqs. 6 / 11)"""
        y = self.bellman_target(batch)
        q1, q2 = self.critic(*self.critic_input(batch))
        return F.mse_loss(q1, y) + F.mse_loss(q2, y)

    def actor_loss(self, batch: Batch) -> tuple[th.Tensor, dict]:
        """L = -E[Q_1(s, actor(s))]   (eqs. 7 / 12), plus the optional BC anchor (TD3+BC)."""
        state, output, reference = self.actor_input(batch)
        q = self.critic.q1_forward(state, output)
        loss, stats = -q.mean(), {"q_policy": q.mean().item()}
        if self.recipe.bc_alpha is not None:
            lam = self.recipe.bc_alpha / q.abs().mean().detach().clamp_min(self.recipe.bc_q_floor)
            bc = F.mse_loss(output, reference)
            loss = lam * loss + bc
            stats["bc_loss"] = bc.item()
        return loss, stats

    def actor_step(self, batch: Batch) -> dict:
        loss, stats = self.actor_loss(batch)
        self.actor_optimizer.zero_grad()
        loss.backward()
        if self.recipe.actor_grad_clip is not None:
            stats["actor_grad_norm"] = float(nn.utils.clip_grad_norm_(self.actor.parameters(),
                                                                       self.recipe.actor_grad_clip))
        self.actor_optimizer.step()
        self.actor_updates += 1
        return {"actor_loss": loss.item(), **stats}

    def update(self, batch: Batch) -> dict:
        """One critic update; then, every ``policy_delay`` of them after the warm-up, the actor and the targets."""
        loss = self.critic_loss(batch)
        self.critic_optimizer.zero_grad()
        loss.backward()
        self.critic_optimizer.step()
        self.critic_updates += 1
        stats = {"critic_loss": loss.item()}
        if int(self.critic_updates) % self.config.policy_delay == 0:
            warm = int(self.critic_updates) > self.recipe.actor_warmup_steps
            if self.trains and warm:
                stats.update(self.actor_step(batch))
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.config.tau)
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.config.tau)
        return stats


class SemanticLoop(TD3Loop):
    """Q^s(h, z) trains the projection theta (eqs. 3-7). Its actor target is pi_bar^s, shared with the action loop."""

    stores = ("z",)  # D_S = (h, z, r, h', d), eq. (3)

    def __init__(self, projection: nn.Module, h_dim: int, z_dim: int, config: LoopConfig, trains: bool = True,
                 latent_noise: float = 0.05, latent_noise_clip: float = 0.1):
        super().__init__("semantic", projection, h_dim, z_dim, config, trains)
        self.latent_noise, self.latent_noise_clip = latent_noise, latent_noise_clip

    def critic_input(self, batch: Batch):
        return batch.h, batch.z

    def target_input(self, batch: Batch):
        z_next = smoothed(self.actor_target(batch.next_h), self.latent_noise, self.latent_noise_clip)  # eq. (4)
        return batch.next_h, z_next

    def actor_input(self, batch: Batch):
        # h is replayed, a fixed input: the gradient reaches theta only (eq. 7)
        return batch.h, self.actor(batch.h), self.reference(batch.h)


class ActionLoop(TD3Loop):
    """Q^a(z, a) trains the expert phi (eqs. 8-12); z is recomputed from h under stop-gradient for the actor."""

    stores = ("z", "a")  # D_A = (h, z, a, r, h', d), eq. (8)

    def __init__(self, expert: nn.Module, projection: nn.Module, target_projection: nn.Module, z_dim: int,
                 a_dim: int, config: LoopConfig, trains: bool = True):
        super().__init__("action", expert, z_dim, a_dim, config, trains)
        self._projection = (projection, target_projection)  # the policy's pi^s and the semantic loop's pi_bar^s

    def critic_input(self, batch: Batch):
        return batch.z, batch.a

    def target_input(self, batch: Batch):
        projection, target_projection = self._projection
        z_next = target_projection(batch.next_h)  # eq. (9): z~' = pi_bar^s(h')
        a_next = smoothed(self.actor_target.act(z_next), self.config.target_noise, self.config.target_noise_clip,
                          -1.0, 1.0)  # a~' = pi_bar^a(z~'), smoothed
        return z_next, a_next

    def actor_input(self, batch: Batch):
        with th.no_grad():
            z_sg = self._projection[0](batch.h)  # eq. (12): z^sg = sg(pi^s(h))
        return z_sg, self.actor.act(z_sg), self.reference.act(z_sg)


class JointLoop(TD3Loop):
    """FlowerRL's single loop: Q(h, a), one actor pi^a(pi^s(.)) trained as a whole (theta and phi together)."""

    stores = ("a",)  # D = (h, a, r, h', d)

    def __init__(self, composite: nn.Module, h_dim: int, a_dim: int, config: LoopConfig, trains: bool = True):
        super().__init__("joint", composite, h_dim, a_dim, config, trains)

    def critic_input(self, batch: Batch):
        return batch.h, batch.a

    def target_input(self, batch: Batch):
        a_next = smoothed(self.actor_target(batch.next_h), self.config.target_noise, self.config.target_noise_clip,
                          -1.0, 1.0)
        return batch.next_h, a_next

    def actor_input(self, batch: Batch):
        return batch.h, self.actor(batch.h), self.reference(batch.h)


class ProjectedExpert(nn.Module):
    """pi^a(pi^s(h)) as one module: FlowerRL's composite actor (it shares the policy's two modules)."""

    def __init__(self, projection: nn.Module, expert: nn.Module):
        super().__init__()
        self.projection, self.expert = projection, expert

    def forward(self, h: th.Tensor) -> th.Tensor:
        return self.expert.act(self.projection(h))
