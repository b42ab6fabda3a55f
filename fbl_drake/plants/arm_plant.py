"""Baxter's right arm: the description's rigid-body model, and the arm as a real one behaves
(actuator lag, joint springs, friction, inertial errors, effort limits)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.multibody.tree import RevoluteSpring
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import FirstOrderLowPassFilter, Saturation

from fbl_drake import checks
from fbl_drake.models import model_text
from fbl_drake.systems.joint_friction import JointFriction
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController
from fbl_drake.systems.sampled_first_order_lag import SampledFirstOrderLag

MODEL_FILE = "baxter_right_arm.urdf"
#: The seven arm joints, shoulder to wrist (the order of q).
JOINTS = ("right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2")
#: The links that carry mass (right_hand is welded to right_wrist).
LINKS = (
    "right_upper_shoulder",
    "right_lower_shoulder",
    "right_upper_elbow",
    "right_lower_elbow",
    "right_upper_forearm",
    "right_lower_forearm",
    "right_wrist",
    "right_hand",
)
NUM_JOINTS = len(JOINTS)


def _vector(name: str, values, size: int, nonnegative: bool = False) -> tuple[float, ...]:
    array = np.asarray(values, float)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"ArmParams.{name} must be {size} finite numbers, got {values!r}")
    if nonnegative and np.any(array < 0):
        raise ValueError(f"ArmParams.{name} must be >= 0, got {values!r}")
    return tuple(float(v) for v in array)


@dataclass(frozen=True)
class ArmParams:
    """Parameters of one arm model: the description's numbers and what the real arm adds.

    The default is the description as it is (the nominal model): no springs, no extra
    friction, no actuator lag, the description's inertias. SI units.

    Args:
        mass_scale: every link's mass and rotational inertia times this (> 0).
        mass_factors: per link of :data:`LINKS`, its mass and inertia times this on top of
            ``mass_scale`` (each > 0): inertial errors.
        com_offsets: per link, metres added to its centre of mass (x, y, z in the link
            frame): inertial errors.
        stiffness: joint springs' stiffness per joint, N·m/rad (>= 0).
        rest_angles: the springs' rest angles, rad.
        viscous: viscous friction per joint on top of the description's 0.7 damping,
            N·m·s/rad (>= 0).
        coulomb: Coulomb friction per joint, N·m (>= 0).
        friction_smoothing: |q'| below which the Coulomb torque ramps linearly, rad/s (> 0).
        actuator_bandwidth: the series-elastic actuators' torque loop as a first-order lag
            of this bandwidth, Hz (> 0; time constant 1 / (2 pi f)); None: no lag.
        gravity: m/s² along -z of the torso (>= 0).
    """

    mass_scale: float = 1.0
    mass_factors: tuple[float, ...] = (1.0,) * len(LINKS)
    com_offsets: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),) * len(LINKS)
    stiffness: tuple[float, ...] = (0.0,) * NUM_JOINTS
    rest_angles: tuple[float, ...] = (0.0,) * NUM_JOINTS
    viscous: tuple[float, ...] = (0.0,) * NUM_JOINTS
    coulomb: tuple[float, ...] = (0.0,) * NUM_JOINTS
    friction_smoothing: float = 0.2
    actuator_bandwidth: float | None = None
    gravity: float = 9.81

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_scale) and self.mass_scale > 0):
            raise ValueError(f"ArmParams.mass_scale must be finite and > 0, got {self.mass_scale}")
        factors = _vector("mass_factors", self.mass_factors, len(LINKS))
        for link, factor in zip(LINKS, factors, strict=True):
            if factor <= 0:
                raise ValueError(
                    f"ArmParams.mass_factors makes the mass of {link} non-positive "
                    f"(factor {factor}); inertial errors must keep every mass > 0"
                )
        offsets = np.asarray(self.com_offsets, float)
        if offsets.shape != (len(LINKS), 3) or not np.all(np.isfinite(offsets)):
            raise ValueError(
                f"ArmParams.com_offsets must be {len(LINKS)} finite (x, y, z), got "
                f"{self.com_offsets!r}"
            )
        for name in ("stiffness", "viscous", "coulomb"):
            _vector(name, getattr(self, name), NUM_JOINTS, nonnegative=True)
        _vector("rest_angles", self.rest_angles, NUM_JOINTS)
        if not (math.isfinite(self.friction_smoothing) and self.friction_smoothing > 0):
            raise ValueError(
                f"ArmParams.friction_smoothing must be finite and > 0 (rad/s), got "
                f"{self.friction_smoothing}"
            )
        bandwidth = self.actuator_bandwidth
        if bandwidth is not None and not (math.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(
                f"ArmParams.actuator_bandwidth must be finite and > 0 (Hz), or None for no "
                f"actuator lag; got {bandwidth}"
            )
        if not (math.isfinite(self.gravity) and self.gravity >= 0):
            raise ValueError(f"ArmParams.gravity must be finite and >= 0, got {self.gravity}")

    @property
    def has_friction(self) -> bool:
        return any(self.viscous) or any(self.coulomb)

    def rigid_body(self) -> ArmParams:
        """The same arm without the actuator lag (what inverse dynamics can model)."""
        return replace(self, actuator_bandwidth=None)

    def scaled(self, scale: float) -> ArmParams:
        """Masses and inertias times ``scale`` on top of these."""
        return replace(self, mass_scale=self.mass_scale * scale)


def ArmModelText(params: ArmParams) -> str:
    """The URDF of the shipped description with ``params``' masses, inertias and centres of
    mass (springs, friction and lag are not URDF: :func:`MakeArmModel` adds them)."""
    root = ET.fromstring(model_text(MODEL_FILE))
    for link_name, factor, offset in zip(
        LINKS, params.mass_factors, params.com_offsets, strict=True
    ):
        link = root.find(f"./link[@name='{link_name}']")
        inertial = link.find("inertial")
        scale = params.mass_scale * factor
        mass = inertial.find("mass")
        mass.set("value", repr(float(mass.get("value")) * float(scale)))
        inertia = inertial.find("inertia")
        for key, value in inertia.attrib.items():
            inertia.set(key, repr(float(value) * float(scale)))
        origin = inertial.find("origin")
        com = np.array([float(c) for c in origin.get("xyz").split()]) + np.asarray(offset)
        origin.set("xyz", " ".join(repr(float(c)) for c in com))
    return ET.tostring(root, encoding="unicode")


def MakeArmModel(params: ArmParams | None = None, time_step: float = 0.0) -> MultibodyPlant:
    """The arm's rigid-body model as a finalized MultibodyPlant: the description with the
    inertias of ``params``, joint springs (Drake ``RevoluteSpring`` elements) and gravity.
    Joint damping 0.7 and the effort limits come from the model file; friction beyond that
    damping and the actuator lag are not in it (:class:`ArmPlant` adds them).

    With ``time_step`` 0 (the default, the controllers' model) the plant is continuous. With
    ``time_step`` > 0 it is the discrete plant :class:`ArmPlant` simulates: Drake's SAP
    solver (``DiscreteContactApproximation.kSap``, which treats joint damping implicitly,
    so the light wrist's damping time of about 1 ms does not limit the step), ``params``'
    viscous friction added to the joints' damping (implicit with it), the joint position
    limits removed (a discrete MultibodyPlant enforces them as constraints, the continuous
    one ignores them: the two model the same arm) and unsampled output ports (its step is a
    discrete update, the same instant's other discrete updates read its state before it).

    State x = (q, q') of the seven joints in :data:`JOINTS` order; input: joint torques.
    """
    params = params or ArmParams()
    time_step = checks.non_negative("time_step", time_step, "s")
    plant = MultibodyPlant(time_step=time_step)
    if time_step > 0:
        plant.SetUseSampledOutputPorts(False)
        plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    Parser(plant).AddModelsFromString(ArmModelText(params), "urdf")
    for joint_name, k, rest, viscous in zip(
        JOINTS, params.stiffness, params.rest_angles, params.viscous, strict=True
    ):
        joint = plant.GetJointByName(joint_name)
        if k > 0:
            plant.AddForceElement(RevoluteSpring(joint, rest, k))
        if time_step > 0:
            joint.set_default_damping(joint.default_damping() + viscous)
            joint.set_position_limits([-math.inf], [math.inf])
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -params.gravity])
    plant.Finalize()
    return plant


def EffortLimits(plant: MultibodyPlant) -> np.ndarray:
    """The actuators' effort limits in joint order (N·m)."""
    limits = np.zeros(plant.num_velocities())
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(index)
        limits[actuator.joint().velocity_start()] = actuator.effort_limit()
    return limits


def _friction(params: ArmParams, viscous: bool = True) -> JointFriction:
    b = params.viscous if viscous else 0.0
    return JointFriction(b, params.coulomb, params.friction_smoothing, NUM_JOINTS)


def ArmFrictionForces(params: ArmParams):
    """tau_e(x) of ``params``' friction beyond the description's damping (numpy, the
    controllers' model of it), or None when it has none."""
    return _friction(params).CalcFriction if params.has_friction else None


def MakeArmController(params: ArmParams) -> MultibodyLinearizingController:
    """Inverse dynamics of the arm model with ``params``' rigid-body effects (inertias,
    springs, friction; not the actuator lag, which no static law models): the nominal
    controller on the description, the ideal one on the true arm."""
    friction = _friction(params) if params.has_friction else None
    return MultibodyLinearizingController(
        MakeArmModel(params), friction.CalcFriction if friction is not None else None
    )


def CheckArmTimeStep(plant: MultibodyPlant, params: ArmParams, time_step: float) -> None:
    """Refuse a discrete step too long for what the discrete arm applies explicitly: the
    Coulomb ramp (slope c / epsilon, against the joint's implicit damping d) and the springs
    (k). Semi-implicit Euler on one joint of inertia I is stable for h (c / epsilon - d) < 2 I
    and h^2 k < 4 I; this asks for half of each, with I = M_ii at q = 0 (the wrist's, the
    smallest, does not depend on q).

    Raises:
        ValueError: naming the joint, the term and the longest step it allows.
    """
    context = plant.CreateDefaultContext()
    inertia = np.diag(plant.CalcMassMatrix(context))
    for i, joint in enumerate(JOINTS):
        damping = plant.GetJointByName(joint).default_damping()
        slope = params.coulomb[i] / params.friction_smoothing - damping
        if slope > 0 and time_step * slope >= inertia[i]:
            raise ValueError(
                f"time_step {time_step:g} s is too long for the Coulomb ramp of {joint} "
                f"(c / epsilon - d = {slope:.4g} N·m·s/rad on M_ii = {inertia[i]:.3g} kg·m², "
                f"applied explicitly): use a time_step below {inertia[i] / slope:.3g} s or a "
                "larger friction_smoothing"
            )
        k = params.stiffness[i]
        if k > 0 and time_step**2 * k >= inertia[i]:
            raise ValueError(
                f"time_step {time_step:g} s is too long for the spring of {joint} (k = {k:g} "
                f"N·m/rad on M_ii = {inertia[i]:.3g} kg·m²): use a time_step below "
                f"{math.sqrt(inertia[i] / k):.3g} s"
            )


class ArmPlant(Diagram):
    """The simulated arm: commanded torque u -> effort limits -> actuator lag -> rigid body.

    u is clipped to the description's effort limits (Drake ``Saturation``); with
    ``actuator_bandwidth`` set, the applied torque follows the clipped command through a
    first-order lag per joint (the series-elastic actuators' torque loop); friction
    (:class:`~fbl_drake.systems.joint_friction.JointFriction`) enters the MultibodyPlant's
    applied generalized force.

    With ``time_step`` 0 the rigid body is a continuous MultibodyPlant and the lag a Drake
    ``FirstOrderLowPassFilter``, integrated together by the simulator's error-controlled
    integrator. With ``time_step`` h > 0 (the arm's default, ``arm.time_step``) the rigid
    body is the discrete MultibodyPlant of :func:`MakeArmModel` (SAP, the viscous friction
    in its implicit joint damping), the lag a
    :class:`~fbl_drake.systems.sampled_first_order_lag.SampledFirstOrderLag` at h (exact
    for the held command, which it reads as the command of the step just ended: Drake's
    discrete plant cannot see a hold that changes at its own step time), and
    ``JointFriction`` applies only the Coulomb ramp, explicitly at each step. It expects to
    be driven by a hold whose period is a multiple of h, updated at its steps.

    Its state is (q, q') followed by the actuators' (the lag's) state. :meth:`SetPlantState`
    sets it from (q, q') alone: the actuators then start at the torque that keeps that
    motion going without acceleration (the arm's own rigid-body inverse dynamics at q'' = 0,
    clipped to the limits), as if the arm had been moving steadily; a command away from it
    reaches the joints only through the lag.

    Ports:
        u (input): commanded joint torques, size 7.
        x (output): (q, q'), size 14.
        torque (output): the torque the actuators apply (discrete: over the coming step),
            size 7.

    Args:
        params: the arm's parameters (default: the description).
        time_step: the rigid body's step, s (>= 0; 0: continuous).

    Raises:
        ValueError: if ``time_step`` is negative or too long for the explicit Coulomb
            ramp or springs (:func:`CheckArmTimeStep`).
    """

    def __init__(self, params: ArmParams | None = None, time_step: float = 0.0):
        super().__init__()
        self.params = params or ArmParams()
        self.time_step = checks.non_negative("time_step", time_step, "s")
        builder = DiagramBuilder()
        plant = builder.AddNamedSystem("arm", MakeArmModel(self.params, self.time_step))
        if self.time_step > 0:
            CheckArmTimeStep(plant, self.params, self.time_step)
        self.effort_limits = EffortLimits(plant)
        limits = builder.AddNamedSystem(
            "effort_limits", Saturation(-self.effort_limits, self.effort_limits)
        )
        builder.ExportInput(limits.get_input_port(), "u")
        self._lag = self._AddLag(builder)
        torque = limits.get_output_port()
        if self._lag is not None:
            builder.Connect(torque, self._lag.get_input_port())
            torque = self._lag.get_output_port()
        builder.Connect(torque, plant.get_actuation_input_port())
        self._AddFriction(builder, plant)
        builder.ExportOutput(plant.get_state_output_port(), "x")
        builder.ExportOutput(torque, "torque")
        builder.BuildInto(self)
        self.set_name("baxter_right_arm")
        self._plant = plant
        self._hold = MakeArmController(self.params.rigid_body()) if self._lag else None

    def _AddLag(self, builder: DiagramBuilder):
        """The actuators' lag (None: continuous without a lag)."""
        bandwidth = self.params.actuator_bandwidth
        time_constant = 0.0 if bandwidth is None else 1.0 / (2.0 * math.pi * bandwidth)
        if self.time_step > 0:  # with no lag, it holds the command over the steps
            lag = SampledFirstOrderLag(time_constant, self.time_step, NUM_JOINTS)
        elif bandwidth is not None:
            lag = FirstOrderLowPassFilter(time_constant, NUM_JOINTS)
        else:
            return None
        return builder.AddNamedSystem("actuator_lag", lag)

    def _AddFriction(self, builder: DiagramBuilder, plant: MultibodyPlant) -> None:
        discrete = self.time_step > 0  # the viscous part is in the joints' damping then
        if not (any(self.params.coulomb) if discrete else self.params.has_friction):
            return
        friction = builder.AddNamedSystem("friction", _friction(self.params, not discrete))
        builder.Connect(plant.get_state_output_port(), friction.GetInputPort("x"))
        builder.Connect(
            friction.GetOutputPort("tau"), plant.get_applied_generalized_force_input_port()
        )

    @property
    def multibody_plant(self) -> MultibodyPlant:
        return self._plant

    def HoldTorque(self, x: np.ndarray) -> np.ndarray:
        """The torque the actuators start at from state x: this arm's rigid-body inverse
        dynamics at (x, q'' = 0), clipped to the effort limits."""
        hold = self._hold or MakeArmController(self.params.rigid_body())
        u = hold.CalcControl(np.asarray(x, float), np.zeros(NUM_JOINTS))
        return np.clip(u, -self.effort_limits, self.effort_limits)

    def SetPlantState(self, context: Context, x: np.ndarray) -> None:
        """Set (q, q') = ``x`` in this diagram's ``context`` (and the actuators to
        :meth:`HoldTorque`)."""
        x = np.asarray(x, float)
        if x.shape != (2 * NUM_JOINTS,):
            raise ValueError(f"arm state must have {2 * NUM_JOINTS} entries, got shape {x.shape}")
        plant_context = self.GetMutableSubsystemContext(self._plant, context)
        self._plant.SetPositionsAndVelocities(plant_context, x)
        if self._lag is None:
            return
        lag_context = self.GetMutableSubsystemContext(self._lag, context)
        if self.time_step > 0:
            self._lag.SetOutput(lag_context, self.HoldTorque(x))
        else:
            self._lag.set_initial_output_value(lag_context, self.HoldTorque(x))
