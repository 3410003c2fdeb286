"""The CALVIN task oracle: which of the 34 subtasks a change of state achieves.

Reimplements, from its documented behaviour,
``calvin_env/conf/tasks/new_playtable_tasks.yaml`` (identical to
``calvin_models/conf/callbacks/rollout/tasks/new_playtable_tasks.yaml`` in
mees/calvin): which check, with which arguments, defines each task name. The
check functions themselves (``calvin_env/envs/tasks.py``) are envs/oracles.py.

The yaml's ``name: [function, *args]`` table is mirrored by :data:`TASKS`
(``name -> (function, args)``); :data:`CALVIN_TASKS` is its key order, which is
also CALVIN's task-id order. Every check has the signature
``check(start_info, end_info, *args) -> bool`` (see envs/oracles.py).
"""

from __future__ import annotations

import difflib
from typing import Any, Callable, Iterable

from envs.oracles import (
    Info,
    lift_object,
    move_door_rel,
    place_object,
    push_object,
    push_object_into,
    rotate_object,
    stack_objects,
    toggle_light,
    unstack_objects,
)

__all__ = [
    "CALVIN_TASKS",
    "TASKS",
    "completed_tasks",
    "is_task_success",
    "validate_tasks",
]


# ---------------------------------------------------------------------------
# the task table, in new_playtable_tasks.yaml order
# ---------------------------------------------------------------------------

_BLOCKS = ("block_red", "block_blue", "block_pink")


def _build_table() -> dict[str, tuple[Callable[..., bool], tuple]]:
    t: dict[str, tuple[Callable[..., bool], tuple]] = {}
    colours = [b.split("_")[1] for b in _BLOCKS]
    # rotation: right = clockwise seen from above = negative z
    for c, b in zip(colours, _BLOCKS):
        t[f"rotate_{c}_block_right"] = (rotate_object, (b, -60))
        t[f"rotate_{c}_block_left"] = (rotate_object, (b, 60))
    # pushing: right = +x in the world frame
    for c, b in zip(colours, _BLOCKS):
        t[f"push_{c}_block_right"] = (push_object, (b, 0.1, 0))
        t[f"push_{c}_block_left"] = (push_object, (b, -0.1, 0))
    # articulated parts: +q of the slide moves it toward -x (left); +q opens the drawer
    t["move_slider_left"] = (move_door_rel, ("base__slide", 0.15))
    t["move_slider_right"] = (move_door_rel, ("base__slide", -0.15))
    t["open_drawer"] = (move_door_rel, ("base__drawer", 0.12))
    t["close_drawer"] = (move_door_rel, ("base__drawer", -0.12))
    # lifting: the cabinet floor (plank) only needs 3 cm, table top and drawer 5 cm
    for c, b in zip(colours, _BLOCKS):
        t[f"lift_{c}_block_table"] = (lift_object, (b, 0.05, "table", "base_link"))
        t[f"lift_{c}_block_slider"] = (lift_object, (b, 0.03, "table", "plank_link"))
        t[f"lift_{c}_block_drawer"] = (lift_object, (b, 0.05, "table", "drawer_link"))
    # placing
    t["place_in_slider"] = (place_object, ("table", "plank_link"))
    t["place_in_drawer"] = (place_object, ("table", "drawer_link"))
    # stacking (max_vel defaults to 1, as in the yaml)
    t["stack_block"] = (stack_objects, ())
    t["unstack_block"] = (unstack_objects, ())
    # lights
    t["turn_on_lightbulb"] = (toggle_light, ("lightbulb", 0, 1))
    t["turn_off_lightbulb"] = (toggle_light, ("lightbulb", 1, 0))
    t["turn_on_led"] = (toggle_light, ("led", 0, 1))
    t["turn_off_led"] = (toggle_light, ("led", 1, 0))
    # any of the three blocks, from the table top into the drawer
    t["push_into_drawer"] = (push_object_into, (_BLOCKS, "table", "base_link", "table", "drawer_link"))
    return t


#: task name -> (check function, its positional arguments after the two infos).
TASKS: dict[str, tuple[Callable[..., bool], tuple]] = _build_table()

#: The 34 task names; the index of a name is CALVIN's task id.
CALVIN_TASKS: tuple[str, ...] = tuple(TASKS)

assert len(CALVIN_TASKS) == 34


# ---------------------------------------------------------------------------
# public helpers
# ---------------------------------------------------------------------------

def _unknown(name: Any) -> ValueError:
    msg = f"unknown task {name!r}; expected one of envs.CALVIN_TASKS (defined in envs.tasks, 34 names)"
    if isinstance(name, str):
        close = difflib.get_close_matches(name, CALVIN_TASKS, n=1)
        if close:
            msg += f"; did you mean {close[0]!r}?"
    return ValueError(msg)


def validate_tasks(names: str | Iterable[str]) -> tuple[str, ...]:
    """Return ``names`` as a tuple, raising ValueError at the first unknown one.

    A single string is taken as one name, not as a sequence of characters.
    """
    seq = (names,) if isinstance(names, str) else tuple(names)
    for n in seq:
        if n not in TASKS:
            raise _unknown(n)
    return seq


def is_task_success(task: str, start_info: Info, end_info: Info) -> bool:
    """Whether ``task`` is achieved between ``start_info`` and ``end_info``."""
    try:
        fn, args = TASKS[task]
    except (KeyError, TypeError):
        raise _unknown(task) from None
    return bool(fn(start_info, end_info, *args))


def completed_tasks(
    start_info: Info, end_info: Info, tasks: str | Iterable[str] | None = None
) -> set[str]:
    """The subset of ``tasks`` (default: all 34) achieved between the two infos."""
    names = CALVIN_TASKS if tasks is None else validate_tasks(tasks)
    return {n for n in names if is_task_success(n, start_info, end_info)}
