"""Baxter's right arm as a plant family: y = q (7 joints), gamma = 2 each."""

from __future__ import annotations

import math

import numpy as np

from fbl_drake import checks
from fbl_drake.linearization.xi_map import LinearXiMap
from fbl_drake.plants.arm_effects import ArmEffects
from fbl_drake.plants.arm_plant import (
    JOINTS,
    NUM_JOINTS,
    ArmParams,
    ArmPlant,
    EffortLimits,
    MakeArmController,
    MakeArmModel,
)
from fbl_drake.plants.plant_factory import PlantFactory, StateBox
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController


class ArmFactory(PlantFactory):
    """Plant factory of the paper's 7-DOF arm experiment (Baxter's right arm, simulated).

    The nominal model is the shipped description as it is (``nominal_params(1.0)``; other
    scales multiply its masses and inertias); its controller is MultibodyPlant inverse
    dynamics of it, gravity and the description's joint damping included. The true plant is
    :class:`~fbl_drake.plants.arm_plant.ArmPlant` with the effects of ``effects``
    (actuator lag, joint springs, friction, inertial errors); the ideal controller is
    inverse dynamics of its rigid-body part (springs, friction, inertias) without the lag.

    The default distribution X: joint angles uniform inside the joint limits shrunk by
    ``joint_margin`` at each end (and, with a finite ``joint_range``, within that of
    :attr:`reference_centre`), joint rates U(-rate_limit, rate_limit).

    Args:
        effects: the unmodelled effects (default: all on, :class:`ArmEffects`' values).
        rate_limit: half-width of the joint-rate range of X (rad/s).
        joint_margin: distance kept from each joint limit in X (rad).
        joint_range: half-width of X's joint-angle range around :attr:`reference_centre`
            (rad; inf: the whole range inside the limits).
    """

    name = "arm"
    relative_degree = (2,) * NUM_JOINTS
    angle_indices = tuple(range(NUM_JOINTS))
    output_labels = tuple(f"{joint.removeprefix('right_')} [rad]" for joint in JOINTS)
    #: The square-wave set points alternate around this pose (rad): elbow and wrist bent,
    #: so that holding it needs about 45 N·m at s1 (of 60) in the description.
    reference_centre = (0.3, -0.6, 0.0, 1.2, 0.0, 0.6, 0.0)
    #: The posture X and the input scale are centred on (rad): :attr:`reference_centre`
    #: here; a family with other outputs keeps it (``arm-hand``).
    posture_centre = reference_centre
    #: The hold period the input scale is set for (the paper's, s).
    INPUT_SCALE_HOLD = 0.05

    def __init__(
        self,
        effects: ArmEffects | None = None,
        rate_limit: float = 0.5,
        joint_margin: float = 0.05,
        joint_range: float = math.inf,
    ):
        for label, value in (("rate_limit", rate_limit), ("joint_margin", joint_margin)):
            checks.non_negative(label, value)
        checks.greater_than("joint_range", joint_range, 0, unit="rad, inf for all")
        self.effects = (effects or ArmEffects()).validate()
        self._true = self.effects.to_params()
        self._rate_limit = float(rate_limit)
        model = MakeArmModel()
        self.position_limits = (model.GetPositionLowerLimits(), model.GetPositionUpperLimits())
        self.velocity_limits = model.GetVelocityUpperLimits()
        self._lower = model.GetPositionLowerLimits() + joint_margin
        self._upper = model.GetPositionUpperLimits() - joint_margin
        if np.any(self._lower >= self._upper):
            raise ValueError(f"joint_margin {joint_margin} leaves no room inside the joint limits")
        centre = np.asarray(self.posture_centre)
        self._lower = np.maximum(self._lower, centre - joint_range)
        self._upper = np.minimum(self._upper, centre + joint_range)
        self.effort_limits = EffortLimits(model)
        # Input scale: the torque per unit joint acceleration, M_ii at the reference centre
        # plus half the description's damping times the hold (the light wrist's torque
        # mostly works against its damping within a 0.05 s hold: 6e-4 + 0.0175 N·m).
        context = model.CreateDefaultContext()
        model.SetPositions(context, np.asarray(self.posture_centre))
        damping = np.array([model.GetJointByName(j).default_damping() for j in JOINTS])
        scale = np.diag(model.CalcMassMatrix(context)) + 0.5 * damping * self.INPUT_SCALE_HOLD
        self.input_scale = tuple(scale.tolist())

    def true_params(self) -> ArmParams:
        return self._true

    def nominal_params(self, scale: float) -> ArmParams:
        return ArmParams().scaled(checks.positive("scale", scale))

    def make_plant(self, params: ArmParams) -> ArmPlant:
        """The simulated arm with ``params``, at ``effects.time_step`` (0: continuous)."""
        return ArmPlant(params, self.effects.time_step)

    def default_state_box(self) -> StateBox:
        r = np.full(NUM_JOINTS, self._rate_limit)
        return StateBox(
            low=tuple(np.concatenate([self._lower, -r]).tolist()),
            high=tuple(np.concatenate([self._upper, r]).tolist()),
        )

    def output_map(self, x: np.ndarray) -> np.ndarray:
        return x[:NUM_JOINTS]  # y = q

    def state_names(self) -> tuple[str, ...]:
        """The arm's MultibodyPlant's: ``right_s0_q``, ..., ``right_s0_v``, ...."""
        return tuple(MakeArmModel().GetStateNames(add_model_instance_prefix=False))

    def make_controller(self, params: ArmParams) -> MultibodyLinearizingController:
        """Inverse dynamics of ``params``' rigid-body model (the actuator lag left out)."""
        return MakeArmController(params.rigid_body())

    def xi_map(self) -> LinearXiMap:
        return LinearXiMap.mechanical(NUM_JOINTS)
