"""The replay buffers of the two loops, SB3 ``ReplayBuffer``s over the frozen backbone's features h (never images).

    D_S = (h, z, r, h', d)        eq. (3): observation h, action z
    D_A = (h, z, a, r, h', d)     eq. (8): observation h, action (z, a) concatenated

What a buffer stores as its "action" is declared by its loop's view (``TD3Loop.stores``: ("z",), ("z", "a") or
("a",)); ``layout_size``, ``add_transition`` and ``sample_batch`` read that declaration and nothing else. All buffers
are filled from the same transition at the same index (``add_transition``), so their h, z, r, h', d agree.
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


def layout_size(stores: tuple[str, ...], z_shape: tuple, a_shape: tuple) -> int:
    """The flat size of what a view stores: z, then a, each flattened."""
    sizes = {"z": int(np.prod(z_shape)), "a": int(np.prod(a_shape))}
    return sum(sizes[part] for part in stores)


def add_transition(buffers: dict, layouts: dict, h, z, a, reward, next_h, done, infos) -> None:
    """Add one transition (batch of one env) to each buffer, in the layout its view stores (``layouts[name]``)."""
    parts = {"z": z.reshape(1, -1), "a": a.reshape(1, -1)}
    for name, buffer in buffers.items():
        stored = [parts[part] for part in layouts[name]]
        buffer.add(h, next_h, stored[0] if len(stored) == 1 else np.concatenate(stored, 1), reward, done, infos)


def sample_batch(buffer: ReplayBuffer, stores: tuple[str, ...], batch_size: int, z_shape: tuple,
                 a_shape: tuple) -> Batch:
    """A minibatch as the loops read it: tokens back to (B, N, D), z and a split from the stored action (a part the
    view does not store is an empty (B, 0) tensor)."""
    s = buffer.sample(batch_size)
    b = s.observations.shape[0]
    shapes = {"z": tuple(z_shape), "a": tuple(a_shape)}
    parts, start = {"z": th.empty(b, 0), "a": th.empty(b, 0)}, 0
    for part in stores:
        size = int(np.prod(shapes[part]))
        parts[part] = s.actions[:, start:start + size].view(b, *shapes[part])
        start += size
    return Batch(h=s.observations, z=parts["z"], a=parts["a"], reward=s.rewards, next_h=s.next_observations,
                 done=s.dones, discount=s.discounts)


def bytes_per_transition(buffer: ReplayBuffer) -> float:
    arrays = [buffer.observations, buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts]
    if not buffer.optimize_memory_usage:
        arrays.append(buffer.next_observations)
    return sum(a.nbytes for a in arrays) / buffer.buffer_size
