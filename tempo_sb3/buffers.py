"""The replay buffers of the two loops, SB3 ``ReplayBuffer``s over the frozen backbone's features h (never images).

    D_S = (h, z, r, h', d)        eq. (3): observation h, action z
    D_A = (h, z, a, r, h', d)     eq. (8): observation h, action (z, a) concatenated

Both are filled from the same transition at the same index (``add_transition``), so their h, z, r, h', d agree.
``d`` is 1 at every instruction boundary: the paper stops bootstrapping at each one, time-outs included (§III-B).
Since h' is then never read where an episode ends, the buffers use SB3's ``optimize_memory_usage`` (h' of
transition t is h of t+1), which halves their size. With ``n_steps`` > 1 they are SB3's ``NStepReplayBuffer``s
instead (n-step returns, summed at sampling time and cut at d = 1; it stores h' apart, so they are twice the size).
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer

from tempo_sb3.td3_loop import Batch


def latent_buffer(size: int, h_shape: tuple, action_dim: int, device="cpu", optimize_memory: bool = True,
                  n_steps: int = 1, gamma: float = 0.99):
    """An SB3 ReplayBuffer whose observation is h (float32 tokens) and whose action is a flat float vector; an
    NStepReplayBuffer of ``n_steps`` and ``gamma`` when ``n_steps`` > 1."""
    h_space = spaces.Box(-np.inf, np.inf, h_shape, np.float32)
    action_space = spaces.Box(-np.inf, np.inf, (action_dim,), np.float32)
    if n_steps > 1:  # d = 1 at every boundary, time-outs included: no time-out flags to keep apart
        return NStepReplayBuffer(size, h_space, action_space, device=device, n_envs=1, optimize_memory_usage=False,
                                 handle_timeout_termination=False, n_steps=n_steps, gamma=gamma)
    return ReplayBuffer(size, h_space, action_space, device=device, n_envs=1,
                        optimize_memory_usage=optimize_memory, handle_timeout_termination=not optimize_memory)


def add_transition(buffers: dict, h, z, a, reward, next_h, done, infos) -> None:
    """Add one transition (batch of one env) to each buffer, in the layout that buffer holds."""
    layouts = {"semantic": lambda: z.reshape(1, -1), "joint": lambda: a.reshape(1, -1),
               "action": lambda: np.concatenate([z.reshape(1, -1), a.reshape(1, -1)], 1)}
    for name, buffer in buffers.items():  # only the layouts this algorithm's buffers hold are built
        buffer.add(h, next_h, layouts[name](), reward, done, infos)


def sample_batch(buffer: ReplayBuffer, name: str, batch_size: int, z_shape: tuple, a_shape: tuple) -> Batch:
    """A minibatch as the loops read it: tokens back to (B, N, D), z and a split from the stored action."""
    s = buffer.sample(batch_size)
    b = s.observations.shape[0]
    z_size = int(np.prod(z_shape))
    if name == "semantic":
        z, a = s.actions.view(b, *z_shape), th.empty(b, 0)
    elif name == "action":
        z, a = s.actions[:, :z_size].view(b, *z_shape), s.actions[:, z_size:].view(b, *a_shape)
    else:
        z, a = th.empty(b, 0), s.actions.view(b, *a_shape)
    return Batch(h=s.observations, z=z, a=a, reward=s.rewards, next_h=s.next_observations, done=s.dones,
                 discount=s.discounts)


def bytes_per_transition(buffer: ReplayBuffer) -> float:
    arrays = [buffer.observations, buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts]
    if not buffer.optimize_memory_usage:
        arrays.append(buffer.next_observations)
    return sum(a.nbytes for a in arrays) / buffer.buffer_size
