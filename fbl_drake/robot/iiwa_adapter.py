"""Drake's iiwa LCM protocol in torque-only mode, for any seven-joint arm."""

from __future__ import annotations

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status

from fbl_drake.robot.robot_adapter import (
    MessageRefused,
    RobotAdapter,
    RobotStatus,
    checked_vector,
)


class IiwaTorqueAdapter(RobotAdapter):
    """``lcmt_iiwa_status`` -> x = (q, q'); u -> ``lcmt_iiwa_command`` with torques only.

    The fields are those Drake's ``IiwaStatusReceiver`` reads (``joint_position_measured``,
    ``joint_velocity_estimated``, ``joint_torque_measured``) and ``IiwaCommandSender``
    writes in ``IiwaControlMode.kTorqueOnly`` (``num_joints`` 0, ``num_torques`` n); those
    blocks carry C++ message values that Python cannot read, so the adapter maps the fields
    of the Python LCM types itself. ``utime`` is the robot's clock in microseconds; a
    command carries the ``utime`` of the status it answers.

    Args:
        num_joints: joints of the arm (7 for the iiwa, and Baxter's arm here).
    """

    def __init__(self, num_joints: int = 7):
        self.num_joints = int(num_joints)
        self.num_states = 2 * self.num_joints
        self.num_inputs = self.num_joints

    def decode_status(self, data: bytes) -> RobotStatus:
        message = lcmt_iiwa_status.decode(data)
        n = self.num_joints
        if message.num_joints != n:
            raise MessageRefused(f"status num_joints is {message.num_joints}, expected {n}", "size")
        q = checked_vector("status joint_position_measured", message.joint_position_measured, n)
        v = checked_vector("status joint_velocity_estimated", message.joint_velocity_estimated, n)
        torque = checked_vector("status joint_torque_measured", message.joint_torque_measured, n)
        return RobotStatus(time=message.utime * 1e-6, x=np.concatenate([q, v]), torque=torque)

    def encode_command(self, time: float, u: np.ndarray) -> bytes:
        message = lcmt_iiwa_command()
        message.utime = int(round(time * 1e6))
        message.num_joints = 0
        message.joint_position = []
        message.num_torques = self.num_joints
        message.joint_torque = np.asarray(u, float).tolist()
        return message.encode()
