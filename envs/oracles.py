"""The CALVIN oracle check functions: whether a change of state meets one kind of task condition.

One job: the nine check kinds of ``calvin_env/envs/tasks.py`` (mees/calvin_env), reimplemented from their
documented behaviour. Which check, with which arguments, defines each of the 34 task names is the table in
envs/tasks.py.

Every check has the signature ``check(start_info, end_info, *args) -> bool``,
where ``start_info`` is the info taken when the subtask began and ``end_info``
the current one. In ``info`` the contacts are already reduced to sets of
``(other_body_uid, other_link_index)`` pairs (CALVIN keeps raw PyBullet contact
points and reads fields 2 and 4 of each, which is the same information).

Fidelity notes. CALVIN compares contacts sometimes as (uid, link) pairs and
sometimes as bare uids; each check below says which, and uses the same one,
since it changes outcomes (e.g. a block held by two fingers is one robot
contact by uid, two by pair). All comparisons are strict where CALVIN's are.
The behaviour follows calvin_env HEAD (797142c); where an older revision of
tasks.py differed, the docstring says so.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "CHECKS",
    "Info",
    "lift_object",
    "move_door_rel",
    "place_object",
    "push_object",
    "push_object_into",
    "rotate_object",
    "stack_objects",
    "toggle_light",
    "unstack_objects",
]

Info = Mapping[str, Any]


# ---------------------------------------------------------------------------
# small accessors
# ---------------------------------------------------------------------------

def _robot_uid(info: Info) -> int:
    return info["robot_info"]["uid"]


def _obj(info: Info, name: str) -> Mapping[str, Any]:
    return info["scene_info"]["movable_objects"][name]


def _pairs(contacts: Iterable) -> set:
    """Contacts as a set of (uid, link) pairs."""
    return {(int(c[0]), int(c[1])) for c in contacts}


def _uids(contacts: Iterable) -> set:
    """Contacts reduced to the set of touched body uids (links dropped)."""
    return {int(c[0]) for c in contacts}


def _fixed_uid(info: Info, body: str) -> int:
    return info["scene_info"]["fixed_objects"][body]["uid"]


def _fixed_link(info: Info, body: str, link: str) -> int:
    return info["scene_info"]["fixed_objects"][body]["links"][link]


# ---------------------------------------------------------------------------
# the check functions (one per kind used by the yaml)
# ---------------------------------------------------------------------------

def rotate_object(
    start_info: Info,
    end_info: Info,
    obj_name: str,
    z_degrees: float,
    x_y_threshold: float = 30,
    z_threshold: float = 180,
    movement_threshold: float = 0.1,
) -> bool:
    """Block turned about z by more than ``z_degrees`` (sign = direction) in place.

    The relative rotation is end * start^-1 of the world orientations, read as
    extrinsic "xyz" Euler angles in degrees. Conditions: the block moved at
    most ``movement_threshold`` m; at the end it touches some body other than
    the robot (by uid, so any robot link counts as the robot); x and y stay
    within +-``x_y_threshold``; z lies strictly in (z_degrees, z_threshold) for
    a positive (left) target, or in (-z_threshold, z_degrees) for a negative
    (right) one.
    """
    s, e = _obj(start_info, obj_name), _obj(end_info, obj_name)
    rel = Rotation.from_quat(np.asarray(e["current_orn"], float)) * Rotation.from_quat(
        np.asarray(s["current_orn"], float)
    ).inv()
    x, y, z = rel.as_euler("xyz", degrees=True)

    moved = np.linalg.norm(np.asarray(e["current_pos"], float) - np.asarray(s["current_pos"], float))
    if moved > movement_threshold:
        return False
    # Held in the air (touching only the robot) does not count.
    if not (_uids(e["contacts"]) - {_robot_uid(start_info)}):
        return False
    if abs(x) >= x_y_threshold or abs(y) >= x_y_threshold:
        return False
    if z_degrees > 0:
        return bool(z_degrees < z < z_threshold)
    return bool(-z_threshold < z < z_degrees)


def push_object(
    start_info: Info, end_info: Info, obj_name: str, x_direction: float, y_direction: float
) -> bool:
    """Block slid by more than ``x_direction`` (or ``y_direction``) metres, signed.

    Exactly one of the two directions is non-zero. The block must be resting on
    something other than the robot at both ends, and keep every such support:
    with S and E the non-robot (uid, link) pairs at start and end, S and E are
    non-empty and S is a subset of E. (An older calvin_env revision compared
    uids only and required S == E.)
    """
    if x_direction * y_direction != 0 or x_direction + y_direction == 0:
        raise ValueError("push_object needs exactly one non-zero direction")
    s, e = _obj(start_info, obj_name), _obj(end_info, obj_name)
    delta = np.asarray(e["current_pos"], float) - np.asarray(s["current_pos"], float)

    robot = _robot_uid(start_info)
    start_support = {c for c in _pairs(s["contacts"]) if c[0] != robot}
    end_support = {c for c in _pairs(e["contacts"]) if c[0] != robot}
    if not start_support or not end_support or not start_support <= end_support:
        return False

    if x_direction > 0:
        return bool(delta[0] > x_direction)
    if x_direction < 0:
        return bool(delta[0] < x_direction)
    if y_direction > 0:
        return bool(delta[1] > y_direction)
    return bool(delta[1] < y_direction)


def move_door_rel(start_info: Info, end_info: Info, joint_name: str, threshold: float) -> bool:
    """Joint (slider or drawer) moved by more than ``threshold``, in its sign's direction.

    Strict: dq > t for t > 0, dq < t for t < 0.
    """
    doors = start_info["scene_info"]["doors"], end_info["scene_info"]["doors"]
    dq = float(doors[1][joint_name]["current_state"]) - float(doors[0][joint_name]["current_state"])
    return bool(0 < threshold < dq or 0 > threshold > dq)


def lift_object(
    start_info: Info,
    end_info: Info,
    obj_name: str,
    z_direction: float,
    surface_body: str | None = None,
    surface_link: str | None = None,
) -> bool:
    """Block picked up from a surface and raised by more than ``z_direction`` m.

    * dz > z_direction (strict);
    * at the end the block touches the robot and nothing else -- by uid, so
      several finger links are fine, but any other body (table, block) fails;
    * at the start it touched the surface: the exact (surface uid, link) pair
      when a link is given, else just the surface uid.

    Whether the robot already touched the block at the start is NOT checked
    (the condition is commented out in calvin_env HEAD; an older revision
    required that it did not).
    """
    if z_direction <= 0:
        raise ValueError("lift_object needs a positive height")
    s, e = _obj(start_info, obj_name), _obj(end_info, obj_name)
    dz = float(e["current_pos"][2]) - float(s["current_pos"][2])
    robot = _robot_uid(start_info)
    end_uids = _uids(e["contacts"])

    on_surface = True
    if surface_body and surface_link is None:
        on_surface = _fixed_uid(start_info, surface_body) in _uids(s["contacts"])
    elif surface_body and surface_link:
        pair = (_fixed_uid(start_info, surface_body), _fixed_link(start_info, surface_body, surface_link))
        on_surface = pair in _pairs(s["contacts"])

    return bool(dz > z_direction and end_uids == {robot} and on_surface)


def place_object(
    start_info: Info, end_info: Info, dest_body: str, dest_link: str | None = None
) -> bool:
    """The block the robot was holding has been released onto ``dest_body``/``dest_link``.

    At the start the robot touches exactly one body (by uid), that body is a
    movable object, and that object touches only the robot (by uid). At the end
    the robot no longer touches it (by uid; the robot may touch other things)
    and the object touches the (dest uid, dest link) pair -- or just the dest
    uid when no link is given. Other end contacts of the object are allowed.
    """
    robot = _robot_uid(start_info)
    held = _uids(start_info["robot_info"]["contacts"])
    if len(held) != 1:
        return False
    (obj_uid,) = held
    if obj_uid in _uids(end_info["robot_info"]["contacts"]):
        return False
    names = [n for n, o in start_info["scene_info"]["movable_objects"].items() if o["uid"] == obj_uid]
    if len(names) != 1:
        return False  # the robot was touching something that is not a block
    name = names[0]

    if _uids(_obj(start_info, name)["contacts"]) != {robot}:
        return False
    end_contacts = _obj(end_info, name)["contacts"]
    dest_uid = _fixed_uid(end_info, dest_body)
    if dest_link is None:
        return dest_uid in _uids(end_contacts)
    return (dest_uid, _fixed_link(end_info, dest_body, dest_link)) in _pairs(end_contacts)


def push_object_into(
    start_info: Info,
    end_info: Info,
    obj_name: str | Iterable[str],
    src_body: str,
    src_link: str,
    dest_body: str,
    dest_link: str,
) -> bool:
    """A block went from resting only on (src, src_link) to touching (dest, dest_link).

    ``obj_name`` may be a list: then any listed block suffices. For one block,
    its start contacts must be exactly {(src uid, src link)} and its end
    contacts must include (dest uid, dest link); both as (uid, link) pairs.

    CALVIN's docstring says the robot may touch the block neither at start nor
    at end, but its check looks for the bare robot uid among (uid, link) pairs,
    so it is always satisfied. The start requirement ("only contact is the
    source") excludes the robot at the start anyway; at the end the robot MAY
    touch the block. That actual behaviour is reproduced here by not testing
    the robot at all.
    """
    if not isinstance(obj_name, str):
        return any(
            push_object_into(start_info, end_info, n, src_body, src_link, dest_body, dest_link)
            for n in obj_name
        )
    src = (_fixed_uid(start_info, src_body), _fixed_link(start_info, src_body, src_link))
    dest = (_fixed_uid(end_info, dest_body), _fixed_link(end_info, dest_body, dest_link))
    start_contacts = _pairs(_obj(start_info, obj_name)["contacts"])
    end_contacts = _pairs(_obj(end_info, obj_name)["contacts"])
    return start_contacts == {src} and dest in end_contacts


def _slow(obj: Mapping[str, Any], max_vel: float) -> bool:
    """Every linear and angular velocity component strictly below ``max_vel`` in size."""
    return bool(
        np.all(np.abs(np.asarray(obj["current_lin_vel"], float)) < max_vel)
        and np.all(np.abs(np.asarray(obj["current_ang_vel"], float)) < max_vel)
    )


def _block_uids(info: Info) -> set:
    return {o["uid"] for o in info["scene_info"]["movable_objects"].values()}


def stack_objects(start_info: Info, end_info: Info, max_vel: float = 1) -> bool:
    """Some block that touched no block at the start now rests on blocks only.

    By uid: start contacts contain no block; end contacts contain a block and
    nothing but blocks (so not the robot, not the table). The block's END
    velocities must all be below ``max_vel`` (it has settled).
    """
    blocks = _block_uids(start_info)
    for name in start_info["scene_info"]["movable_objects"]:
        s_uids = _uids(_obj(start_info, name)["contacts"])
        e_obj = _obj(end_info, name)
        e_uids = _uids(e_obj["contacts"])
        if not (s_uids & blocks) and (e_uids & blocks) and not (e_uids - blocks):
            if _slow(e_obj, max_vel):
                return True
    return False


def unstack_objects(start_info: Info, end_info: Info, max_vel: float = 1) -> bool:
    """Some block that rested on blocks only at the start now touches no block.

    By uid: start contacts contain a block and nothing but blocks; end contacts
    contain no block. The velocity condition is on the block's START velocities
    (it was a settled stack), all below ``max_vel``.
    """
    blocks = _block_uids(start_info)
    for name in start_info["scene_info"]["movable_objects"]:
        s_obj = _obj(start_info, name)
        s_uids = _uids(s_obj["contacts"])
        e_uids = _uids(_obj(end_info, name)["contacts"])
        if (s_uids & blocks) and not (s_uids - blocks) and not (e_uids & blocks):
            if _slow(s_obj, max_vel):
                return True
    return False


def toggle_light(
    start_info: Info, end_info: Info, light_name: str, start_state: int, end_state: int
) -> bool:
    """The light's logical state was ``start_state`` at the start and is ``end_state`` now."""
    lights = start_info["scene_info"]["lights"], end_info["scene_info"]["lights"]
    return bool(
        lights[0][light_name]["logical_state"] == start_state
        and lights[1][light_name]["logical_state"] == end_state
    )


#: The named check kinds, by name (as the yaml spells them).
CHECKS: dict[str, Callable[..., bool]] = {
    f.__name__: f
    for f in (
        rotate_object,
        push_object,
        move_door_rel,
        lift_object,
        place_object,
        push_object_into,
        stack_objects,
        unstack_objects,
        toggle_light,
    )
}
