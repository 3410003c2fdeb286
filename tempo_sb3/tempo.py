"""TEMPO: semantic-action decoupled, two-timescale TD3 post-training of a VLA policy (§III of the paper).

    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, action_reference="clamped", layout_obs=True)
    model = TEMPO("VLAPolicy", env, pretrained="checkpoints/sft_markov_abc_bottleneck/policy.pt", update_ratio="5:1")
    model.learn(4000)

The shared collector (tempo_sb3/collector.py) runs the policy h -> z -> a with exploration noise on z and on the
chunk; each transition goes to both buffers (D_S, D_A) as h, z, a, r, h', d, the backbone staying frozen. TEMPO is
its schedule: each training round runs N_s semantic critic updates (actor every d_s) and N_a action critic updates
(actor every d_a), so f_a = N_a / d_a, f_s = N_s / d_s and rho = f_a / f_s (eqs. 13-14).
"""

from __future__ import annotations

import re
from fractions import Fraction
from typing import ClassVar

import numpy as np
import torch as th

from tempo_sb3.checks import non_negative_int, positive_int
from tempo_sb3.collector import LatentCollector
from tempo_sb3.demo_replay import invert_expert
from tempo_sb3.td3_loop import ActionLoop, SemanticLoop, TD3Loop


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

    def demo_latents(self, h: th.Tensor, chunks: th.Tensor) -> th.Tensor:
        z = super().demo_latents(h, chunks)
        if self.demo_inversion_steps == 0:
            return z
        return invert_expert(self.action.reference, z, chunks, self.demo_inversion_steps)  # the pretrained expert

    def _build_loops(self) -> dict[str, TD3Loop]:
        h_dim, z_dim = int(np.prod(self.h_shape)), int(np.prod(self.z_shape))
        semantic = SemanticLoop(self.policy.projection, h_dim, z_dim, self._loop_config(self.semantic_policy_delay),
                                self.update_projection, self.latent_target_noise, self.latent_target_noise_clip)
        action = ActionLoop(self.policy.expert, self.policy.projection, semantic.actor_target, z_dim,
                            int(np.prod(self.a_shape)), self._loop_config(self.action_policy_delay), self.update_expert)
        return {"semantic": semantic, "action": action}

    def schedule(self) -> tuple[tuple[str, int], ...]:
        """Each round: N_s semantic updates, then N_a action updates (eqs. 3-14); the actors' delays d_s and d_a
        then give rho = f_a / f_s."""
        return (("semantic", self.n_semantic_updates), ("action", self.n_action_updates))

    def _setup_learn(self, *args, **kwargs):
        result = super()._setup_learn(*args, **kwargs)
        # rho is fixed for a run: logged once per learn() (with the first dump), not as a flat line every round
        self.logger.record("train/rho", float(self.frequencies["rho"]))
        return result

    def learn(self, total_timesteps: int, callback=None, log_interval: int = 4, tb_log_name: str = "TEMPO",
              reset_num_timesteps: bool = True, progress_bar: bool = False):
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
