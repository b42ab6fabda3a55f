"""Baxter's right arm with y = the hand's position (3 outputs, 7 joints), gamma = 2 each."""

from __future__ import annotations

import numpy as np

from fbl_drake import checks
from fbl_drake.linearization.task_space_linearization import TaskSpaceLinearization
from fbl_drake.plants.arm import ArmFactory
from fbl_drake.plants.arm_effects import ArmEffects
from fbl_drake.plants.arm_plant import ArmFrictionForces, ArmParams, MakeArmModel
from fbl_drake.systems.task_space_linearizing_controller import (
    TASK_SPACE_MAX_CONDITION,
    PostureTask,
    TaskSpaceLinearizingController,
)

#: The frame whose origin is the hand: the last link of models/baxter_right_arm.urdf.
HAND_FRAME = "right_hand"


def MakeHandLinearization(params: ArmParams) -> TaskSpaceLinearization:
    """y = the hand's position, linearized on the rigid-body arm of ``params`` (inertias,
    springs, friction; not the actuator lag), as :func:`MakeArmController` models it."""
    return TaskSpaceLinearization(
        MakeArmModel(params), HAND_FRAME, generalized_forces=ArmFrictionForces(params)
    )


class ArmHandFactory(ArmFactory):
    """The arm of :class:`~fbl_drake.plants.arm.ArmFactory` (its true plant, effects,
    nominal description and X) with y = h(q), the hand's position in the world (m).

    Three outputs and seven inputs: the linearizing law is
    :class:`~fbl_drake.systems.task_space_linearizing_controller.TaskSpaceLinearizingController`,
    u = A^+ (v - b) + (I - A^+ A) tau_0, with b and A from
    :class:`~fbl_drake.linearization.task_space_linearization.TaskSpaceLinearization` of
    the model (nominal: the description; ideal: the true rigid body) and tau_0 a posture
    task toward :attr:`posture_centre` (the elbow-bent pose the arm's square waves are
    centred on), its inertia M + H with H = the input scale less M_ii (d_i dt / 2: the
    wrist's damping stops it within the hold). xi = (x, x', y, y', z, z'); the
    reference's centre is the hand at that posture.

    Args:
        effects, rate_limit, joint_margin, joint_range: as :class:`ArmFactory`.
        posture_stiffness, posture_damping: the posture task's kp (1/s²) and kd (1/s).
            kp = 40: the learned correction is free in A's null space (the one-step loss
            sees y only), and with kp = 10, on 2 rounds of 3,000 rollouts, it let the
            joints drift out of X along the circle until the hand lost it at 8.65 s (on
            the family's 3 x 5,000, kp = 10 tracked better: bench/task_space_variants.py,
            docs/task_space.md).
        max_condition: cond A(x) above which the law floors A's singular values.
    """

    name = "arm-hand"
    relative_degree = (2, 2, 2)
    output_labels = ("x [m]", "y [m]", "z [m]")
    #: All three outputs are a position: the tracking figures add its 3-D path.
    tracking_outputs = (0, 1, 2)
    #: The smallest side of the 3-D path figure's box (m): the circle is 0.3 m across, the
    #: nominal law's path up to 0.35 m above it.
    path_min_span = 0.5

    def __init__(
        self,
        effects: ArmEffects | None = None,
        rate_limit: float = 0.5,
        joint_margin: float = 0.05,
        joint_range: float = 0.5,
        posture_stiffness: float = 40.0,
        posture_damping: float = 2.0 * np.sqrt(40.0),
        max_condition: float = TASK_SPACE_MAX_CONDITION,
    ):
        super().__init__(effects, rate_limit, joint_margin, joint_range)
        self.posture = PostureTask(
            tuple(self.posture_centre),
            checks.non_negative("posture_stiffness", posture_stiffness, unit="1/s²"),
            checks.non_negative("posture_damping", posture_damping, unit="1/s"),
        )
        # The law's hold inertia: the input scale less M_ii, i.e. d_i dt / 2 (dt 0.05 s).
        model = MakeArmModel()
        context = model.CreateDefaultContext()
        model.SetPositions(context, np.asarray(self.posture_centre))
        hold = np.asarray(self.input_scale) - np.diag(model.CalcMassMatrix(context))
        self.hold_inertia = tuple(hold.tolist())
        self.max_condition = checks.greater_than("max_condition", max_condition, 1.0)
        hand = MakeHandLinearization(ArmParams())
        self.reference_centre = tuple(hand.position(np.asarray(self.posture_centre)).tolist())

    def make_controller(self, params: ArmParams) -> TaskSpaceLinearizingController:
        """The task-space law of ``params``' rigid-body model (the actuator lag left out)."""
        return TaskSpaceLinearizingController(
            MakeHandLinearization(params.rigid_body()),
            self.posture,
            self.max_condition,
            hold_inertia=self.hold_inertia,
        )

    def xi_map(self) -> TaskSpaceLinearization:
        """xi(x) of the true arm (its kinematics: the inertial errors do not move the hand)."""
        return MakeHandLinearization(self.true_params().rigid_body())

    def output_map(self, x: np.ndarray) -> np.ndarray:
        """The hand's position (m) at the state (or states) ``x``."""
        x = np.asarray(x, float)
        return self.xi_map().position(x[..., : len(self.posture_centre)])
