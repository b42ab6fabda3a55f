"""Fully actuated double pendulum (point masses at the link ends, viscous joint friction)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from fbl_drake import checks
from fbl_drake.linearization.xi_map import LinearXiMap
from fbl_drake.plants.plant_factory import PlantFactory, StateBox
from fbl_drake.plants.template_plant import MakeTemplatePlant
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController


@dataclass(frozen=True)
class DoublePendulumParams:
    """Physical parameters of the double pendulum (SI units).

    Args:
        m1, m2: point masses at the ends of link 1 and link 2 (kg, > 0).
        l1, l2: link lengths (m, > 0).
        damping1, damping2: viscous joint friction coefficients (N·m·s/rad, >= 0).
        gravity: gravitational acceleration (m/s², >= 0), acting along -z.
    """

    m1: float = 1.0
    m2: float = 1.0
    l1: float = 1.0
    l2: float = 1.0
    damping1: float = 0.5
    damping2: float = 0.5
    gravity: float = 9.81

    def __post_init__(self) -> None:
        checks.parameter_fields(self, positive=("m1", "m2", "l1", "l2"))

    def scaled(self, mass: float, length: float) -> DoublePendulumParams:
        """Masses times ``mass`` and lengths times ``length``; friction and gravity kept."""
        return DoublePendulumParams(
            m1=self.m1 * mass,
            m2=self.m2 * mass,
            l1=self.l1 * length,
            l2=self.l2 * length,
            damping1=self.damping1,
            damping2=self.damping2,
            gravity=self.gravity,
        )


def MakeDoublePendulumPlant(params: DoublePendulumParams) -> MultibodyPlant:
    """Build a finalized continuous-time MultibodyPlant of the double pendulum.

    State x = (q1, q2, q1', q2') with q = 0 hanging down; input: the two joint torques.

    Args:
        params: the physical parameters.
    """
    # The parser makes one actuator per joint from its effort limit.
    return MakeTemplatePlant("double_pendulum.sdf", params)


class DoublePendulumFactory(PlantFactory):
    """Plant factory of the paper's double pendulum: y = q, gamma = (2, 2).

    Args:
        params: the true parameters (default: m = l = 1, friction 0.5, g = 9.81).
        rate_limit: half-width of the default distribution of initial joint rates.
    """

    name = "double-pendulum"
    relative_degree = (2, 2)
    angle_indices = (0, 1)
    output_labels = ("q1 [rad]", "q2 [rad]")

    def __init__(self, params: DoublePendulumParams | None = None, rate_limit: float = 0.5):
        self._params = params or DoublePendulumParams()
        self._rate_limit = checks.non_negative("rate_limit", rate_limit)

    def true_params(self) -> DoublePendulumParams:
        return self._params

    def nominal_params(self, scale: float) -> DoublePendulumParams:
        scale = checks.positive("scale", scale)
        return self._params.scaled(mass=scale, length=scale)

    def make_plant(self, params: DoublePendulumParams) -> MultibodyPlant:
        return MakeDoublePendulumPlant(params)

    def default_state_box(self) -> StateBox:
        r = self._rate_limit
        return StateBox(low=(-math.pi, -math.pi, -r, -r), high=(math.pi, math.pi, r, r))

    def output_map(self, x: np.ndarray) -> np.ndarray:
        return x[:2]  # y = q

    def make_controller(self, params: DoublePendulumParams) -> MultibodyLinearizingController:
        """Inverse dynamics of the model (agrees with the derived controller to round-off)."""
        return MultibodyLinearizingController(self.make_plant(params))

    def xi_selector(self) -> np.ndarray:
        """S with xi = (q1, q1', q2, q2') = S x for x = (q1, q2, q1', q2')."""
        return self.xi_map().xi_matrix

    def xi_map(self) -> LinearXiMap:
        return LinearXiMap.mechanical(2)
