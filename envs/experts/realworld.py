"""Privileged scripted experts for the two real-world replicas (envs/realworld.py), and a CLI measuring them.

    python -m envs.experts.realworld --task BlockSlide-v0 CarRetrieval-v0 --trials 100

``RealWorldExpert(env)`` is a policy ``expert(obs) -> action (7,)`` with ``reset()`` (call it after each
``env.reset``); it reads the true state from the env (drawer opening, object pose, the arm's commanded target) and
acts only through the 7-D relative action. Each stage is a generator of actions; each step re-reads the state, so a
perturbed expert (the demonstration recorder's noise injection) corrects itself.

Stages:
1. open the drawer, when its opening is below the task's ``FITS_OPENING`` (``open_drawer="auto"``; "never"
   skips it: the *direct* route that ignores the drawer; "always" runs it every time): top-down grasp of the knob,
   pull it to ``OPEN_TARGET``, let go, rise.
2. BlockSlide: the closed fingers (their broad pads facing the block) come down behind the block's far side and
   push it toward the robot, steering sideways onto the block's centre, until the fingers are past the cabinet's
   front edge and the block has dropped.
   CarRetrieval: top-down grasp of the car's cabin across the car (between its wheels), lift it out of the drawer,
   carry it over the target square, set it down, let go and rise clear.

The primitives are the xArm's own (envs/experts/motion.py's are tuned to the Panda's CALVIN table); ``move`` is
the one closed-loop move: it servos the commanded target toward a goal and ends on the *real* TCP (within a
tolerance), or when the TCP has stopped short of it (blocked, or at the IK's limit) for a few steps.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Callable, Iterator

import numpy as np

from envs.checks import positive_int, require
from envs.experts.motion import ScriptRunner, servo_action
from envs.realworld import (BLOCK_SIZE, CAB_FRONT, CAB_TOP, CAR_CABIN, CAR_REST_Z, FITS_OPENING, KNOB_WIDTH,
                            OPENING_RANGE, TARGET_CENTER, knob_grasp_point)
from envs.robot import wrap_angle
from envs.xarm import FINGER_SIZE

OPEN, CLOSE = 1.0, -1.0
OPEN_DRAWER_MODES = ("auto", "never", "always")
OPEN_TARGET = OPENING_RANGE[1]  # the drawer is pulled to the top of the start range
SAFE_Z = 0.26  # TCP height for moves across the scene: the fingertips 6 cm over the block on the cabinet top
FINGERS_OPENED = 0.06  # finger gap (m) past which the hand has let go
PAD_HALF = FINGER_SIZE[1]  # closed fingers: half their combined thickness along the closing axis
# knob grasp
KNOB_ABOVE, KNOB_DZ = 0.10, 0.002  # approach height over the knob; TCP this far above the knob's centre
OPEN_TOLERANCE = 0.01  # the drawer counts as pulled open this close to the target
PULL_ATTEMPTS = 3
PUSH_ATTEMPTS = 2
# block push
PUSH_CLEARANCE = 0.02  # fingers come down this far behind the block
PUSH_DZ = 0.022  # TCP over the cabinet top while pushing: the fingertips 1.2 cm above it
PUSH_END_X = CAB_FRONT - 0.012  # TCP x at the end of the push: the pads' front face past the front edge
PUSH_SPEED = 0.25  # action units (5 mm a step)
# car
CABIN_DZ = CAR_CABIN[0][2] + 0.004  # TCP above the car's centre when gripping the cabin
CARRY_Z = 0.22
PLACE_CLEARANCE = 0.005  # wheels this far above the table at release
GRASP_ATTEMPTS = 3
STILL = 1e-3  # m a step: a TCP moving less has stopped (``move``)

Actions = Iterator[np.ndarray]


# --- primitives -----------------------------------------------------------------------------------------------------
def down_euler(yaw: float) -> np.ndarray:
    """TCP pointing down; the fingers close along world (sin yaw, -cos yaw)."""
    return np.array([np.pi, 0.0, yaw])


def tcp_position(env) -> np.ndarray:
    return env.robot.tcp_pose()[0]


def move(env, goal, yaw: float, gripper: float, *, tolerance: float = 0.005, speed: float = 1.0,
         max_steps: int = 90, patience: int = 4) -> Actions:
    """Servo the TCP to ``goal`` (a position, or a callable re-read each step) pointing down at ``yaw``. Ends when
    the real TCP is within ``tolerance`` of the goal, after ``max_steps``, or once the commanded target has reached
    the goal and the TCP has not moved for ``patience`` steps (blocked, or as close as the IK gets)."""
    target = goal if callable(goal) else (lambda fixed=np.asarray(goal, dtype=float): fixed)
    euler = down_euler(yaw)
    last, still = tcp_position(env), 0
    for _ in range(max_steps):
        position = np.asarray(target(), dtype=float)
        tcp = tcp_position(env)
        turned = np.all(np.abs(wrap_angle(euler - env.robot.tcp_pose()[1])) < 0.05)
        if np.linalg.norm(position - tcp) < tolerance and turned:
            return
        settled = np.linalg.norm(position - env.robot.target_pos) < 1e-3
        still = still + 1 if settled and np.linalg.norm(tcp - last) < STILL else 0
        if still >= patience:
            return
        last = tcp
        yield servo_action(env, position, euler, gripper, speed)


def hold(env, steps: int, gripper: float, until: Callable[[], bool] | None = None) -> Actions:
    """Keep the commanded pose for ``steps`` steps (or until ``until()``) while the fingers move."""
    for _ in range(steps):
        if until is not None and until():
            return
        yield servo_action(env, env.robot.target_pos, env.robot.target_orn, gripper)


def let_go(env) -> Actions:
    yield from hold(env, 15, OPEN, until=lambda: env.robot.gripper_width() > FINGERS_OPENED)


def rise(env, z: float, yaw: float, gripper: float) -> Actions:
    tcp = tcp_position(env)
    if tcp[2] < z:
        yield from move(env, (tcp[0], tcp[1], z), yaw, gripper, tolerance=0.01)


def near_home_yaw(yaw: float) -> float:
    """Of the equivalent top-down grasp yaws ``yaw`` and ``yaw + pi``, the one nearer the home yaw (0)."""
    options = wrap_angle(np.array([yaw, yaw + np.pi]))
    return float(options[np.argmin(np.abs(options))])


# --- stages ---------------------------------------------------------------------------------------------------------
def open_drawer(env, target: float = OPEN_TARGET) -> Actions:
    """Grasp the knob's stem from above (fingers closing across it, along y), pull on its crossbar to ``target``, let
    go, rise; again from where the drawer is if the knob slipped out of the hand."""
    yaw = 0.0
    for _ in range(PULL_ATTEMPTS):
        if env.cabinet.opening() >= target - OPEN_TOLERANCE:
            return
        knob = knob_grasp_point(env.cabinet.opening())
        yield from rise(env, knob[2] + KNOB_ABOVE, yaw, OPEN)
        yield from move(env, knob + (0, 0, KNOB_ABOVE), yaw, OPEN, tolerance=0.01)
        yield from move(env, lambda: knob_grasp_point(env.cabinet.opening()) + (0, 0, KNOB_DZ), yaw, OPEN)
        yield from hold(env, 12, CLOSE, until=lambda: env.robot.gripper_width() < KNOB_WIDTH + 0.002)

        def pull_goal():  # ahead of the hand by what the drawer still lacks (the fingers' slack to the crossbar too)
            return tcp_position(env) - (max(target - env.cabinet.opening(), 0.0), 0.0, 0.0)

        yield from move(env, pull_goal, yaw, CLOSE, speed=0.5, tolerance=0.003, max_steps=60)
        yield from let_go(env)
        yield from rise(env, knob[2] + KNOB_ABOVE, yaw, OPEN)


def block_half_extent_x(yaw: float) -> float:
    """Half the block's extent along world x at ``yaw`` (a square footprint)."""
    return BLOCK_SIZE[0] / 2 * (abs(np.cos(yaw)) + abs(np.sin(yaw)))


def slide_block(env) -> Actions:
    """Push the block toward the robot (-x) off the cabinet top's front edge into the drawer; again if it is still on
    the cabinet top (a perturbed push may leave it there)."""
    yaw = np.pi / 2  # fingers close along x: the front pad's broad face pushes
    z = CAB_TOP + PUSH_DZ
    for _ in range(PUSH_ATTEMPTS):
        pos, euler = env.cabinet.object_pose()
        if pos[2] < CAB_TOP:  # it has dropped (into the drawer, or off the cabinet)
            return
        behind = pos[0] + block_half_extent_x(euler[2]) + PAD_HALF + PUSH_CLEARANCE
        yield from rise(env, SAFE_Z, yaw, CLOSE)
        yield from move(env, (behind, pos[1], SAFE_Z), yaw, CLOSE, tolerance=0.01)
        yield from move(env, (behind, pos[1], z), yaw, CLOSE)

        def push_goal():
            block = env.cabinet.object_pose()[0]
            tcp = tcp_position(env)
            # Advance a few cm ahead of the TCP, steering toward the block's centre line.
            return np.array((max(PUSH_END_X, tcp[0] - 0.03), block[1] if block[2] > CAB_TOP else tcp[1], z))

        yield from move(env, push_goal, yaw, CLOSE, speed=PUSH_SPEED, tolerance=0.004, max_steps=120,
                        patience=10)
        yield from move(env, (PUSH_END_X, tcp_position(env)[1], z), yaw, CLOSE, speed=PUSH_SPEED, max_steps=20)
        yield from rise(env, z + 0.06, yaw, CLOSE)


def car_grasped(env) -> bool:
    """The fingers are closed on something (not on each other) and the car hangs where the grasp put it."""
    car = env.cabinet.object_pose()[0]
    held_at = tcp_position(env) - (0, 0, CABIN_DZ)
    return bool(env.robot.gripper_width() > 0.02 and np.linalg.norm(car - held_at) < 0.03)


def retrieve_car(env) -> Actions:
    """Lift the car out of the drawer by its cabin, set it down on the target square, let go, rise."""
    for _ in range(GRASP_ATTEMPTS):
        pos, euler = env.cabinet.object_pose()
        yaw = near_home_yaw(euler[2])  # closing across the car: along its y axis
        yield from move(env, (pos[0], pos[1], SAFE_Z), yaw, OPEN, tolerance=0.01)
        yield from move(env, lambda: env.cabinet.object_pose()[0] + (0, 0, CABIN_DZ), yaw, OPEN, tolerance=0.003)
        yield from hold(env, 12, CLOSE, until=lambda: env.robot.gripper_width() < CAR_CABIN[1][1] - 0.001)
        yield from hold(env, 3, CLOSE)
        yield from rise(env, CARRY_Z, yaw, CLOSE)
        if car_grasped(env):
            break
        yield from let_go(env)
    tx, ty = TARGET_CENTER

    def over_target(z: float):
        def goal():  # the TCP goal that puts the HELD car's centre at (tx, ty, z), whatever its offset in the hand
            offset = env.cabinet.object_pose()[0] - tcp_position(env)
            return np.array((tx - offset[0], ty - offset[1], z - offset[2]))
        return goal

    car_z_carry = CARRY_Z - CABIN_DZ
    yield from move(env, over_target(car_z_carry), yaw, CLOSE, tolerance=0.01, max_steps=120)
    yield from move(env, over_target(CAR_REST_Z + PLACE_CLEARANCE), yaw, CLOSE, tolerance=0.003, speed=0.5)
    yield from let_go(env)
    yield from rise(env, SAFE_Z, yaw, OPEN)


STAGES = {"block_slide": slide_block, "car_retrieval": retrieve_car}


class RealWorldExpert(ScriptRunner):
    """``expert(obs) -> action (7,)`` for a ``BlockSlide-v0`` / ``CarRetrieval-v0`` env (wrapped or not).

    ``open_drawer``: "auto" opens the drawer first when its opening is below the task's FITS_OPENING, "never" goes
    straight for the object (the direct route), "always" opens it every time. After ``reset()``, ``opens_drawer``
    says whether this episode's plan opens the drawer. Once the plan has run out, the expert holds its pose.
    """

    def __init__(self, env, open_drawer: str = "auto"):
        if open_drawer not in OPEN_DRAWER_MODES:
            raise ValueError(f"open_drawer={open_drawer!r}: expected one of {list(OPEN_DRAWER_MODES)}")
        self.env, self.open_drawer = env.unwrapped, open_drawer
        self.opens_drawer = False
        self._script, self._gripper = None, OPEN

    def reset(self) -> None:
        env = self.env
        fits = env.cabinet.opening() >= FITS_OPENING[env.task]
        self.opens_drawer = self.open_drawer == "always" or (self.open_drawer == "auto" and not fits)
        self._script = self._plan()
        self._gripper = float(env.robot.gripper_action)

    def _plan(self) -> Actions:
        if self.opens_drawer:
            yield from open_drawer(self.env)
        yield from STAGES[self.env.task](self.env)



def run_episode(env, expert: RealWorldExpert, seed: int | None = None, options: dict | None = None) -> dict:
    """Reset ``env`` (the 7-D env) and run ``expert`` to the episode's end; returns success, steps and the plan."""
    obs, info = env.reset(seed=seed, options=options)
    expert.reset()
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(expert(obs))
        steps += 1
    return dict(success=bool(terminated), steps=steps, start_opening=info["start_opening"],
                opened_drawer=expert.opens_drawer, end_opening=info["drawer_opening"])


# --- command line ---------------------------------------------------------------------------------------------------
def evaluate(env_id: str, trials: int, open_drawer: str = "auto", first_seed: int = 0) -> list[dict]:
    """The expert on ``trials`` episodes seeded first_seed, first_seed + 1, ... (random start openings)."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)

    env = gym.make(env_id, obs_mode="state").unwrapped
    try:
        expert = RealWorldExpert(env, open_drawer=open_drawer)
        return [dict(seed=first_seed + k, **run_episode(env, expert, seed=first_seed + k)) for k in range(trials)]
    finally:
        env.close()


def main(argv=None) -> int:
    from envs import REALWORLD_ENV_IDS, REALWORLD_TASKS

    parser = argparse.ArgumentParser(prog="python -m envs.experts.realworld", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", nargs="+", default=list(REALWORLD_ENV_IDS), choices=REALWORLD_ENV_IDS,
                        metavar="ENV_ID", help=f"env ids among {list(REALWORLD_ENV_IDS)}")
    parser.add_argument("--trials", type=int, default=100, help="episodes per task, seeds first-seed, ...")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--open-drawer", default="auto", choices=OPEN_DRAWER_MODES,
                        help="auto: open it when too narrow; never: the direct route; always")
    args = parser.parse_args(argv)
    require(parser, positive_int, args, "--trials")
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"scripted expert, open_drawer={args.open_drawer}, seeds {args.first_seed}.."
                        f"{args.first_seed + args.trials - 1}")
    # narrow: start opening below the task's FITS_OPENING (the expert opens the drawer first); wide: the others
    for column in ("task", "trials", "success", "mean steps", "narrow starts", "success narrow", "success wide",
                   "s/episode"):
        table.add_column(column, justify="left" if column == "task" else "right", no_wrap=column == "task")
    failures = []
    for env_id in args.task:
        started = time.perf_counter()
        results = evaluate(env_id, args.trials, args.open_drawer, args.first_seed)
        seconds = (time.perf_counter() - started) / len(results)
        fits = FITS_OPENING[dict(zip(REALWORLD_ENV_IDS, REALWORLD_TASKS))[env_id]]
        narrow = [r for r in results if r["start_opening"] < fits]
        wide = [r for r in results if r["start_opening"] >= fits]
        successes = [r for r in results if r["success"]]

        def rate(rows):
            return f"{100 * np.mean([r['success'] for r in rows]):.0f}% ({len(rows)})" if rows else "-"

        table.add_row(env_id, str(len(results)), f"{100 * len(successes) / len(results):.0f}%",
                      f"{np.mean([r['steps'] for r in successes]):.0f}" if successes else "-",
                      str(len(narrow)), rate(narrow), rate(wide), f"{seconds:.2f}")
        failures += [f"{env_id} seed {r['seed']}: start opening {r['start_opening']:.3f} m, drawer opened "
                     f"{r['opened_drawer']}, end opening {r['end_opening']:.3f} m" for r in results if not r["success"]]
    console = Console()
    console.width = max(console.width, 100)  # the table's 8 columns (a pipe reports 80)
    console.print(table)
    for line in failures:
        console.print(f"failed: {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
