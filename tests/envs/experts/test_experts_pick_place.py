"""The grasping experts (envs/experts/pick_place.py) solve their tasks in every scene.

Per scene: a lift from the table followed, in the same evaluation chain, by stack_block and by place_in_drawer
(the tasks that need a held block never come first); a lift from the drawer and an unstack from set_state start
states (test set-up writes the state; the expert only acts).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BLOCK_Z, find_chain, run_expert, set_scene

from envs.experts.pick_place import stacked_pair
from envs.scene_configs import BLOCKS

SCENES = ("A", "B", "C", "D")


def table_lift(task: str) -> bool:
    return task.startswith("lift_") and task.endswith("_table")


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("second", ["stack_block", "place_in_drawer"])
def test_lift_then_release_in_a_chain(make_env, chains, scene, second):
    env = make_env(scene)
    k = find_chain(chains, table_lift, second)
    env.reset(options={"chain": k})
    for task in chains[k].tasks[:2]:
        assert env.task == task
        ok, steps = run_expert(env)
        assert ok, f"chain {k} scene {scene}: {task} failed ({steps} steps)"
        assert steps <= 150, f"{task} took {steps} steps"
        env.reset()  # continue the chain from the state the expert left


@pytest.mark.parametrize("scene", SCENES)
def test_lift_from_drawer(make_env, scene):
    env = make_env(scene)
    color = BLOCKS[SCENES.index(scene) % 3]
    # Lying in the open drawer's exposed part, turned, near the table top's edge.
    set_scene(env, {color: (env.cfg.drawer_x + 0.06, -0.235, 0.32, 0, 0, np.pi / 2 + 0.3)}, drawer=0.2, settle=40)
    env.start_task(f"lift_{color}_block_drawer")
    ok, steps = run_expert(env)
    assert ok and steps <= 150, (ok, steps)


@pytest.mark.parametrize("scene", SCENES)
def test_unstack(make_env, scene):
    env = make_env(scene)
    lo, hi = env.cfg.spawn_x["table"]
    x = (lo + hi) / 2
    top, bottom = BLOCKS[SCENES.index(scene) % 3], BLOCKS[(SCENES.index(scene) + 1) % 3]
    poses = {bottom: (x, -0.1, BLOCK_Z, 0, 0, 1.4), top: (x + 0.005, -0.095, BLOCK_Z + 0.04 - 1e-5, 0, 0, 1.7)}
    set_scene(env, poses, settle=40)
    assert stacked_pair(env) == (top, bottom)
    env.start_task("unstack_block")
    ok, steps = run_expert(env)
    assert ok and steps <= 150, (ok, steps)
