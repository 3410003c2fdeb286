"""Demonstrations mixed into replay (docs/design.md, "3b. Extensions beyond the paper"): recorded expert segments as
the chunk-level transitions the loops learn from, kept in buffers of their own and mixed into every minibatch.

Each successful segment of a recording (tempo_sb3/recordings.py reads it) is cut into consecutive chunks from its first frame, as
the chunk env would have executed them. The chunk that holds the segment's last action ends it: reward 1 and
d = 1 (the oracle fired there). The others have r = 0, d = 0 and h' = h of the next chunk's first frame; a last
chunk shorter than ``chunk`` is padded with "hold still", as SFT pads it. The observation carries the embedding of
the segment's own instruction, made by the env's own ``embed_instruction``.

h comes from the frozen backbone, once. A demonstration has no z of its own. By default z is the pretrained
projection's: the semantic loop sees the projection's own choice, and the action loop learns the demonstrated
chunk for that z. TEMPO can instead give each demonstration the z under which the pretrained expert emits its chunk
(``invert_expert``, TEMPO's ``demo_inversion_steps``), so its semantic loop learns from the demonstrator's choice.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch as th

from tempo_sb3.buffers import add_transition, latent_buffer
from tempo_sb3.recordings import iter_segments


def demo_chunks(directories: Sequence[str | Path], chunk: int, keys: Sequence[str],
                embed: Callable[[str], np.ndarray] | None = None) -> dict:
    """Chunk transitions of every successful segment: ``obs`` / ``next_obs`` (dicts of arrays over ``keys``; a
    ``lang`` key is the segment instruction's ``embed(text)``), ``actions`` (M, chunk, 7), ``rewards`` and
    ``dones`` (M,)."""
    if "lang" in keys and embed is None:
        raise ValueError("demonstrations for a policy that reads 'lang' need an instruction embedder")
    frame_keys = [k for k in keys if k != "lang"]
    obs, next_obs = {k: [] for k in keys}, {k: [] for k in keys}
    actions, rewards = [], []
    for directory in directories:
        if not Path(directory).is_dir():
            raise ValueError(f"demonstrations: folder {directory} does not exist")
        for seg in iter_segments(directory, success=True):
            n = seg["end"] - seg["start"]
            starts = np.arange(0, n, chunk)
            nexts = np.minimum(starts + chunk, n - 1)  # the last chunk's h' is never read (d = 1)
            hold = np.r_[np.zeros(6), seg["rel_actions"][-1, 6]]
            padded = np.concatenate([seg["rel_actions"], np.tile(hold, (chunk, 1))])
            actions.append(np.stack([padded[s:s + chunk] for s in starts]))
            rewards.append((starts + chunk >= n).astype(np.float32))
            for key in frame_keys:
                obs[key].append(seg[key][starts])
                next_obs[key].append(seg[key][nexts])
            if "lang" in keys:
                lang = np.tile(embed(seg["instruction"]), (len(starts), 1))
                obs["lang"].append(lang)
                next_obs["lang"].append(lang)
    if not actions:
        raise ValueError(f"demonstrations: no successful segments in {list(map(str, directories))}")
    rewards = np.concatenate(rewards)
    return {"obs": {k: np.concatenate(v) for k, v in obs.items()},
            "next_obs": {k: np.concatenate(v) for k, v in next_obs.items()},
            "actions": np.concatenate(actions).astype(np.float32), "rewards": rewards, "dones": rewards.copy()}


def _as_space(policy, obs: dict) -> dict:
    """Recorded images are (H, W, 3); an RL policy on images sees them channel-first (SB3's VecTransposeImage)."""
    out = {}
    for key, value in obs.items():
        shape = policy.observation_space[key].shape
        if value.ndim == 4 and value.shape[1:] != shape and value.shape[1:] == (*shape[1:], shape[0]):
            value = np.transpose(value, (0, 3, 1, 2))
        out[key] = value
    return out


INVERSION_LR = 0.03  # Adam's step on z


def invert_expert(expert, z: th.Tensor, actions: th.Tensor, steps: int, lr: float = INVERSION_LR) -> th.Tensor:
    """z* ~ argmin_z || pi^a(z) - a ||^2 for each row: ``steps`` Adam steps on z from ``z``, through the expert's
    deterministic Euler steps; the expert itself is not changed. Rows are independent (Adam is elementwise and the
    loss a sum over rows), so the result does not depend on how rows are batched."""
    z = z.detach().clone().requires_grad_(True)
    optimizer = th.optim.Adam([z], lr=lr)
    with th.enable_grad():
        for _ in range(steps):
            loss = (expert.act(z, deterministic=True) - actions).pow(2).sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    return z.detach()


@th.no_grad()
def demo_buffers(policy, latents: Callable[[th.Tensor, th.Tensor], th.Tensor], directories: Sequence[str | Path],
                 layouts: dict, layout_sizes: dict, embed: Callable[[str], np.ndarray] | None = None,
                 n_steps: int = 1, gamma: float = 0.99, batch: int = 1024) -> dict:
    """One buffer per loop (the keys of ``layouts``: loop name -> what its view stores), each holding every
    demonstration chunk in that layout, in segment order (so n-step returns of ``n_steps`` run along a segment);
    z = ``latents(h, chunks)``; ``embed``: the env's instruction embedder."""
    data = demo_chunks(directories, int(policy.action_space.shape[0]), list(policy.observation_space.spaces), embed)
    m = len(data["rewards"])
    h_shape = (policy.backbone.n_tokens, policy.backbone.token_dim)
    buffers = {name: latent_buffer(m, h_shape, layout_sizes[name], optimize_memory=False, n_steps=n_steps,
                                   gamma=gamma) for name in layouts}
    infos = [{}]
    for start in range(0, m, batch):
        part = slice(start, start + batch)
        h, next_h = (policy.backbone(policy.obs_to_tensor(_as_space(policy, {k: v[part] for k, v in d.items()}))[0])
                     for d in (data["obs"], data["next_obs"]))
        z = latents(h, th.as_tensor(data["actions"][part]))
        for i in range(h.shape[0]):
            add_transition(buffers, layouts, h[i:i + 1].numpy(), z[i:i + 1].numpy(), data["actions"][part][i:i + 1],
                           data["rewards"][part][i:i + 1], next_h[i:i + 1].numpy(), data["dones"][part][i:i + 1],
                           infos)
    return buffers
