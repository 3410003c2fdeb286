"""Simulated replicas of the paper's two real-robot tasks (§IV-D): a 6-DoF arm with a one-DoF gripper, a
third-person and a wrist camera, a cabinet whose one drawer starts too little open more often than not.

    import gymnasium as gym, envs
    env = gym.make("BlockSlide-v0", obs_mode="rgb", action_chunk=10)

- ``BlockSlide-v0`` ("slide the block into the drawer"): a flat block (8 x 8 x 5 cm) lies on the cabinet's top; it
  has to be pushed toward the robot over the top's front edge, where it drops into the drawer. The drawer's open
  mouth in front of the cabinet is (opening - 1.5 cm) long, so below ~0.095 m the block cannot drop in: it bridges
  the gap onto the drawer's front panel and goes over it onto the table, or, near the limit, wedges tilted in the
  gap. The panel's rim is 5 cm below the cabinet top: with a shallower one the block's front edge caught the
  panel's inside face and the push shoved the drawer open (up to 3 cm) until the block fell in. The drawer has to
  be pulled open first.
- ``CarRetrieval-v0`` ("take the toy car out of the drawer and put it on the table"): a toy car (chassis, cabin,
  four wheels) lies in the drawer near its front panel; it has to be lifted out and set down on the marked square
  on the table, and let go. With the drawer open less than ~0.11 m the car's back half (or all of it) is under the
  cabinet's top, and the gripper, which hangs below the top's underside to reach the car's cabin, cannot get to it.
  Again the drawer has to be pulled open first.

The start opening is uniform in ``OPENING_RANGE`` = [0.02, 0.20] m per episode; the direct route works from
``FITS_OPENING`` on (BlockSlide 0.12 m, CarRetrieval 0.13 m: a 2-3 cm margin over where it was measured to work),
so 56% / 61% of the episodes need the drawer opened further first. ``reset(options={"drawer_opening": x})``
forces the start opening. The drawer is pulled open by its knob (a T sticking 7 cm out of its front panel); a
zero-velocity motor (``DRAWER_FRICTION``) keeps it where it is left.

Episodes, actions and observations follow the CALVIN replica (envs/calvin.py):
- reward 1 and ``terminated`` on the control step the task's success predicate first holds, else 0; ``truncated``
  after ``EP_LEN`` = 360 control steps (12 s at 30 Hz, 240 Hz physics).
- actions: the 7-D relative action of envs/xarm.py (as the Panda's): TCP +-0.02 m and +-0.05 rad a unit,
  gripper > 0 open, <= 0 close.
- observations: ``robot_obs`` (14, see ``XArm.observation``: TCP xyz, TCP Euler, gripper width, 6 arm joints,
  last gripper action), ``scene_obs`` (7: drawer opening, then the block's / the car's xyz and Euler), ``lang``
  (the 384-D embedding of the task's one instruction), and with ``obs_mode="rgb"`` ``rgb_static`` (third person)
  and ``rgb_gripper`` (wrist), uint8 HxWx3.
- ``action_chunk=K`` gives the chunk-level env (``envs.chunk.ActionChunkEnv``).

Success predicates (``task_success``): BlockSlide, all 8 corners of the block inside the drawer's volume (inside its
walls, from its floor up to the cabinet top's underside, 5 mm tolerance; see ``drawer_interior``). CarRetrieval,
the car's centre over the target square, upright (its up axis within 25 deg of vertical), at rest (< 2 cm/s)
within 1 cm of its resting height on the table, and not touched by the robot.

World frame = the robot base's frame: x forward, the table top at z = 0, the cabinet's front face at x = 0.45.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.calvin import EP_LEN, _choice, observation, render_static
from envs.language import LANG_DIM, embed_instruction
from envs.replica_env import ReplicaEnv
from envs.sim import RENDER_RESOLUTION, SUBSTEPS, Camera, check_resolution
from envs.urdf import UrdfBuilder
from envs.xarm import HOME_JOINTS, ROBOT_OBS_DIM, XArm

TASKS = ("block_slide", "car_retrieval")  # registered as BlockSlide-v0, CarRetrieval-v0 (envs/__init__.py)
INSTRUCTIONS = {"block_slide": "slide the block into the drawer",
                "car_retrieval": "take the toy car out of the drawer and put it on the table"}
OBS_MODES = ("rgb", "state")
RESET_OPTIONS = ("drawer_opening",)
SCENE_OBS_DIM = 7  # drawer opening, object xyz, object Euler

# --- geometry (m) ---------------------------------------------------------------------------------------------------
CAB_FRONT, CAB_BACK, CAB_HALF_WIDTH = 0.45, 0.71, 0.17  # cabinet footprint; the drawer pulls out along -x
CAB_TOP, SLAB, WALL = 0.13, 0.015, 0.015  # top surface height, top slab and wall thickness
DRAWER_LENGTH, DRAWER_WIDTH = 0.24, 0.30  # outer size of the drawer box
DRAWER_BOTTOM, DRAWER_RIM = 0.005, 0.08  # its underside (clear of the table) and the top of its walls
DRAWER_FLOOR, DRAWER_FRONT, DRAWER_WALL = 0.01, 0.015, 0.01  # floor, front panel, other walls: thickness
DRAWER_MAX = 0.22  # joint travel
# The knob, a T: a stem out of the front panel and a crossbar across its end, which the fingers pull on (a pull on
# the stem alone would rely on the grip's friction).
KNOB_STEM, KNOB_BAR, KNOB_BAR_LENGTH = 0.055, 0.015, 0.07  # stem length, crossbar thickness (x) and length (y)
KNOB_WIDTH, KNOB_HEIGHT, KNOB_Z = 0.02, 0.02, 0.06  # stem width (y), height, centre z
KNOB_GRASP = 0.03  # the fingers close on the stem this far in front of the front panel
OPENING_RANGE = (0.02, 0.20)  # start opening, uniform
# From these start openings on, the direct route works (measured: from 0.10 / 0.11 m; below 0.09 / 0.09 it never
# did); below them the expert opens the drawer first.
FITS_OPENING = {"block_slide": 0.12, "car_retrieval": 0.13}
DRAWER_FRICTION = 20.0  # N: the drawer's zero-velocity motor (it stays where it is left)
BLOCK_SIZE, BLOCK_MASS = (0.08, 0.08, 0.05), 0.25  # a flat block with a square footprint
BLOCK_START_X = (CAB_FRONT + 0.06, CAB_FRONT + 0.11)  # on the cabinet top, 3-8 cm behind its front edge
BLOCK_START_Y, BLOCK_START_YAW = (-0.08, 0.08), (-0.35, 0.35)
# The toy car, in its own frame (x forward): chassis, cabin on top, four wheels; it rests on the wheels.
CAR_CHASSIS = ((0.0, 0.0, 0.0), (0.075, 0.040, 0.018))  # centre, full size
CAR_CABIN = ((0.0, 0.0, 0.019), (0.040, 0.034, 0.020))
CAR_WHEEL_RADIUS, CAR_WHEEL_WIDTH = 0.013, 0.008
CAR_WHEELS = tuple((sx * 0.025, sy * 0.024, -0.006) for sx in (1, -1) for sy in (1, -1))
CAR_REST_Z = 0.006 + CAR_WHEEL_RADIUS  # car centre above its support when it rests on its wheels
CAR_MASS = 0.15
CAR_IN_DRAWER_X = DRAWER_FRONT + 0.01 + 0.0375  # car centre behind the front panel's outer face (drawer frame)
CAR_START_Y, CAR_START_YAW = (-0.08, 0.08), (-0.2, 0.2)
TARGET_CENTER, TARGET_HALF = (0.30, -0.30), 0.07  # the marked square on the table

# Success tolerances
INSIDE_TOLERANCE = 0.005
UPRIGHT_COS = np.cos(np.radians(25))
REST_SPEED, REST_HEIGHT_TOLERANCE = 0.02, 0.01

# Cameras: the third-person view from the robot's right, looking at the cabinet and the target square; the wrist
# camera is the arm's (envs/xarm.py).
STATIC_CAMERA = dict(eye=(0.55, -1.05, 0.75), target=(0.40, -0.05, 0.05), up=(0.0, 0.0, 1.0), fov=42.0, near=0.05,
                     far=3.0)
GRIPPER_CAMERA = dict(fov=75.0, near=0.01, far=2.0)

_WOOD, _BODY, _GREY = (0.72, 0.55, 0.36, 1.0), (0.85, 0.85, 0.80, 1.0), (0.3, 0.3, 0.3, 1.0)
_TABLE, _TARGET = (0.55, 0.45, 0.38, 1.0), (0.1, 0.7, 0.2, 1.0)
_BLOCK, _CAR, _CAR_CABIN = (0.9, 0.1, 0.1, 1.0), (0.1, 0.3, 0.9, 1.0), (0.7, 0.85, 1.0, 1.0)
_WHEEL = (0.1, 0.1, 0.1, 1.0)


def _box_between(lo, hi, rgba):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return ("box", (lo + hi) / 2, hi - lo, rgba)


# --- the scene ------------------------------------------------------------------------------------------------------
def cabinet_urdf() -> UrdfBuilder:
    """Table, cabinet shell and target square (base link), and the drawer (prismatic, +q pulls it toward -x).

    The drawer's frame has the world's axes, its origin on the front panel's outer face (x = CAB_FRONT - q)."""
    y_in = CAB_HALF_WIDTH - WALL
    tx, ty = TARGET_CENTER
    base = [
        _box_between((-0.25, -0.55, -0.03), (0.95, 0.55, 0.0), _TABLE),  # table top (its top face is z = 0)
        _box_between((CAB_FRONT, -CAB_HALF_WIDTH, CAB_TOP - SLAB), (CAB_BACK, CAB_HALF_WIDTH, CAB_TOP), _BODY),
        _box_between((CAB_FRONT, -CAB_HALF_WIDTH, 0.0), (CAB_BACK, -y_in, CAB_TOP - SLAB), _BODY),  # side walls
        _box_between((CAB_FRONT, y_in, 0.0), (CAB_BACK, CAB_HALF_WIDTH, CAB_TOP - SLAB), _BODY),
        _box_between((CAB_BACK - WALL, -y_in, 0.0), (CAB_BACK, y_in, CAB_TOP - SLAB), _BODY),  # back wall
        _box_between((tx - TARGET_HALF, ty - TARGET_HALF, 0.0), (tx + TARGET_HALF, ty + TARGET_HALF, 0.002), _TARGET),
    ]
    urdf = UrdfBuilder("realworld_cabinet")
    urdf.link("base_link", base, visual_only=(5,))
    length, half, lo, hi = DRAWER_LENGTH, DRAWER_WIDTH / 2, DRAWER_BOTTOM, DRAWER_RIM
    urdf.link("drawer_link", [
        _box_between((0.0, -half, lo), (DRAWER_FRONT, half, hi), _WOOD),  # front panel
        _box_between((DRAWER_FRONT, -half, lo), (length, half, lo + DRAWER_FLOOR), _WOOD),  # floor
        _box_between((length - DRAWER_WALL, -half, lo), (length, half, hi), _WOOD),  # back wall
        _box_between((DRAWER_FRONT, -half, lo), (length - DRAWER_WALL, -half + DRAWER_WALL, hi), _WOOD),
        _box_between((DRAWER_FRONT, half - DRAWER_WALL, lo), (length - DRAWER_WALL, half, hi), _WOOD),
        _box_between((-KNOB_STEM, -KNOB_WIDTH / 2, KNOB_Z - KNOB_HEIGHT / 2),
                     (0.0, KNOB_WIDTH / 2, KNOB_Z + KNOB_HEIGHT / 2), _GREY),
        _box_between((-KNOB_STEM - KNOB_BAR, -KNOB_BAR_LENGTH / 2, KNOB_Z - KNOB_HEIGHT / 2),
                     (-KNOB_STEM, KNOB_BAR_LENGTH / 2, KNOB_Z + KNOB_HEIGHT / 2), _GREY),
    ], mass=1.0, inertia=(0.01, 0.01, 0.01))
    urdf.joint("cabinet__drawer", "prismatic", "base_link", "drawer_link", (CAB_FRONT, 0.0, 0.0), axis=(-1, 0, 0),
               limits=(0.0, DRAWER_MAX))
    return urdf


def block_urdf() -> UrdfBuilder:
    urdf = UrdfBuilder("realworld_block")
    x, y, z = BLOCK_SIZE
    inertia = (BLOCK_MASS * (y * y + z * z) / 12, BLOCK_MASS * (x * x + z * z) / 12, BLOCK_MASS * (x * x + y * y) / 12)
    urdf.link("base_link", [("box", (0, 0, 0), BLOCK_SIZE, _BLOCK)], mass=BLOCK_MASS, inertia=inertia)
    return urdf


def car_urdf() -> UrdfBuilder:
    """The toy car: one rigid body, its wheels fixed links (the car slides; a toy car's wheels need not turn)."""
    urdf = UrdfBuilder("realworld_toy_car")
    urdf.link("base_link", [("box", *CAR_CHASSIS, _CAR), ("box", *CAR_CABIN, _CAR_CABIN)], mass=CAR_MASS,
              inertia=(1e-4, 2e-4, 2e-4))
    for k, xyz in enumerate(CAR_WHEELS):
        urdf.link(f"wheel_{k}", [("cylinder", (0, 0, 0), (CAR_WHEEL_RADIUS, CAR_WHEEL_WIDTH), _WHEEL)], mass=0.005,
                  inertia=(1e-6, 1e-6, 1e-6))
        urdf.joint(f"base__wheel_{k}", "fixed", "base_link", f"wheel_{k}", xyz, rpy=(np.pi / 2, 0, 0))
    return urdf


# --- drawer frame ---------------------------------------------------------------------------------------------------
def drawer_interior() -> tuple[np.ndarray, np.ndarray]:
    """The drawer's volume in its own frame (low, high corners): inside its walls, from its floor up to the cabinet
    top's underside (what the closed drawer holds; a block that landed on its side stands above the rim)."""
    half = DRAWER_WIDTH / 2 - DRAWER_WALL
    return (np.array((DRAWER_FRONT, -half, DRAWER_BOTTOM + DRAWER_FLOOR)),
            np.array((DRAWER_LENGTH - DRAWER_WALL, half, CAB_TOP - SLAB)))


def drawer_to_world(opening: float, local) -> np.ndarray:
    """A drawer-frame point in the world at ``opening`` (the frame only translates, by -opening along x)."""
    return np.asarray(local, dtype=float) + (CAB_FRONT - opening, 0.0, 0.0)


def world_to_drawer(opening: float, points) -> np.ndarray:
    return np.asarray(points, dtype=float) - (CAB_FRONT - opening, 0.0, 0.0)


def knob_grasp_point(opening: float) -> np.ndarray:
    """Where on the knob's stem the fingers close, in the world, at ``opening``."""
    return np.array((CAB_FRONT - opening - KNOB_GRASP, 0.0, KNOB_Z))


def box_corners(bullet, uid: int, size) -> np.ndarray:
    """World coordinates of the 8 corners of box body ``uid`` with full extents ``size``."""
    pos, orn = bullet.getBasePositionAndOrientation(uid)
    rot = np.array(bullet.getMatrixFromQuaternion(orn)).reshape(3, 3)
    signs = np.array([(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return np.asarray(pos) + (signs * np.asarray(size) / 2) @ rot.T


class Cabinet:
    """Table, cabinet, drawer, and the task's one movable object, in one PyBullet client."""

    def __init__(self, bullet, task: str):
        self.p, self.task = bullet, task
        self.uid = bullet.loadURDF(str(cabinet_urdf().write()), (0, 0, 0), useFixedBase=True)
        self.drawer_joint = 0
        bullet.setJointMotorControl2(self.uid, self.drawer_joint, bullet.VELOCITY_CONTROL, targetVelocity=0,
                                     force=DRAWER_FRICTION)
        if task == "block_slide":
            self.object = bullet.loadURDF(str(block_urdf().write()), (0, 0, 1))
            bullet.changeDynamics(self.object, -1, lateralFriction=0.5, spinningFriction=0.001)
        else:
            self.object = bullet.loadURDF(str(car_urdf().write()), (0, 0, 1))
            bullet.changeDynamics(self.object, -1, lateralFriction=0.8, spinningFriction=0.001)

    def opening(self) -> float:
        return float(self.p.getJointState(self.uid, self.drawer_joint)[0])

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = self.p.getBasePositionAndOrientation(self.object)
        return np.array(pos), np.array(self.p.getEulerFromQuaternion(orn))

    def observation(self) -> np.ndarray:
        pos, euler = self.object_pose()
        return np.concatenate([[self.opening()], pos, euler])

    def place(self, opening: float, rng: np.random.Generator) -> None:
        """Drawer at ``opening``; the object at a random start pose (on the cabinet top, or in the drawer)."""
        self.p.resetJointState(self.uid, self.drawer_joint, float(opening))
        if self.task == "block_slide":
            pos = (rng.uniform(*BLOCK_START_X), rng.uniform(*BLOCK_START_Y), CAB_TOP + BLOCK_SIZE[2] / 2 + 1e-4)
            yaw = rng.uniform(*BLOCK_START_YAW)
        else:
            local = (CAR_IN_DRAWER_X, rng.uniform(*CAR_START_Y), DRAWER_BOTTOM + DRAWER_FLOOR + CAR_REST_Z + 1e-4)
            pos, yaw = drawer_to_world(opening, local), rng.uniform(*CAR_START_YAW)
        self.p.resetBasePositionAndOrientation(self.object, tuple(pos), self.p.getQuaternionFromEuler((0, 0, yaw)))
        self.p.resetBaseVelocity(self.object, (0, 0, 0), (0, 0, 0))


def task_success(bullet, cabinet: Cabinet, robot_uid: int) -> bool:
    """The task's success predicate (see the module docstring)."""
    if cabinet.task == "block_slide":
        corners = box_corners(bullet, cabinet.object, BLOCK_SIZE)
        local = world_to_drawer(cabinet.opening(), corners)
        low, high = drawer_interior()
        return bool(np.all(local >= low - INSIDE_TOLERANCE) and np.all(local <= high + INSIDE_TOLERANCE))
    pos, orn = bullet.getBasePositionAndOrientation(cabinet.object)
    up = np.array(bullet.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
    speed = np.linalg.norm(bullet.getBaseVelocity(cabinet.object)[0])
    on_target = np.all(np.abs(np.asarray(pos[:2]) - TARGET_CENTER) <= TARGET_HALF)
    resting = abs(pos[2] - CAR_REST_Z) <= REST_HEIGHT_TOLERANCE and speed < REST_SPEED and up[2] >= UPRIGHT_COS
    released = not bullet.getContactPoints(bodyA=cabinet.object, bodyB=robot_uid)
    return bool(on_target and resting and released)


# --- the env --------------------------------------------------------------------------------------------------------
class RealWorldEnv(ReplicaEnv):
    """One of the two tasks (``task`` in TASKS); see the module docstring. Step, render and close: ReplicaEnv's."""

    reset_options, ep_len = RESET_OPTIONS, EP_LEN  # CALVIN's 360 control steps (12 s at 30 Hz)

    def __init__(self, task: str = "block_slide", obs_mode: str = "rgb", static_resolution: int = 64,
                 gripper_resolution: int = 64, render_mode: str | None = None,
                 render_resolution: int = RENDER_RESOLUTION):
        self.task = _choice("task", task, TASKS)
        self.tasks = (self.task,)  # single-task: every step is this task's
        self.obs_mode = _choice("obs_mode", obs_mode, OBS_MODES)
        static_resolution = check_resolution("static_resolution", static_resolution)
        gripper_resolution = check_resolution("gripper_resolution", gripper_resolution)
        self.instruction = INSTRUCTIONS[self.task]
        self.fits_opening = FITS_OPENING[self.task]
        self._lang = embed_instruction(self.instruction)

        self._connect(render_mode, render_resolution, STATIC_CAMERA)
        self.cabinet = Cabinet(self.p, self.task)
        self.robot = XArm(self.p)
        self._base_state = self.p.saveState()
        c = STATIC_CAMERA
        self.static_camera = Camera(self.p, static_resolution, c["fov"], c["near"], c["far"])
        self.gripper_camera = Camera(self.p, gripper_resolution, **GRIPPER_CAMERA)

        obs = {
            "robot_obs": spaces.Box(-np.inf, np.inf, (ROBOT_OBS_DIM,), np.float32),
            "scene_obs": spaces.Box(-np.inf, np.inf, (SCENE_OBS_DIM,), np.float32),
            "lang": spaces.Box(-1.0, 1.0, (LANG_DIM,), np.float32),
        }
        if self.obs_mode == "rgb":
            obs["rgb_static"] = spaces.Box(0, 255, (static_resolution, static_resolution, 3), np.uint8)
            obs["rgb_gripper"] = spaces.Box(0, 255, (gripper_resolution, gripper_resolution, 3), np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        self.start_opening = None
        self._steps = 0
        self._last_success = False

    def training_instructions(self, task: str) -> tuple[str, ...]:
        """A real-robot task has one instruction, in training as in evaluation."""
        if task not in INSTRUCTIONS:
            raise ValueError(f"unknown task {task!r}; expected one of {sorted(INSTRUCTIONS)}")
        return (INSTRUCTIONS[task],)

    # --- gymnasium API -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._check_open()
        opening = self._check_options(options)
        super().reset(seed=seed)
        if opening is None:
            opening = float(self.np_random.uniform(*OPENING_RANGE))
        self.p.restoreState(self._base_state)
        # restoreState keeps contact manifolds of pairs that still overlap; parting the object from everything for
        # one collision pass drops them, so an episode does not depend on the one before it.
        self.p.resetBasePositionAndOrientation(self.cabinet.object, (5.0, 5.0, 5.0), (0, 0, 0, 1))
        self.p.performCollisionDetection()
        self.cabinet.place(opening, self.np_random)
        self.robot.reset(HOME_JOINTS)
        self.p.performCollisionDetection()
        self.start_opening = opening
        self._steps, self._last_success = 0, False
        return self._observation(render=self.obs_mode == "rgb"), self._info()

    # --- internals shared with the chunk env (envs/chunk.py) ---------------------------------------------------
    def control_step(self, action: np.ndarray) -> bool:
        """One 30 Hz step: the relative action, 8 physics substeps, then the success predicate."""
        if self.start_opening is None:
            raise RuntimeError("call reset() before step()")
        self.robot.apply_relative_action(np.clip(action, -1.0, 1.0))
        for _ in range(SUBSTEPS):
            self.p.stepSimulation()
        self._steps += 1
        self._last_success = self.is_success()
        return self._last_success

    def _transition(self, success: bool, render: bool):
        truncated = not success and self._steps >= self.ep_len
        obs = self._observation(render=render)
        return obs, float(success), bool(success), bool(truncated), self._info()

    def is_success(self) -> bool:
        return task_success(self.p, self.cabinet, self.robot.uid)

    def _check_options(self, options) -> float | None:
        x = self._reset_option(options, "drawer_opening")
        if x is None:
            return None
        if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) or not (
                0.0 <= x <= DRAWER_MAX):
            raise ValueError(f"options['drawer_opening']={x!r}: expected a number in [0, {DRAWER_MAX}] (m)")
        return float(x)

    def _info(self) -> dict:
        return {"task": self.task, "instruction": self.instruction, "is_success": self._last_success,
                "steps": self._steps, "start_opening": self.start_opening,
                "start_opening_fits": bool(self.start_opening >= self.fits_opening),
                "drawer_opening": self.cabinet.opening()}

    def render_static(self, camera: Camera | None = None) -> np.ndarray:
        return render_static(camera or self.static_camera, STATIC_CAMERA)

    def _observation(self, render: bool) -> dict:
        return observation(self, self.cabinet, render)


def make_realworld_env(action_chunk: int | None = None, **kwargs) -> gym.Env:
    """Entry point of ``BlockSlide-v0`` / ``CarRetrieval-v0``: the 7-D env, or the chunk env with ``action_chunk``."""
    from envs.chunk import with_action_chunk

    return with_action_chunk(RealWorldEnv(**kwargs), action_chunk)


make_realworld_env.metadata = RealWorldEnv.metadata  # what gym.make reads of an entry point (render modes)
