"""A UFactory xArm6 with a one-DoF parallel gripper: light visuals, a TCP frame, the Panda's 7-D action interface.

The arm is pybullet_data's ``xarm/xarm6_with_gripper.urdf`` with these changes, written to a generated URDF once:
- every visual mesh becomes a box (the link's collision mesh bounding box): TinyRenderer draws the stock STL meshes
  (up to 80k triangles a link) far slower than boxes;
- the xArm gripper's six-joint four-bar linkage is replaced by two prismatic box fingers on the gripper base,
  coupled 1:1 by a gear constraint (the stock URDF couples its joints with ``<mimic>``, which PyBullet ignores, and
  its closed chain cannot be a URDF tree): one gripper DoF with the real gripper's 85 mm stroke;
- a ``tcp`` link between the finger pads, ``TCP_OFFSET`` along the flange's z axis, and a ``gripper_cam`` link
  beside the gripper base, tilted to look at the space just below the fingertips (a wrist camera's view).

Control is ``envs.robot.Panda``'s: relative actions accumulate on a target TCP pose (0.02 m and 0.05 rad per unit),
the target position is clipped into ``WORKSPACE_LOW/HIGH``, IK on the TCP, joint targets clipped to the joint
limits and sent as position control. Gripper: action[6] > 0 opens, <= 0 closes (the Panda's convention).

TCP orientation: with Euler (pi, 0, yaw) the TCP points straight down and the fingers close along world
(sin yaw, -cos yaw, 0), as for the Panda.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet_data

from envs.arm import Arm
from envs.robot import MAX_REL_ORN, MAX_REL_POS, _box, _fixed_link, _mesh_aabb, wrap_angle
from envs.urdf import write_cached_urdf

__all__ = ["FINGER_OPEN", "FINGER_SIZE", "HOME_JOINTS", "MAX_REL_ORN", "MAX_REL_POS", "ROBOT_OBS_DIM", "TCP_OFFSET",
           "WORKSPACE_HIGH", "WORKSPACE_LOW", "XArm", "light_xarm_urdf"]

N_ARM_JOINTS = 6
ARM_LINKS = ("link_base", "link1", "link2", "link3", "link4", "link5", "link6")
GRIPPER_BASE = "xarm_gripper_base_link"
# Flange-frame geometry of the replacement gripper (m). The stock gripper base spans z -0.009..0.103 from the flange.
GRIPPER_BASE_BOX = ((0.0, 0.0, 0.047), (0.075, 0.102, 0.112))
FINGER_ROOT_Z = 0.103  # the fingers hang from the gripper base's bottom face
FINGER_SIZE = (0.030, 0.010, 0.062)  # along flange x (width), y (thickness, the closing axis), z (length)
TCP_OFFSET = 0.155  # TCP 1 cm above the fingertips (at 0.165), between the pads
FINGER_OPEN = 0.0425  # per finger: an 85 mm gap fully open (the xArm gripper's stroke)
ROBOT_OBS_DIM = 14  # TCP xyz, TCP Euler, gripper width, 6 arm joints, last gripper action
# Home: TCP 0.25 m above the table top, 0.3 m in front of the base, pointing down, fingers closing along world y.
HOME_JOINTS = (0.0, -0.6347, -0.6417, 0.0, 1.2766, 0.0)
ARM_FORCE, ARM_MAX_VELOCITY = 200.0, 2.0  # the Panda's (CALVIN's) motor settings
# The fingers close in ~6 control steps and squeeze with 40 N each; opening needs little force.
GRIPPER_OPEN_FORCE, GRIPPER_CLOSE_FORCE, FINGER_MAX_VELOCITY = 5.0, 40.0, 0.2
# Target TCP positions stay in this box (in the base frame): over the table, the cabinet top and the open drawer.
WORKSPACE_LOW, WORKSPACE_HIGH = np.array((0.15, -0.40, 0.02)), np.array((0.75, 0.40, 0.50))
# Wrist camera: beside the gripper base (flange -x), tilted to look at the space just below the fingertips.
GRIPPER_CAMERA = {"xyz": (-0.05, 0.0, 0.105), "rpy": (0.0, 0.35, 0.0)}

_WHITE, _GREY, _DARK = "0.92 0.92 0.92 1", "0.6 0.6 0.62 1", "0.2 0.2 0.22 1"


def _prismatic_finger(robot: ET.Element, name: str, side: float) -> None:
    """A box finger on the gripper base sliding along the flange's y axis; q = its pad's distance from the centre."""
    link = ET.SubElement(robot, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz="0 0 0")
    ET.SubElement(inertial, "mass", value="0.05")
    ET.SubElement(inertial, "inertia", ixx="1e-5", ixy="0", ixz="0", iyy="1e-5", iyz="0", izz="1e-5")
    width, thickness, length = FINGER_SIZE
    center = (0.0, side * thickness / 2, length / 2)
    _box(link, "visual", center, FINGER_SIZE, _DARK)
    _box(link, "collision", center, FINGER_SIZE)
    joint = ET.SubElement(robot, "joint", name=f"{name}_joint", type="prismatic")
    ET.SubElement(joint, "parent", link=GRIPPER_BASE)
    ET.SubElement(joint, "child", link=name)
    ET.SubElement(joint, "origin", xyz=f"0 0 {FINGER_ROOT_Z}", rpy="0 0 0")
    ET.SubElement(joint, "axis", xyz=f"0 {side:g} 0")
    ET.SubElement(joint, "limit", lower="0", upper=str(FINGER_OPEN), effort="100", velocity="1")


def _light_xarm_urdf_text() -> str:
    root_dir = Path(pybullet_data.getDataPath()) / "xarm"
    robot = ET.parse(root_dir / "xarm6_with_gripper.urdf").getroot()
    for tag in ("gazebo", "transmission", "material"):
        for element in robot.findall(tag):
            robot.remove(element)
    keep = set(ARM_LINKS) | {GRIPPER_BASE, "world"}
    for joint in list(robot.findall("joint")):
        if joint.find("child").get("link") not in keep:
            robot.remove(joint)
    for link in list(robot.findall("link")):
        name = link.get("name")
        if name not in keep:
            robot.remove(link)
            continue
        for visual in link.findall("visual"):
            link.remove(visual)
        if name == GRIPPER_BASE:
            for collision in link.findall("collision"):
                link.remove(collision)
            _box(link, "visual", *GRIPPER_BASE_BOX, _GREY)
            _box(link, "collision", *GRIPPER_BASE_BOX)
            continue
        for collision in link.findall("collision"):
            mesh = collision.find("geometry/mesh")
            relative = mesh.get("filename").replace("package://", "")
            if name == "link6":  # its stock collision is the 7.8k-vertex visual STL; use the convex decomposition
                relative = "xarm_description/meshes/xarm6/collision/link6_vhacd.obj"
            mesh_path = root_dir / relative
            mesh.set("filename", str(mesh_path))
            lo, hi = _mesh_aabb(mesh_path)
            _box(link, "visual", (lo + hi) / 2, hi - lo, _WHITE)
    _prismatic_finger(robot, "left_finger", 1.0)
    _prismatic_finger(robot, "right_finger", -1.0)
    _fixed_link(robot, "tcp", GRIPPER_BASE, (0, 0, TCP_OFFSET), (0, 0, 0))
    _fixed_link(robot, "gripper_cam", GRIPPER_BASE, GRIPPER_CAMERA["xyz"], GRIPPER_CAMERA["rpy"])
    return ET.tostring(robot, encoding="unicode")


def light_xarm_urdf() -> Path:
    """Path of the generated xArm URDF, written once per content into the cache folder."""
    return write_cached_urdf(_light_xarm_urdf_text(), "xarm6_light", "robots")


class XArm(Arm):
    """One xArm6 + gripper in a PyBullet client ``bullet``, its base at ``base_position`` facing +x."""

    arm_force, arm_max_velocity = ARM_FORCE, ARM_MAX_VELOCITY
    finger_open, finger_max_velocity = FINGER_OPEN, FINGER_MAX_VELOCITY
    gripper_open_force, gripper_close_force = GRIPPER_OPEN_FORCE, GRIPPER_CLOSE_FORCE

    def __init__(self, bullet, base_position=(0.0, 0.0, 0.0)):
        self.p = bullet
        self.base_position = np.asarray(base_position, dtype=float)
        self.uid = bullet.loadURDF(str(light_xarm_urdf()), tuple(base_position), (0, 0, 0, 1), useFixedBase=True)
        names = {bullet.getJointInfo(self.uid, j)[12].decode(): j for j in range(bullet.getNumJoints(self.uid))}
        self.arm_joints = [names[f"link{i}"] for i in range(1, N_ARM_JOINTS + 1)]
        self.finger_joints = [names["left_finger"], names["right_finger"]]
        self.tcp_link, self.camera_link = names["tcp"], names["gripper_cam"]
        self.movable_joints = [
            j for j in range(bullet.getNumJoints(self.uid)) if bullet.getJointInfo(self.uid, j)[2] != bullet.JOINT_FIXED
        ]
        info = [bullet.getJointInfo(self.uid, j) for j in self.arm_joints]
        self.joint_lower = np.array([i[8] for i in info])
        self.joint_upper = np.array([i[9] for i in info])
        for j in self.arm_joints:  # the URDF's damping / friction 1.0 would fight the position motors
            bullet.changeDynamics(self.uid, j, jointDamping=0.0, linearDamping=0.0, angularDamping=0.0)
            bullet.setJointMotorControl2(self.uid, j, bullet.VELOCITY_CONTROL, force=0.0)
        for finger in self.finger_joints:
            bullet.changeDynamics(self.uid, finger, lateralFriction=1.2, spinningFriction=0.05,
                                  contactStiffness=3e4, contactDamping=1e3)
        gear = bullet.createConstraint(self.uid, self.finger_joints[0], self.uid, self.finger_joints[1],
                                       bullet.JOINT_GEAR, (1, 0, 0), (0, 0, 0), (0, 0, 0))
        bullet.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50)
        n = len(self.movable_joints)
        self._ik_rest = list(HOME_JOINTS) + [FINGER_OPEN] * (n - N_ARM_JOINTS)
        lower = list(self.joint_lower) + [0.0] * (n - N_ARM_JOINTS)
        upper = list(self.joint_upper) + [FINGER_OPEN] * (n - N_ARM_JOINTS)
        self._ik_limits = dict(lowerLimits=lower, upperLimits=upper,
                               jointRanges=[u - lo for lo, u in zip(lower, upper)])
        self.target_pos = np.zeros(3)
        self.target_orn = np.zeros(3)
        self.gripper_action = 1

    # --- state -------------------------------------------------------------------------------------------------
    def reset(self, joints=HOME_JOINTS, gripper_width: float = 2 * FINGER_OPEN, gripper_action: int = 1) -> None:
        """Set the arm joints and the finger gap; the target pose becomes the TCP pose."""
        for j, q in zip(self.arm_joints, joints):
            self.p.resetJointState(self.uid, j, float(q))
        for j in self.finger_joints:
            self.p.resetJointState(self.uid, j, float(gripper_width) / 2)
        self.gripper_action = 1 if gripper_action > 0 else -1
        self._command_gripper(self.gripper_action)
        self.target_pos, self.target_orn = self.tcp_pose()
        self._command_arm(list(joints))

    def gripper_width(self) -> float:
        """The gap between the finger pads (m; 0.085 fully open)."""
        return float(sum(s[0] for s in self.p.getJointStates(self.uid, self.finger_joints)))

    def observation(self) -> np.ndarray:
        """robot_obs (14): TCP xyz, TCP Euler, gripper width, 6 arm joints, last gripper action (+1 open, -1 close)."""
        pos, orn = self.tcp_pose()
        q = [s[0] for s in self.p.getJointStates(self.uid, self.arm_joints + self.finger_joints)]
        arm, width = q[:N_ARM_JOINTS], q[N_ARM_JOINTS] + q[N_ARM_JOINTS + 1]
        return np.concatenate([pos, orn, [width], arm, [self.gripper_action]])

    # --- control -----------------------------------------------------------------------------------------------
    def apply_relative_action(self, action: np.ndarray) -> None:
        """Accumulate on the target pose (0.02 m, 0.05 rad per unit; the position clipped into the workspace)."""
        low, high = self.base_position + WORKSPACE_LOW, self.base_position + WORKSPACE_HIGH
        self.target_pos = np.clip(self.target_pos + action[:3] * MAX_REL_POS, low, high)
        self.target_orn = wrap_angle(self.target_orn + action[3:6] * MAX_REL_ORN)
        self._move_to(self.target_pos, self.target_orn, action[6])

    # --- camera ------------------------------------------------------------------------------------------------
    def gripper_camera_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eye, target, up) of the wrist camera: it looks along its link's z axis (toward the fingertips), the image
        up along the link's -x (away from the gripper)."""
        state = self.p.getLinkState(self.uid, self.camera_link, computeForwardKinematics=True)
        rot = np.array(self.p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        eye = np.array(state[4])
        return eye, eye + rot[:, 2], -rot[:, 0]
