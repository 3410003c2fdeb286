"""The recipe: every switch beyond the paper's plain TD3, in one dataclass (docs/design.md, "3b. Extensions beyond
the paper"). A new switch is added here and nowhere else: TEMPO and FlowerRL take every field as a keyword (and so
as a key of their rl-zoo3 YAML), and each loop reads it from ``LoopConfig.recipe``.

Two recipes are named: ``default`` (the field defaults below, what post-training on the replica uses) and
``paper_plain`` (the paper as written: plain TD3 updates of both modules).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from tempo_sb3.checks import non_negative_int, positive_number


@dataclass(frozen=True)
class Recipe:
    # critic updates before the actor first moves: the critic learns from the pretrained policy's own data first
    actor_warmup_steps: int = 2000
    # clamp the Bellman target y to the reward's range [0, 1]
    target_clip: tuple[float, float] | None = (0.0, 1.0)
    # TD3+BC's anchor toward the pretrained module's output; TD3+BC's own 2.5 wrecked the SFT policy on the replica
    # within 4000 chunks, 0.02 kept it near its start (docs/results.md, post-training)
    bc_alpha: float | None = 0.02
    # lambda = bc_alpha / max(mean|Q|, floor): lambda is largest while Q is still ~0, just when the actors start;
    # flooring mean|Q| at the reward's scale stopped the collapse on BlockSlide (docs/results.md)
    bc_q_floor: float = 1.0
    # actor gradient-norm clip, through the flow expert's Euler steps
    actor_grad_clip: float | None = 1.0
    actor_lr: float = 3e-5
    # Adam's eps for the actors (torch's 1e-8). Much larger than sqrt(v), the step becomes lr / eps x the gradient
    # (SGD-like): a tiny steady gradient then makes a tiny step, not a full lr-sized one
    actor_adam_eps: float = 1e-8

    def __post_init__(self):
        non_negative_int("actor_warmup_steps", self.actor_warmup_steps)
        positive_number("bc_q_floor", self.bc_q_floor)
        positive_number("actor_lr", self.actor_lr)
        positive_number("actor_adam_eps", self.actor_adam_eps)
        for name in ("bc_alpha", "actor_grad_clip"):
            if getattr(self, name) is not None:
                positive_number(name, getattr(self, name))
        if self.target_clip is not None:
            low, high = self.target_clip
            if not low < high:
                raise ValueError(f"target_clip must be (low, high) with low < high, got {self.target_clip!r}")
            object.__setattr__(self, "target_clip", (float(low), float(high)))


PAPER_PLAIN = Recipe(actor_warmup_steps=0, target_clip=None, bc_alpha=None, bc_q_floor=1e-6, actor_grad_clip=None,
                     actor_lr=3e-4)
RECIPES = {"default": Recipe(), "paper_plain": PAPER_PLAIN}
SWITCHES = tuple(f.name for f in dataclasses.fields(Recipe))


def resolve_recipe(name: str, overrides: dict | None = None) -> Recipe:
    """Recipe ``name`` with ``overrides`` (switch -> value) applied; a value of None keeps the recipe's, the string
    "none" turns an optional switch off (what a YAML config writes for None)."""
    if name not in RECIPES:
        raise ValueError(f"recipe must be one of {sorted(RECIPES)}, got {name!r}")
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(SWITCHES))
    if unknown:
        raise ValueError(f"unknown recipe switches {unknown}; the switches are {list(SWITCHES)}")
    given = {k: (None if v == "none" else v) for k, v in overrides.items() if v is not None}
    return dataclasses.replace(RECIPES[name], **given)
