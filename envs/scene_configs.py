"""CALVIN's four play-table scenes as data (docs/design.md §6; CALVIN's ``conf/scene/calvin_scene_*.yaml``).

Positions are CALVIN's link frames in scaled world metres at q = 0. Colours are the mean RGB of each scene's wood
textures. Spawn ranges are CALVIN's (x per surface; y: table [-0.15, -0.03], sliders [0.05, 0.12]; z = 0.46).
"""

from __future__ import annotations

from dataclasses import dataclass

BLOCK_SIZES = {"small": (0.04, 0.04, 0.04), "middle": (0.056, 0.04, 0.04), "big": (0.08, 0.04, 0.04)}
BLOCK_COLORS = {"red": (1.0, 0.0, 0.0, 1.0), "blue": (0.0, 0.0, 1.0, 1.0), "pink": (1.0, 0.0, 1.0, 1.0)}
BLOCKS = ("red", "blue", "pink")  # scene_obs order in every scene (CALVIN's README and evaluation code assume it)
SPAWN_Y = {"table": (-0.15, -0.03), "slider_left": (0.05, 0.12), "slider_right": (0.05, 0.12)}


@dataclass(frozen=True)
class SceneConfig:
    name: str
    button: tuple[float, float, float]
    switch: tuple[float, float, float]
    led_xy: tuple[float, float]
    bulb_xy: tuple[float, float]
    slide_x: float
    slide_max: float
    drawer_x: float
    plank_x: float
    body_rgb: tuple[int, int, int]
    drawer_rgb: tuple[int, int, int]
    block_sizes: dict  # colour -> "small" | "middle" | "big"
    spawn_x: dict  # surface -> (low, high)

    def compartment_center(self, side: str) -> float:
        """x of a sliding-cabinet compartment: the middle of CALVIN's spawn range for that side."""
        low, high = self.spawn_x[side]
        return (low + high) / 2


SCENES = {
    "A": SceneConfig(
        "A", button=(-0.28, -0.12, 0.46), switch=(0.30, 0.061, 0.495), led_xy=(-0.28, 0.16), bulb_xy=(0.30, 0.132),
        slide_x=-0.10, slide_max=0.28, drawer_x=0.10, plank_x=-0.10,
        body_rgb=(121, 70, 46), drawer_rgb=(135, 98, 82),
        block_sizes={"red": "middle", "blue": "big", "pink": "small"},
        spawn_x={"table": (-0.2, 0.35), "slider_left": (-0.32, -0.16), "slider_right": (-0.05, 0.13)},
    ),
    "B": SceneConfig(
        "B", button=(0.28, -0.12, 0.46), switch=(-0.32, 0.061, 0.495), led_xy=(0.28, 0.16), bulb_xy=(-0.32, 0.136),
        slide_x=0.088, slide_max=0.304, drawer_x=0.18, plank_x=0.08,
        body_rgb=(244, 196, 140), drawer_rgb=(223, 188, 148),
        block_sizes={"red": "small", "blue": "big", "pink": "middle"},
        spawn_x={"table": (-0.35, 0.15), "slider_left": (-0.12, 0.06), "slider_right": (0.15, 0.33)},
    ),
    "C": SceneConfig(
        "C", button=(-0.12, -0.12, 0.46), switch=(-0.32, 0.061, 0.495), led_xy=(-0.12, 0.16), bulb_xy=(-0.32, 0.132),
        slide_x=0.06, slide_max=0.24, drawer_x=0.10, plank_x=0.08,
        body_rgb=(159, 108, 64), drawer_rgb=(135, 98, 82),
        block_sizes={"red": "big", "blue": "small", "pink": "middle"},
        spawn_x={"table": (0.0, 0.35), "slider_left": (-0.12, 0.06), "slider_right": (0.15, 0.30)},
    ),
    "D": SceneConfig(
        "D", button=(-0.12, -0.12, 0.46), switch=(0.30, 0.061, 0.495), led_xy=(-0.12, 0.16), bulb_xy=(0.30, 0.132),
        slide_x=-0.10, slide_max=0.28, drawer_x=0.18, plank_x=-0.10,
        body_rgb=(156, 117, 78), drawer_rgb=(161, 133, 105),
        block_sizes={"red": "middle", "blue": "small", "pink": "big"},
        spawn_x={"table": (0.0, 0.35), "slider_left": (-0.32, -0.16), "slider_right": (-0.05, 0.13)},
    ),
}


def scene_config(name: str) -> SceneConfig:
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; expected one of {sorted(SCENES)}")
    return SCENES[name]
