"""What the two arms share (envs/robot.py's Panda, envs/xarm.py's xArm6): the TCP pose reached by IK, joint targets
clipped to the arm's limits and sent as position control, and a two-finger gripper opened or closed by force.

A subclass sets ``p``, ``uid``, ``tcp_link``, ``arm_joints``, ``finger_joints``, ``joint_lower`` / ``joint_upper``,
``_ik_rest`` and ``_ik_limits``, and its motor settings as class attributes.
"""

from __future__ import annotations

import numpy as np


class Arm:
    arm_force: float
    arm_max_velocity: float
    finger_open: float  # per finger (m)
    gripper_open_force: float
    gripper_close_force: float
    finger_max_velocity: float

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        state = self.p.getLinkState(self.uid, self.tcp_link, computeForwardKinematics=True)
        return np.array(state[4]), np.array(self.p.getEulerFromQuaternion(state[5]))

    def _move_to(self, position, euler, gripper) -> None:
        quat = self.p.getQuaternionFromEuler(euler)
        solution = self.p.calculateInverseKinematics(
            self.uid, self.tcp_link, position, quat, restPoses=self._ik_rest, **self._ik_limits
        )
        self._command_arm(np.clip(solution[:len(self.arm_joints)], self.joint_lower, self.joint_upper))
        self.gripper_action = 1 if gripper > 0 else -1
        self._command_gripper(self.gripper_action)

    def _command_arm(self, joints) -> None:
        for j, q in zip(self.arm_joints, joints):
            self.p.setJointMotorControl2(self.uid, j, self.p.POSITION_CONTROL, targetPosition=float(q),
                                         force=self.arm_force, maxVelocity=self.arm_max_velocity)

    def _command_gripper(self, action: int) -> None:
        if action > 0:
            target, force = self.finger_open, self.gripper_open_force
        else:
            target, force = 0.0, self.gripper_close_force
        for j in self.finger_joints:
            self.p.setJointMotorControl2(self.uid, j, self.p.POSITION_CONTROL, targetPosition=target,
                                         force=force, maxVelocity=self.finger_max_velocity)
