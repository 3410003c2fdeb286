"""Draw the four scenes side by side (static camera, and the wrist camera below) at evaluation chain 0's start.

    python -m envs.show_scenes --out docs/scenes.png
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import envs  # noqa: E402,F401


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="docs/scenes.png", help="PNG to write")
    parser.add_argument("--chain", type=int, default=0, help="evaluation chain whose start state is shown")
    args = parser.parse_args()
    fig, axes = plt.subplots(2, 4, figsize=(12, 6.4), gridspec_kw={"height_ratios": [200, 84 * 200 / 84]})
    for col, scene in enumerate(envs.SCENE_NAMES):
        env = gym.make(f"CalvinReplica-{scene}-v0", static_resolution=200, gripper_resolution=84)
        obs, info = env.reset(options={"chain": args.chain})
        axes[0, col].imshow(obs["rgb_static"])
        axes[0, col].set_title(f"scene {scene}: rgb_static 200²")
        axes[1, col].imshow(obs["rgb_gripper"])
        axes[1, col].set_title("rgb_gripper 84²")
        env.close()
    for ax in axes.flat:
        ax.axis("off")
    fig.suptitle(f"CalvinReplica start of evaluation chain {args.chain}: \"{info['instruction']}\"")
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
