"""The Markov expert: each action a function of the current observation and the task.

``MarkovExpert(env)(obs)`` reads ``robot_obs`` and ``scene_obs`` (from ``obs``, or from the env when ``obs`` is None)
and the table's layout (``PlayTable.layout_observation()``, the env's optional ``layout_obs`` key), builds a
``View`` and calls the current task's skill on it. There is no plan, no timer and no state kept between calls: the
same observation gives the same action from any instance (``tests/envs/experts/test_markov.py``). Skills exist for
the tasks in ``SKILLS``; ``envs/experts/policy.py``'s ``ScriptedExpert`` remains the expert for the others.
"""

from __future__ import annotations

import numpy as np

from envs.experts.markov import articulated, blocks, cabinet, pick_place
from envs.experts.markov.view import View

SKILLS = {**articulated.SKILLS, **blocks.SKILLS, **cabinet.SKILLS, **pick_place.SKILLS}


class MarkovExpert:
    """``expert(obs) -> action (7,)`` for the env's current subtask; ``env`` is a CalvinReplica env (wrapped or not)."""

    labels = True  # its action is a function of the frame: the recorder may ask it at frames it did not drive

    def __init__(self, env):
        self.env = env.unwrapped

    def reset(self, prelude: bool = True) -> None:
        """Nothing to plan; checks that the current subtask has a skill. (``prelude`` is the scripted expert's
        option; a Markov skill gets clear of whatever the last subtask left by its own rules.)"""
        self.skill()

    def skill(self):
        task = self.env.task
        if task not in SKILLS:
            raise ValueError(f"no Markov skill for task {task!r}; Markov skills exist for {sorted(SKILLS)}")
        return SKILLS[task]

    def view(self, obs: dict | None = None) -> View:
        env = self.env
        robot_obs = env.robot.observation() if obs is None else obs["robot_obs"]
        scene_obs = env.table.observation() if obs is None else obs["scene_obs"]
        layout = obs["layout_obs"] if obs is not None and "layout_obs" in obs else env.table.layout_observation()
        return View.from_obs(robot_obs, scene_obs, layout, env.cfg)

    def __call__(self, obs: dict | None = None) -> np.ndarray:
        return self.skill()(self.view(obs))
