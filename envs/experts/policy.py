"""The scripted expert as a policy: one skill per subtask, driven through the 7-D relative action interface."""

from __future__ import annotations

from envs.experts import articulated, blocks, cabinet, pick_place
from envs.experts.motion import REFERENCES, ScriptRunner, rise_clear

# What the recorder (``envs.demos``) and ``evaluate.py --policy expert`` run the expert with unless told otherwise:
# policies trained on "tcp" recordings score higher (README, "a TCP-referenced expert"). ``ScriptedExpert`` itself
# keeps "target", the reference its skills were written and tested for (under "tcp" the last push of a block is
# slowed by ``motion.MAX_LEAD``, and the oracle can fire before the fingers are off the block).
RECORDING_REFERENCE = "tcp"

SKILLS = {**articulated.SKILLS, **blocks.SKILLS, **pick_place.SKILLS, **cabinet.SKILLS}
NEEDS_HELD_BLOCK = frozenset({"place_in_slider", "place_in_drawer", "stack_block"})


def with_prelude(env, task: str):
    """CALVIN ends a subtask the moment its oracle fires: often with the fingers still closed on a handle or a block,
    the hand below the table top at the drawer's knob, or open and low beside a block it has just stacked or placed.
    Unless the task needs the held block, the skill is preceded by ``motion.rise_clear``: open the fingers if they
    are closed, back out of the sliding cabinet, rise to ``motion.SAFE_HEIGHT``."""
    if task not in NEEDS_HELD_BLOCK:
        yield from rise_clear(env)
    yield from SKILLS[task](env)


class ScriptedExpert(ScriptRunner):
    """``expert(obs) -> action (7,)`` for the env's current subtask, re-planned at each ``reset()``.

    ``env`` is the 7-D CalvinReplica env (wrapped or not). Once a skill has finished, the expert holds its pose.
    ``reference``: what its actions are computed from, the commanded target (CALVIN's ``use_target_pose``) or the
    measured TCP, which makes them a function of the observation (``envs.experts.motion``; the recorder's default).
    """

    def __init__(self, env, reference: str = "target"):
        if reference not in REFERENCES:
            raise ValueError(f"reference must be one of {list(REFERENCES)}, got {reference!r}")
        self.env, self.reference = env.unwrapped, reference
        self._task, self._script, self._gripper = None, None, 1.0

    def reset(self, prelude: bool = True) -> None:
        """Plan the current subtask; ``prelude=False`` starts the skill itself, from wherever the hand is."""
        self._task = self.env.task
        if self._task not in SKILLS:
            raise ValueError(f"no scripted expert for task {self._task!r}")
        self._script = with_prelude(self.env, self._task) if prelude else SKILLS[self._task](self.env)
        self._gripper = float(self.env.robot.gripper_action)

    def _stale(self) -> bool:  # a new instruction (the env moved on to the chain's next subtask) needs a new script
        return self._script is None or self._task != self.env.task
