"""Cart-pole: an underactuated plant whose output is the cart's position (docs/underactuated.md).

One input (the force on the cart), two degrees of freedom: y = cart position has relative
degree 2, and the pole's angle and rate are the zero dynamics, which the linearizing law
does not control. Hanging down (angle 0) with a little joint damping, the pole is a damped
pendulum driven by the cart's acceleration: the output is minimum phase, and a slow
reference keeps the pole's swing small.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from fbl_drake import checks
from fbl_drake.plants.plant_factory import PlantFactory, StateBox
from fbl_drake.plants.template_plant import MakeTemplatePlant


@dataclass(frozen=True)
class CartPoleParams:
    """Physical parameters of the cart-pole (SI units).

    Args:
        cart_mass: the cart's mass (kg, > 0).
        pole_mass: the point mass at the pole's end (kg, > 0).
        pole_length: from the pivot on the cart to the pole's mass (m, > 0).
        cart_damping: viscous friction of the cart on its rail (N·s/m, >= 0).
        pole_damping: viscous friction of the pole's joint (N·m·s/rad, >= 0).
        gravity: gravitational acceleration (m/s², >= 0), acting along -z.
    """

    cart_mass: float = 1.0
    pole_mass: float = 0.5
    pole_length: float = 0.5
    cart_damping: float = 0.1
    pole_damping: float = 0.02
    gravity: float = 9.81

    def __post_init__(self) -> None:
        checks.parameter_fields(self, positive=("cart_mass", "pole_mass", "pole_length"))

    def scaled(self, mass: float) -> CartPoleParams:
        """Cart and pole masses times ``mass``; length, friction and gravity kept."""
        return CartPoleParams(
            cart_mass=self.cart_mass * mass,
            pole_mass=self.pole_mass * mass,
            pole_length=self.pole_length,
            cart_damping=self.cart_damping,
            pole_damping=self.pole_damping,
            gravity=self.gravity,
        )


def MakeCartPolePlant(params: CartPoleParams) -> MultibodyPlant:
    """Build a finalized continuous-time MultibodyPlant of the cart-pole.

    State x = (cart position, pole angle, cart rate, pole rate), named ``cart_x``,
    ``pole_q``, ``cart_v``, ``pole_w``; the pole angle is 0 hanging down. Input: the force
    on the cart (the pole's joint has no actuator).

    Args:
        params: the physical parameters.
    """
    # The parser makes the cart's actuator; the pole's effort limit is 0.
    return MakeTemplatePlant("cart_pole.sdf", params)


class CartPoleFactory(PlantFactory):
    """Plant factory of the cart-pole: y = cart position, gamma = (2,); the pole's angle and
    rate are the internal states (the zero dynamics).

    The nominal model has the cart's and the pole's masses times the nominal scale (its
    friction and length are right). The decoupling A(x) = (M⁻¹)₁₁ = 1/(m_c + m_p sin² θ)
    is positive everywhere, so the linearizing law is defined on every state.

    Args:
        params: the true parameters (default: cart 1 kg, pole 0.5 kg at 0.5 m).
        rate_limit: half-width of the default distribution of the cart's rate (m/s); the
            pole's rate spans twice as much (rad/s).
        position_limit: half-width of the distribution of the cart's position (m).
        angle_limit: half-width of the distribution of the pole's angle (rad); X must cover
            the angles tracking visits (docs/underactuated.md).
        angle_bound: a tracking run stops once |pole angle| exceeds it (rad).
        pole_rate_bound: a tracking run stops once |pole rate| exceeds it (rad/s).
    """

    name = "cart-pole"
    relative_degree = (2,)
    angle_indices = (1,)
    #: The dynamics do not depend on where the cart is on its rail: the learned correction
    #: sees the pole's angle and both rates.
    feature_indices = (1, 2, 3)
    output_labels = ("cart position [m]",)
    internal_states = (1, 3)

    def __init__(
        self,
        params: CartPoleParams | None = None,
        rate_limit: float = 1.0,
        position_limit: float = 1.0,
        angle_limit: float = 0.5,
        angle_bound: float = math.pi / 2,
        pole_rate_bound: float = 10.0,
    ):
        self._params = params or CartPoleParams()
        self._rate_limit = checks.non_negative("rate_limit", rate_limit)
        self._position_limit = checks.non_negative("position_limit", position_limit)
        self._angle_limit = checks.non_negative("angle_limit", angle_limit, unit="rad")
        angle_bound = checks.positive("angle_bound", angle_bound, unit="rad")
        pole_rate_bound = checks.positive("pole_rate_bound", pole_rate_bound, unit="rad/s")
        self.internal_bounds = ((-angle_bound, angle_bound), (-pole_rate_bound, pole_rate_bound))

    def true_params(self) -> CartPoleParams:
        return self._params

    def nominal_params(self, scale: float) -> CartPoleParams:
        scale = checks.positive("scale", scale)
        return self._params.scaled(mass=scale)

    def make_plant(self, params: CartPoleParams) -> MultibodyPlant:
        return MakeCartPolePlant(params)

    def default_state_box(self) -> StateBox:
        p, a, r = self._position_limit, self._angle_limit, self._rate_limit
        return StateBox(low=(-p, -a, -r, -2 * r), high=(p, a, r, 2 * r))

    def output_map(self, x: np.ndarray) -> np.ndarray:
        return x[:1]  # y = cart position
