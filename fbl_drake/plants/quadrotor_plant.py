"""The paper's 14-state quadrotor (thrust by dynamic extension), a scalar-convertible system."""

from __future__ import annotations

import sys
from dataclasses import astuple, dataclass, fields

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.math import cos, sin
from pydrake.symbolic import Expression
from pydrake.systems.framework import BasicVector_, Context, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from fbl_drake import checks
from fbl_drake.drake_templates import InstantiateTemplate

#: The 14 state entries, in order (see the class docstring of ``QuadrotorPlant_``).
STATE_NAMES = (
    "x",
    "y",
    "z",
    "pitch",
    "roll",
    "yaw",
    "xdot",
    "ydot",
    "zdot",
    "thrust",
    "thrust_rate",
    "q",
    "r",
    "p",
)
#: The 4 inputs, in order.
INPUT_NAMES = ("thrust_acceleration", "torque_pitch", "torque_roll", "torque_yaw")
#: The attitude models offered by ``QuadrotorPlant``.
ATTITUDE_MODELS = ("paper", "rigid-body")

NUM_STATES = len(STATE_NAMES)
NUM_INPUTS = len(INPUT_NAMES)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the quadrotor (SI units); the paper's true plant has all ones.

    Args:
        m: mass (kg, > 0).
        Ix, Iy, Iz: principal moments of inertia about the body x (roll), y (pitch) and z
            (yaw) axes (kg·m², > 0). The paper's attitude model divides the pitch torque by
            ``Ix`` and the roll torque by ``Iy``, as the authors' code does (see
            ``QuadrotorPlant_``).
        gravity: gravitational acceleration (m/s², >= 0), acting along -z.

    Raises:
        ValueError: naming the field, if a value is not a finite number or is out of range.
    """

    m: float = 1.0
    Ix: float = 1.0
    Iy: float = 1.0
    Iz: float = 1.0
    gravity: float = 9.81

    def __post_init__(self) -> None:
        for field in fields(self):
            value = checks.finite_number(f"QuadrotorParams.{field.name}", getattr(self, field.name))
            object.__setattr__(self, field.name, value)
        for name in ("m", "Ix", "Iy", "Iz"):
            checks.greater_than(f"QuadrotorParams.{name}", getattr(self, name), 0)
        checks.at_least("QuadrotorParams.gravity", self.gravity, 0)

    def scaled(self, scale: float) -> QuadrotorParams:
        """Mass and the three inertias times ``scale`` (finite, > 0); gravity kept.

        The paper's nominal models are ``scaled(0.33)``, ``scaled(0.6)`` and ``scaled(0.8)``.

        Raises:
            ValueError: if ``scale`` is not a finite number > 0.
        """
        scale = checks.positive("scale", scale)
        return QuadrotorParams(
            m=self.m * scale,
            Ix=self.Ix * scale,
            Iy=self.Iy * scale,
            Iz=self.Iz * scale,
            gravity=self.gravity,
        )

    def to_vector(self) -> np.ndarray:
        """(m, Ix, Iy, Iz, gravity): the layout of the plant's numeric parameter."""
        return np.array(astuple(self))


def _as_float(value) -> float:
    """A float, AutoDiffXd (its value) or constant symbolic Expression as a float."""
    if isinstance(value, AutoDiffXd):
        return value.value()
    if isinstance(value, Expression):
        return value.Evaluate()  # Raises if the expression holds free variables.
    return float(value)


def _time_derivatives(x: list, u: list, params: list, attitude: str) -> list:
    """ẋ of the quadrotor for any scalar type (float, AutoDiffXd, symbolic Expression).

    ``pydrake.math.sin`` / ``cos`` are overloaded for all three scalar types. (``np.sin`` also
    dispatches to AutoDiffXd and Expression, but on an Expression it emits a RuntimeWarning
    "invalid value encountered in sin": numpy sees a floating-point flag raised inside
    Drake's symbolic sin.)
    """
    m, Ix, Iy, Iz, g = params
    _, _, _, pitch, roll, yaw, xdot, ydot, zdot, thrust, thrust_rate, q, r, p = x
    u1, u2, u3, u4 = u
    s_pitch, s_roll, s_yaw = sin(pitch), sin(roll), sin(yaw)
    c_pitch, c_roll, c_yaw = cos(pitch), cos(roll), cos(yaw)
    # R e3 with R = Rz(yaw) Ry(pitch) Rx(roll): the thrust direction in the world frame.
    thrust_per_mass = thrust / m
    xddot = thrust_per_mass * (s_yaw * s_roll + c_yaw * s_pitch * c_roll)
    yddot = thrust_per_mass * (-c_yaw * s_roll + s_yaw * s_pitch * c_roll)
    zddot = thrust_per_mass * (c_pitch * c_roll) - g
    if attitude == "paper":
        pitch_dot, roll_dot, yaw_dot = q, r, p
        q_dot, r_dot, p_dot = u2 / Ix, u3 / Iy, u4 / Iz
    else:
        # Body rates: q about the pitch (y) axis, r about the roll (x) axis, p about yaw (z).
        wx, wy, wz = r, q, p
        yaw_rate_term = (s_roll * wy + c_roll * wz) / c_pitch
        roll_dot = wx + s_pitch * yaw_rate_term
        pitch_dot = c_roll * wy - s_roll * wz
        yaw_dot = yaw_rate_term
        # Euler's equations, I w' = tau - w x (I w), with tau = (u3, u2, u4) on (x, y, z).
        r_dot = (u3 - (Iz - Iy) * wy * wz) / Ix
        q_dot = (u2 - (Ix - Iz) * wz * wx) / Iy
        p_dot = (u4 - (Iy - Ix) * wx * wy) / Iz
    return [
        xdot,
        ydot,
        zdot,
        pitch_dot,
        roll_dot,
        yaw_dot,
        xddot,
        yddot,
        zddot,
        thrust_rate,
        u1,
        q_dot,
        r_dot,
        p_dot,
    ]


# scope given: without it pydrake finds the module by inspect.stack(), which read the source
# of every frame and cost about 1 s of each process's import here.
@TemplateSystem.define("QuadrotorPlant_", scope=sys.modules[__name__])
def QuadrotorPlant_(T):
    class QuadrotorPlantImpl(LeafSystem_[T]):
        """The paper's 14-state quadrotor with thrust by dynamic extension.

        State x (14), in order: position (x, y, z); pitch θ, roll φ, yaw ψ; velocity
        (ẋ, ẏ, ż); thrust ζ and its rate ξ = ζ̇; rates q, r, p. With R = Rz(ψ) Ry(θ) Rx(φ),
        the translational dynamics are m (ẍ, ÿ, z̈) = ζ R e₃ − m g e₃, and ζ̇ = ξ, ξ̇ = u₁.
        Input u (4): u₁ = ξ̇ (the thrust's second derivative) and the torques u₂ (pitch),
        u₃ (roll), u₄ (yaw). Output y = (x, y, z, ψ) has vector relative degree
        (4, 4, 4, 2) under both attitude models.

        Attitude models:
            ``"paper"``: the angle rates are the integrated torques, θ̇ = q, φ̇ = r, ψ̇ = p,
            q̇ = u₂/I_x, ṙ = u₃/I_y, ṗ = u₄/I_z (the authors' code, pairing q with θ and
            I_x). No Euler-angle kinematics, no gyroscopic terms.

            ``"rigid-body"``: q, r, p hold the body angular velocity about the body pitch
            (y), roll (x) and yaw (z) axes: ω = (ω_x, ω_y, ω_z) = (r, q, p). The torques act
            about the same axes, τ = (τ_x, τ_y, τ_z) = (u₃, u₂, u₄), and each axis has its
            own inertia: I ω̇ = τ − ω × I ω with I = diag(I_x, I_y, I_z). ZYX Euler-angle
            kinematics: φ̇ = ω_x + tan θ (sin φ ω_y + cos φ ω_z), θ̇ = cos φ ω_y − sin φ ω_z,
            ψ̇ = (sin φ ω_y + cos φ ω_z) / cos θ, singular at pitch ±90°. Near hover both
            models agree (θ̇ ≈ q, φ̇ ≈ r, ψ̇ ≈ p), and u₂, u₃, u₄ drive pitch, roll and yaw in
            both; with I_x = I_y they also agree on the inertia each torque sees.

        Numeric parameter 0 of the Context holds (m, I_x, I_y, I_z, g); read and write it
        with ``GetParams`` / ``SetParams``, so one plant serves the true plant and nominal
        models. The default state is hover at the origin for the constructor's parameters
        (ζ = m g, everything else zero). Scalar-convertible: ``ToAutoDiffXd()``,
        ``ToSymbolic()``.

        Ports:
            u (input): (ξ̇, u₂, u₃, u₄), size 4.
            x (output): the full state, size 14 (no direct feedthrough).

        Args:
            attitude: ``"paper"`` (default) or ``"rigid-body"``.
            params: the default parameters in the Context (default: ``QuadrotorParams()``).

        Raises:
            ValueError: if ``attitude`` is not one of the two models, or ``params`` is not a
                ``QuadrotorParams``.
        """

        def _construct(
            self,
            attitude: str = "paper",
            params: QuadrotorParams | None = None,
            converter=None,
        ) -> None:
            LeafSystem_[T].__init__(self, converter=converter)
            if attitude not in ATTITUDE_MODELS:
                raise ValueError(f"attitude must be one of {ATTITUDE_MODELS}, got {attitude!r}")
            params = QuadrotorParams() if params is None else params
            if not isinstance(params, QuadrotorParams):
                raise ValueError(f"params must be a QuadrotorParams, got {params!r}")
            self._attitude = attitude
            self._default_params = params
            self._params_index = self.DeclareNumericParameter(BasicVector_[T](params.to_vector()))
            hover = np.zeros(NUM_STATES)
            hover[STATE_NAMES.index("thrust")] = params.m * params.gravity
            self.DeclareContinuousState(BasicVector_[T](hover), 0, 0, NUM_STATES)
            self._u_port = self.DeclareVectorInputPort("u", NUM_INPUTS)
            self._x_port = self.DeclareVectorOutputPort(
                "x", NUM_STATES, self._calc_x, prerequisites_of_calc={self.xc_ticket()}
            )

        def _construct_copy(self, other, converter=None) -> None:
            QuadrotorPlantImpl._construct(
                self, other._attitude, other._default_params, converter=converter
            )

        @property
        def attitude(self) -> str:
            """The attitude model, ``"paper"`` or ``"rigid-body"``."""
            return self._attitude

        def SetParams(self, context: Context, params: QuadrotorParams) -> None:
            """Write ``params`` into this system's context (of any scalar type)."""
            if not isinstance(params, QuadrotorParams):
                raise ValueError(f"params must be a QuadrotorParams, got {params!r}")
            parameter = context.get_mutable_numeric_parameter(self._params_index)
            parameter.SetFromVector(params.to_vector())

        def GetParams(self, context: Context) -> QuadrotorParams:
            """The parameters held in this system's context.

            For an AutoDiffXd context the values are taken; a symbolic context must hold
            constants.
            """
            values = context.get_numeric_parameter(self._params_index).CopyToVector()
            return QuadrotorParams(*(_as_float(v) for v in values))

        def DoCalcTimeDerivatives(self, context: Context, derivatives) -> None:
            x = context.get_continuous_state().CopyToVector().tolist()
            u = self._u_port.Eval(context).tolist()
            params = context.get_numeric_parameter(self._params_index).CopyToVector().tolist()
            xdot = _time_derivatives(x, u, params, self._attitude)
            derivatives.SetFromVector(np.array(xdot))

        def _calc_x(self, context: Context, output) -> None:
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    return QuadrotorPlantImpl


#: The float instantiation: ``QuadrotorPlant(attitude="paper", params=None)``.
#: Every scalar type instantiated here, at once and without pydrake's stack inspection
#: (fbl_drake.drake_templates); the first is the float one, the class users build.
QuadrotorPlant, _, _ = InstantiateTemplate(QuadrotorPlant_, (None, AutoDiffXd, Expression))
