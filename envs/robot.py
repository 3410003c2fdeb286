"""The Franka Panda of CALVIN's play table: light visuals, a TCP frame, CALVIN's IK and 7-D action interface.

The arm is pybullet_data's ``franka_panda/panda.urdf`` with three changes, written to a generated URDF once:
- every visual mesh becomes a box (the collision mesh's bounding box): TinyRenderer draws the stock meshes in
  ~30 ms an image, boxes in ~3-5 ms;
- the fingers become box fingers reaching down to a ``tcp`` link 0.14 m along the hand's z axis, like CALVIN's
  ``panda_longer_finger.urdf``; at CALVIN's home joints the TCP pose then equals CALVIN's home TCP pose;
- a ``gripper_cam`` link fixed to the hand, as in CALVIN's robot config.

Control follows ``calvin_env/robot/robot.py``: a relative action (0.02 m and 0.05 rad per unit) moves a target pose,
IK with null-space limits on the TCP, joint targets clipped and sent as position control. What the action is added
to, ``action_reference``:
- ``"target"`` (CALVIN's default, ``use_target_pose=True``): the commanded target, which integrates the actions and
  which ``robot_obs`` does not hold;
- ``"tcp"`` (CALVIN's ``use_target_pose=False``): the measured TCP, the pose in ``robot_obs``; the next target is
  then a function of the observation and the action alone;
- ``"clamped"`` (TACO-RL's ``RLRobot``): the commanded target, clamped to one step (0.02 m, 0.05 rad per axis)
  around the measured TCP, so that the hidden part of the state is at most one step.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet_data

from envs.arm import Arm
from envs.urdf import write_cached_urdf

BASE_POSITION = (-0.34, -0.46, 0.24)
HOME_JOINTS = (-1.21779206, 1.03987646, 2.11978261, -2.34205014, -0.87015947, 1.64119353, 0.55344866)
JOINT_LOWER = np.array((-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973))
JOINT_UPPER = np.array((2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973))
TCP_OFFSET = 0.14  # metres along the hand's z axis (CALVIN's longer fingers)
MAX_REL_POS = 0.02  # metres per unit of relative action
MAX_REL_ORN = 0.05  # radians per unit of relative action
FINGER_OPEN = 0.04
ARM_FORCE, ARM_MAX_VELOCITY = 200.0, 2.0
GRIPPER_OPEN_FORCE, GRIPPER_CLOSE_FORCE, FINGER_MAX_VELOCITY = 2.0, 200.0, 1.0
# The target TCP position stays inside this box over the table, cabinet and open drawer. CALVIN sets no bound; an
# unbounded target drifts out of reach under random actions and the arm then flails (an extension, documented).
WORKSPACE_LOW, WORKSPACE_HIGH = np.array((-0.45, -0.42, 0.30)), np.array((0.45, 0.20, 0.80))
ACTION_REFERENCES = ("target", "tcp", "clamped")
GRIPPER_CAMERA = {"xyz": (-0.1, 0.0, 0.0), "rpy": (1.3, 0.0, -1.57)}

_WHITE, _GREY = "0.92 0.92 0.92 1", "0.25 0.25 0.27 1"
_FINGER_SIZE = (0.02, 0.012, 0.095)  # width, thickness, length (m): pads end just past the TCP


def _mesh_aabb(path: Path) -> tuple[np.ndarray, np.ndarray]:
    vertices = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    v = np.asarray(vertices, dtype=float)
    return v.min(axis=0), v.max(axis=0)


def _box(parent: ET.Element, tag: str, center, size, rgba: str | None = None) -> None:
    el = ET.SubElement(parent, tag)
    ET.SubElement(el, "origin", xyz=" ".join(f"{c:.5f}" for c in center), rpy="0 0 0")
    geometry = ET.SubElement(el, "geometry")
    ET.SubElement(geometry, "box", size=" ".join(f"{s:.5f}" for s in size))
    if rgba is not None:
        ET.SubElement(ET.SubElement(el, "material", name=f"c{rgba.replace(' ', '_')}"), "color", rgba=rgba)


def _fixed_link(robot: ET.Element, name: str, parent: str, xyz, rpy) -> None:
    link = ET.SubElement(robot, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "mass", value="0.0")
    ET.SubElement(inertial, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
    joint = ET.SubElement(robot, "joint", name=f"{name}_joint", type="fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=name)
    ET.SubElement(joint, "origin", xyz=" ".join(map(str, xyz)), rpy=" ".join(map(str, rpy)))


def _light_panda_urdf_text() -> str:
    root_dir = Path(pybullet_data.getDataPath()) / "franka_panda"
    robot = ET.parse(root_dir / "panda.urdf").getroot()
    for joint in robot.findall("joint"):
        if joint.get("name") == "panda_grasptarget_hand":
            robot.remove(joint)
    for link in list(robot.findall("link")):
        name = link.get("name")
        if name == "panda_grasptarget":
            robot.remove(link)
            continue
        for visual in link.findall("visual"):
            link.remove(visual)
        if name in ("panda_leftfinger", "panda_rightfinger"):
            for collision in link.findall("collision"):
                link.remove(collision)
            side = 1.0 if name == "panda_leftfinger" else -1.0
            width, thickness, length = _FINGER_SIZE
            center = (0.0, side * thickness / 2, length / 2)
            _box(link, "visual", center, _FINGER_SIZE, _GREY)
            _box(link, "collision", center, _FINGER_SIZE)
            continue
        for collision in link.findall("collision"):
            mesh = collision.find("geometry/mesh")
            if mesh is None:
                continue
            mesh_path = root_dir / mesh.get("filename").replace("package://", "")
            mesh.set("filename", str(mesh_path))
            lo, hi = _mesh_aabb(mesh_path)
            _box(link, "visual", (lo + hi) / 2, hi - lo, _GREY if name == "panda_hand" else _WHITE)
    _fixed_link(robot, "tcp", "panda_hand", (0, 0, TCP_OFFSET), (0, 0, 0))
    _fixed_link(robot, "gripper_cam", "panda_hand", GRIPPER_CAMERA["xyz"], GRIPPER_CAMERA["rpy"])
    return ET.tostring(robot, encoding="unicode")


def light_panda_urdf() -> Path:
    """Path of the generated Panda URDF, written once per content into the cache folder."""
    return write_cached_urdf(_light_panda_urdf_text(), "panda_light", "robots")


def wrap_angle(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


class Panda(Arm):
    """One Panda in a PyBullet client ``bullet`` (a ``pybullet_utils.bullet_client.BulletClient``)."""

    arm_force, arm_max_velocity = ARM_FORCE, ARM_MAX_VELOCITY
    finger_open, finger_max_velocity = FINGER_OPEN, FINGER_MAX_VELOCITY
    gripper_open_force, gripper_close_force = GRIPPER_OPEN_FORCE, GRIPPER_CLOSE_FORCE

    joint_lower, joint_upper = JOINT_LOWER, JOINT_UPPER

    def __init__(self, bullet, base_position=BASE_POSITION, action_reference: str = "target"):
        if action_reference not in ACTION_REFERENCES:
            raise ValueError(f"action_reference={action_reference!r}: expected one of {list(ACTION_REFERENCES)}")
        self.p, self.action_reference = bullet, action_reference
        self.uid = bullet.loadURDF(
            str(light_panda_urdf()), base_position, (0, 0, 0, 1), useFixedBase=True
        )
        names = {bullet.getJointInfo(self.uid, j)[12].decode(): j for j in range(bullet.getNumJoints(self.uid))}
        self.arm_joints = [names[f"panda_link{i}"] for i in range(1, 8)]
        self.finger_joints = [names["panda_leftfinger"], names["panda_rightfinger"]]
        self.tcp_link, self.camera_link = names["tcp"], names["gripper_cam"]
        self.movable_joints = [
            j for j in range(bullet.getNumJoints(self.uid)) if bullet.getJointInfo(self.uid, j)[2] != bullet.JOINT_FIXED
        ]
        for finger in self.finger_joints:
            bullet.changeDynamics(self.uid, finger, lateralFriction=1.0, spinningFriction=0.1,
                                  contactStiffness=3e4, contactDamping=1e3)
        # CALVIN couples the fingers with a gear constraint so that they close symmetrically.
        gear = bullet.createConstraint(self.uid, self.finger_joints[0], self.uid, self.finger_joints[1],
                                       bullet.JOINT_GEAR, (1, 0, 0), (0, 0, 0), (0, 0, 0))
        bullet.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50)
        pedestal = bullet.createVisualShape(bullet.GEOM_CYLINDER, radius=0.13, length=0.24, rgbaColor=(1, 1, 1, 1))
        bullet.createMultiBody(0, -1, pedestal, (base_position[0] - 0.05, base_position[1], base_position[2] - 0.12))
        n = len(self.movable_joints)
        self._ik_rest = list(HOME_JOINTS) + [FINGER_OPEN] * (n - 7)
        self._ik_limits = dict(lowerLimits=[-7.0] * n, upperLimits=[7.0] * n, jointRanges=[7.0] * n)
        self.target_pos = np.zeros(3)
        self.target_orn = np.zeros(3)
        self.gripper_action = 1

    # --- state -------------------------------------------------------------------------------------------------
    def reset(self, robot_obs: np.ndarray | None = None) -> None:
        """Set joints from a CALVIN robot_obs (15) or to the home pose; the target pose becomes the TCP pose."""
        if robot_obs is None:
            joints, width, gripper = HOME_JOINTS, 2 * FINGER_OPEN, 1
        else:
            joints, width, gripper = robot_obs[7:14], robot_obs[6], robot_obs[14]
        for j, q in zip(self.arm_joints, joints):
            self.p.resetJointState(self.uid, j, q)
        for j in self.finger_joints:
            self.p.resetJointState(self.uid, j, float(width) / 2)
        self.gripper_action = 1 if gripper > 0 else -1
        self._command_gripper(self.gripper_action)
        self.target_pos, self.target_orn = self.tcp_pose()
        self._command_arm(list(joints))

    def observation(self) -> np.ndarray:
        """CALVIN's robot_obs: TCP xyz, TCP Euler, gripper width, 7 arm joints, last gripper action."""
        pos, orn = self.tcp_pose()
        q = [s[0] for s in self.p.getJointStates(self.uid, self.arm_joints + self.finger_joints)]
        arm, width = q[:7], q[7] + q[8]
        return np.concatenate([pos, orn, [width], arm, [self.gripper_action]])

    # --- control -----------------------------------------------------------------------------------------------
    def apply_relative_action(self, action: np.ndarray) -> None:
        """CALVIN's rel_actions: move the target pose from ``action_reference`` (module docstring), then IK and gripper."""
        delta_pos, delta_orn = action[:3] * MAX_REL_POS, action[3:6] * MAX_REL_ORN
        if self.action_reference == "target":
            position, euler = self.target_pos + delta_pos, self.target_orn + delta_orn
        else:
            tcp, tcp_euler = self.tcp_pose()
            if self.action_reference == "tcp":
                position, euler = tcp + delta_pos, tcp_euler + delta_orn
            else:
                lead = np.clip(self.target_pos + delta_pos - tcp, -MAX_REL_POS, MAX_REL_POS)
                turn = np.clip(wrap_angle(self.target_orn + delta_orn - tcp_euler), -MAX_REL_ORN, MAX_REL_ORN)
                position, euler = tcp + lead, tcp_euler + turn
        self.target_pos = np.clip(position, WORKSPACE_LOW, WORKSPACE_HIGH)
        self.target_orn = wrap_angle(euler)
        self._move_to(self.target_pos, self.target_orn, action[6])

    def apply_absolute_action(self, position, euler, gripper) -> None:
        self.target_pos = np.clip(np.asarray(position, float), WORKSPACE_LOW, WORKSPACE_HIGH)
        self.target_orn = wrap_angle(np.asarray(euler, float))
        self._move_to(self.target_pos, self.target_orn, gripper)

    # --- camera ------------------------------------------------------------------------------------------------
    def gripper_camera_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eye, target, up) of the wrist camera: it looks along its link's +y with up = -z (CALVIN)."""
        state = self.p.getLinkState(self.uid, self.camera_link, computeForwardKinematics=True)
        rot = np.array(self.p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        eye = np.array(state[4])
        return eye, eye + rot[:, 1], -rot[:, 2]
