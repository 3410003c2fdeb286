"""Which of the table's fixed parts (``envs.scene.LAYOUT_PARTS``, the ``layout_obs`` option) each CALVIN task's
skill depends on: where it reaches, what it avoids on the way.

Read from the skills themselves (envs/experts/markov/): a drawer task reaches the drawer's handle, a slider task the
sliding door's handle, an LED task the button (the LED is its lamp), a light-bulb task the switch (the bulb is its
lamp). A block task may reach into the drawer or the cabinet behind the sliding door, and its paths keep clear of
the button's base plate and the door's handle, so every block task depends on the drawer, the door and the button;
no block skill reads the switch, the LED or the bulb.

What it is for: ``ReplicaEnv.task_layout_parts(task)``, from which SFT's ``layout_mixing`` (tempo_sb3/demo_dataset.py)
learns that the other parts say nothing about the task. With three training layouts (A, B, C) a policy can tell the
scene from where all six parts stand together and act on that; in D, whose combination of parts no training scene
has, it then reaches for the wrong place (docs/results.md, "The layout as a scene code").
"""

from __future__ import annotations

from envs.scene import LAYOUT_PARTS
from envs.tasks import CALVIN_TASKS

_DRAWER, _DOOR, _BUTTON, _SWITCH, _LED, _BULB = LAYOUT_PARTS
_BLOCK_PARTS = (_DRAWER, _DOOR, _BUTTON)

TASK_LAYOUT_PARTS: dict[str, tuple[str, ...]] = {
    **{task: (_DRAWER,) for task in ("open_drawer", "close_drawer")},
    **{task: (_DOOR,) for task in ("move_slider_left", "move_slider_right")},
    **{task: (_BUTTON, _LED) for task in ("turn_on_led", "turn_off_led")},
    **{task: (_SWITCH, _BULB) for task in ("turn_on_lightbulb", "turn_off_lightbulb")},
}
TASK_LAYOUT_PARTS.update({task: _BLOCK_PARTS for task in CALVIN_TASKS if task not in TASK_LAYOUT_PARTS})


def task_layout_parts(task: str) -> tuple[str, ...]:
    """The layout parts ``task``'s skill depends on (a subset of ``LAYOUT_PARTS``, in its order, as the table holds
    them)."""
    if task not in TASK_LAYOUT_PARTS:
        raise ValueError(f"unknown CALVIN task {task!r}; expected one of {list(CALVIN_TASKS)}")
    return TASK_LAYOUT_PARTS[task]
