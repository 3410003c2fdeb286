"""Vision-language backbones VL (eq. 2): observation + instruction -> h, a short sequence of semantic tokens.

Two backbones with one interface (``forward(obs) -> (B, n_tokens, token_dim)``, ``n_tokens``, ``token_dim``,
``set_normalization``):

- ``RGBBackbone``: a small CNN per camera (``rgb_static``, ``rgb_gripper``), a proprioception token from
  ``robot_obs`` and a language token from ``lang`` (the frozen sentence embedding the env provides), fused by a
  transformer encoder layer. FLOWER's backbone is a 1B VLM; this one keeps its shape (tokens in, tokens out) at a
  size that trains on 2 CPU cores.
- ``StateBackbone``: the same, with ``robot_obs`` and ``scene_obs`` in place of the cameras, for fast CPU runs.
  An observation with ``layout_obs`` (where the table's fixed parts stand, the replica's ``layout_obs`` option) has
  it in the state too; ``egocentric=True`` reads every block and part relative to the TCP (a hand 3 cm left of the
  drawer handle looks the same in every layout), and ``film=True`` lets the instruction scale and shift the state
  MLP's hidden units (FiLM), so that the task conditions the whole state pathway and not one token;
  ``state_layers=N`` gives the state MLP N hidden layers (1 by default; FiLM modulates the first);
  ``instruction_classes=[task, ...]`` reads the instruction through a task-recognition bottleneck
  (``tempo_sb3/vla/instruction.py``), so that a reworded sentence the classifier recognises conditions the state
  pathway as its task's training wording does.

The sentence encoder itself is not part of the backbone: it runs once per instruction (``envs.language``), and the
embedding arrives in the observation. TEMPO keeps the backbone frozen and in eval mode.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from tempo_sb3.vla.instruction import InstructionBottleneck


# Orientation entries (Euler angles) wrap at +-pi (the TCP's roll sits right at pi): they enter as sin and cos.
ROBOT_ANGLES = slice(3, 6)  # TCP Euler, in both arms' robot_obs (Panda 15-D, xArm 14-D)
# The observation key of the actions the env executed before this observation, oldest first, (N, 7): an env that
# shows them to the policy (the replica's ``action_history`` option) puts them there.
PREVIOUS_ACTIONS = "previous_actions"
# The observation key of the table's layout: the world xyz of its fixed parts, (3 * parts,) (the replica's
# ``layout_obs`` option, envs/scene.py's LAYOUT_PARTS).
LAYOUT = "layout_obs"
TCP = slice(0, 3)  # the TCP position in robot_obs
# Where CALVIN's 24-D scene_obs holds the blocks' positions: what egocentric=True reads relative to the TCP.
SCENE_POSITION_LAYOUTS = {24: ((6, 9), (12, 15), (18, 21))}

# Where scene_obs holds Euler angles, by its size: CALVIN's 24-D (the three blocks' Euler angles, CALVIN's scene_obs layout) and
# the real-robot replicas' 7-D (drawer opening, object xyz, object Euler; envs/realworld.py).
SCENE_ANGLE_LAYOUTS = {24: ((9, 12), (15, 18), (21, 24)), 7: ((4, 7),)}
IMAGE_KEYS = ("rgb_static", "rgb_gripper")


def _with_sin_cos(x: th.Tensor, angles) -> th.Tensor:
    keep = th.ones(x.shape[-1], dtype=th.bool, device=x.device)
    parts = []
    for block in angles:
        keep[block] = False
        parts += [th.sin(x[..., block]), th.cos(x[..., block])]
    return th.cat([x[..., keep], *parts], dim=-1)


def robot_features(robot_obs: th.Tensor) -> th.Tensor:
    return _with_sin_cos(robot_obs, (ROBOT_ANGLES,))


def scene_angle_layout(scene_dim: int, layout=None) -> tuple[slice, ...]:
    """The Euler-angle slices of a ``scene_dim``-D scene_obs: ``layout`` ((start, stop), ...) or the known one."""
    if layout is None:
        if scene_dim not in SCENE_ANGLE_LAYOUTS:
            raise ValueError(f"no known Euler-angle layout for a {scene_dim}-D scene_obs (known sizes "
                             f"{sorted(SCENE_ANGLE_LAYOUTS)}); pass "
                             "backbone_kwargs={'scene_angles': [[start, stop], ...]}")
        layout = SCENE_ANGLE_LAYOUTS[scene_dim]
    slices = tuple(slice(int(a), int(b)) for a, b in layout)
    if any(not 0 <= s.start < s.stop <= scene_dim for s in slices):
        raise ValueError(f"scene_angles {list(layout)} do not fit a {scene_dim}-D scene_obs")
    return slices


def _require_keys(observation_space: spaces.Space, keys, name: str) -> None:
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(f"{name} needs a Dict observation space, got {observation_space}")
    missing = [k for k in keys if k not in observation_space.spaces]
    if missing:
        raise ValueError(f"{name} needs observation keys {list(keys)}; missing {missing} in "
                         f"{sorted(observation_space.spaces)}")


class Normalizer(nn.Module):
    """Fixed affine normalisation (x - mean) / std, set from the pretraining data and saved with the weights."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))

    def set(self, mean, std) -> None:
        mean, std = th.as_tensor(np.asarray(mean), dtype=th.float32), th.as_tensor(np.asarray(std), dtype=th.float32)
        if mean.shape != self.mean.shape or std.shape != self.std.shape:
            raise ValueError(f"normalisation of size {tuple(self.mean.shape)} got {tuple(mean.shape)}")
        self.mean.copy_(mean)
        self.std.copy_(std.clamp_min(1e-3))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return (x - self.mean) / self.std


class _TokenFusion(nn.Module):
    """Learned type embeddings + one pre-norm transformer encoder layer over the modality tokens."""

    def __init__(self, n_tokens: int, token_dim: int, heads: int, layers: int):
        super().__init__()
        self.type_embedding = nn.Parameter(th.zeros(1, n_tokens, token_dim))
        nn.init.normal_(self.type_embedding, std=0.02)
        self.encoder = nn.ModuleList(
            nn.TransformerEncoderLayer(token_dim, heads, dim_feedforward=2 * token_dim, dropout=0.0,
                                       batch_first=True, norm_first=True)
            for _ in range(layers)
        )

    def forward(self, tokens: th.Tensor) -> th.Tensor:
        tokens = tokens + self.type_embedding
        for layer in self.encoder:
            tokens = layer(tokens)
        return tokens


class StateBackbone(nn.Module):
    """h from (robot_obs, scene_obs, lang): ``state_tokens`` tokens from an MLP on the state, one language token.
    An observation with ``previous_actions`` (``envs.chunk.ActionHistory``) or ``layout_obs`` has them in the MLP's
    input too. ``egocentric``: block positions and the layout's parts relative to the TCP; ``film``: the instruction
    modulates the MLP's first hidden layer (module docstring); ``state_layers``: hidden layers of ``hidden`` units."""

    keys = ("robot_obs", "scene_obs", "lang")

    def __init__(self, observation_space: spaces.Dict, token_dim: int = 64, state_tokens: int = 3, hidden: int = 256,
                 heads: int = 4, layers: int = 1, scene_angles=None, egocentric: bool = False, film: bool = False,
                 state_layers: int = 1, instruction_classes=None):
        super().__init__()
        _require_keys(observation_space, self.keys, type(self).__name__)
        if isinstance(state_layers, bool) or not isinstance(state_layers, int) or state_layers < 1:
            raise ValueError(f"state_layers must be a positive int, got {state_layers!r}")
        self.token_dim, self.n_tokens, self.state_tokens = token_dim, state_tokens + 1, state_tokens
        scene_size = observation_space["scene_obs"].shape[0]
        self.scene_angles = scene_angle_layout(scene_size, scene_angles)
        self.egocentric, self.film = bool(egocentric), bool(film)
        if self.egocentric and scene_size not in SCENE_POSITION_LAYOUTS:
            raise ValueError(f"egocentric=True needs to know where a {scene_size}-D scene_obs holds positions; "
                             f"known sizes {sorted(SCENE_POSITION_LAYOUTS)}")
        self.scene_positions = tuple(slice(a, b) for a, b in SCENE_POSITION_LAYOUTS.get(scene_size, ()))
        robot_dim = observation_space["robot_obs"].shape[0] + 3
        scene_dim = scene_size + sum(s.stop - s.start for s in self.scene_angles)
        self.history = PREVIOUS_ACTIONS in observation_space.spaces
        history_dim = int(np.prod(observation_space[PREVIOUS_ACTIONS].shape)) if self.history else 0
        self.layout = LAYOUT in observation_space.spaces
        layout_dim = observation_space[LAYOUT].shape[0] if self.layout else 0
        if layout_dim % 3:
            raise ValueError(f"{LAYOUT} must hold xyz positions (a multiple of 3 numbers), got {layout_dim}")
        in_dim = robot_dim + scene_dim + history_dim + layout_dim
        self.normalizer = Normalizer(in_dim)
        self.state_in = nn.Linear(in_dim, hidden)
        # the deeper layers (none by default, so that policies saved before the option load as they were)
        self.state_deep = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(state_layers - 1))
        self.state_out = nn.Linear(hidden, state_tokens * token_dim)
        lang_dim = observation_space["lang"].shape[0]
        # None by default, so that policies saved before the option load as they were
        self.instruction_bottleneck = (None if instruction_classes is None
                                       else InstructionBottleneck(lang_dim, instruction_classes))
        self.film_layer = nn.Linear(lang_dim, 2 * hidden) if self.film else None
        if self.film_layer is not None:  # start as the identity modulation: scale 1, shift 0
            nn.init.zeros_(self.film_layer.weight)
            nn.init.zeros_(self.film_layer.bias)
        self.lang_in = nn.Linear(lang_dim, token_dim)
        self.fusion = _TokenFusion(self.n_tokens, token_dim, heads, layers)

    def raw_features(self, obs: dict) -> th.Tensor:
        scene = obs["scene_obs"]
        tcp = obs["robot_obs"][..., TCP]
        if self.egocentric:
            scene = scene.clone()
            for block in self.scene_positions:
                scene[..., block] = scene[..., block] - tcp
        parts = [robot_features(obs["robot_obs"]), _with_sin_cos(scene, self.scene_angles)]
        if self.history:
            parts.append(obs[PREVIOUS_ACTIONS].flatten(1))
        if self.layout:
            layout = obs[LAYOUT].view(*obs[LAYOUT].shape[:-1], -1, 3)
            parts.append((layout - tcp[..., None, :] if self.egocentric else layout).flatten(-2))
        return th.cat(parts, dim=-1)

    def set_normalization(self, mean, std) -> None:
        self.normalizer.set(mean, std)

    def instruction(self, obs: dict) -> th.Tensor:
        """What the backbone reads of the instruction: the embedding, or its bottleneck's prototype mixture."""
        lang = obs["lang"]
        return lang if self.instruction_bottleneck is None else self.instruction_bottleneck(lang)

    def state_hidden(self, obs: dict, instruction: th.Tensor | None = None) -> th.Tensor:
        """The state MLP's last hidden layer, (B, hidden); with FiLM the instruction scales and shifts every unit of
        the first."""
        hidden = nn.functional.gelu(self.state_in(self.normalizer(self.raw_features(obs))))
        if self.film_layer is not None:
            instruction = self.instruction(obs) if instruction is None else instruction
            scale, shift = self.film_layer(instruction).chunk(2, dim=-1)
            hidden = hidden * (1 + scale) + shift
        for layer in self.state_deep:
            hidden = nn.functional.gelu(layer(hidden))
        return hidden

    def forward(self, obs: dict) -> th.Tensor:
        instruction = self.instruction(obs)
        state = self.state_out(self.state_hidden(obs, instruction)).view(-1, self.state_tokens, self.token_dim)
        lang = self.lang_in(instruction)[:, None]
        return self.fusion(th.cat([state, lang], dim=1))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Policies saved before the FiLM option named the state MLP's two layers state_mlp.0 / state_mlp.2.
        for old, new in (("state_mlp.0.", "state_in."), ("state_mlp.2.", "state_out.")):
            for key in [k for k in state_dict if k.startswith(prefix + old)]:
                state_dict[prefix + new + key[len(prefix + old):]] = state_dict.pop(key)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


class CameraEncoder(nn.Module):
    """A small CNN: (B, 3, S, S) in [0, 1] -> (B, grid*grid, token_dim), one token per cell of a grid x grid pool."""

    def __init__(self, token_dim: int, channels=(32, 64, 64), grid: int = 2):
        super().__init__()
        layers, c_in = [], 3
        for c_out, kernel in zip(channels, (5, 3, 3)):
            layers += [nn.Conv2d(c_in, c_out, kernel, stride=2, padding=kernel // 2), nn.GroupNorm(8, c_out),
                       nn.GELU()]
            c_in = c_out
        self.conv = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(grid))
        self.to_token = nn.Linear(c_in, token_dim)

    def forward(self, image: th.Tensor) -> th.Tensor:
        return self.to_token(self.conv(image).flatten(2).transpose(1, 2))


class RGBBackbone(nn.Module):
    """h from (rgb_static, rgb_gripper, robot_obs, lang): grid^2 tokens per camera, a proprio and a language token."""

    keys = (*IMAGE_KEYS, "robot_obs", "lang")

    def __init__(self, observation_space: spaces.Dict, token_dim: int = 64, grid: int = 2, heads: int = 4,
                 layers: int = 1, channels=(32, 64, 64)):
        super().__init__()
        _require_keys(observation_space, self.keys, type(self).__name__)
        self.token_dim, self.n_tokens = token_dim, 2 * grid * grid + 2
        self.channels_first = {}
        for key in IMAGE_KEYS:
            shape = observation_space[key].shape
            if len(shape) != 3 or 3 not in (shape[0], shape[-1]):
                raise ValueError(f"{key} must be an RGB image space (H, W, 3) or (3, H, W), got shape {shape}")
            self.channels_first[key] = shape[0] == 3 and shape[-1] != 3
        self.cameras = nn.ModuleDict({key: CameraEncoder(token_dim, channels, grid) for key in IMAGE_KEYS})
        robot_dim = observation_space["robot_obs"].shape[0] + 3
        self.normalizer = Normalizer(robot_dim)
        self.robot_in = nn.Sequential(nn.Linear(robot_dim, token_dim), nn.GELU(), nn.Linear(token_dim, token_dim))
        self.lang_in = nn.Linear(observation_space["lang"].shape[0], token_dim)
        self.fusion = _TokenFusion(self.n_tokens, token_dim, heads, layers)

    def raw_features(self, obs: dict) -> th.Tensor:
        return robot_features(obs["robot_obs"])

    def set_normalization(self, mean, std) -> None:
        self.normalizer.set(mean, std)

    def image(self, obs: dict, key: str) -> th.Tensor:
        x = obs[key].float() / 255.0
        return x if self.channels_first[key] else x.permute(0, 3, 1, 2)

    def forward(self, obs: dict) -> th.Tensor:
        tokens = [self.cameras[key](self.image(obs, key)) for key in IMAGE_KEYS]
        tokens.append(self.robot_in(self.normalizer(self.raw_features(obs)))[:, None])
        tokens.append(self.lang_in(obs["lang"])[:, None])
        return self.fusion(th.cat(tokens, dim=1))


BACKBONES = {"state": StateBackbone, "rgb": RGBBackbone}
