"""The paper's 14-state quadrotor as a plant family: y = (x, y, z, yaw), gamma = (4, 4, 4, 2)."""

from __future__ import annotations

import math

import numpy as np

from fbl_drake import checks
from fbl_drake.plants.plant_factory import PlantFactory, StateBox
from fbl_drake.plants.quadrotor_plant import (
    ATTITUDE_MODELS,
    STATE_NAMES,
    QuadrotorParams,
    QuadrotorPlant,
)
from fbl_drake.plants.quadrotor_symbolic_plant import QuadrotorSymbolicPlant

#: The plant's forms: the equations in a SymbolicVectorSystem (evaluated in C++), or the
#: Python TemplateSystem LeafSystem (a Python call per integrator stage).
PLANT_FORMS = ("symbolic", "leaf")

#: Indices of the state (see ``quadrotor_plant.STATE_NAMES``).
POSITION, ANGLES, VELOCITY, THRUST, RATES = (0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 10), (11, 12, 13)


class QuadrotorFactory(PlantFactory):
    """Plant factory of the paper's quadrotor with dynamic extension.

    The linearizing controller and xi(x) (position, velocity, acceleration and jerk of
    x, y, z; yaw and its rate) are derived from the plant's own dynamics; the nominal
    models scale mass and inertias (the paper: 0.33, 0.6, 0.8).

    The default distribution X of initial states is the paper's (positions ±2.5,
    pitch and roll ±pi/6, yaw ±pi, velocities, thrust rate and angular rates ±0.3, thrust
    m (9.81 ± 3)), with the angular rates widened to ±``rate_limit`` (default 1) and the
    thrust rate to ±``thrust_rate_limit`` (default 2.5), so that it covers what the
    figure-eight and corkscrew tracking runs visit (measured with the ideal controller:
    thrust rates up to 2.2, yaw rate 0.79, pitch and roll rates 0.4; the tilt stays
    within 0.33 rad, inside the paper's ±pi/6).

    Args:
        attitude: ``paper`` (angle rates are integrated torques) or ``rigid-body`` (Euler's
            equations and Euler-angle kinematics).
        params: the true parameters (default: m = I = 1, g = 9.81).
        rate_limit: half-width of the angular-rate ranges of X.
        thrust_rate_limit: half-width of the thrust-rate range of X.
        plant: the plant's form, ``symbolic`` (:class:`QuadrotorSymbolicPlant`, the
            default) or ``leaf`` (:class:`QuadrotorPlant`): the same equations, the same
            trajectories to round-off (1e-17 relative over a batch); the symbolic form
            simulates a PPO epoch about 1.2 x faster (docs/quadrotor.md).
    """

    name = "quadrotor"
    relative_degree = (4, 4, 4, 2)
    angle_indices = ANGLES
    #: The dynamics do not depend on position or velocity: the learned bases leave them out.
    feature_indices = ANGLES + THRUST + RATES
    #: Tracking RMS: the position error (x, y, z), in metres; yaw is tracked but not scored.
    tracking_outputs = (0, 1, 2)
    output_labels = ("x [m]", "y [m]", "z [m]", "yaw [rad]")

    def __init__(
        self,
        attitude: str = "paper",
        params: QuadrotorParams | None = None,
        rate_limit: float = 1.0,
        thrust_rate_limit: float = 2.5,
        plant: str = "symbolic",
    ):
        if attitude not in ATTITUDE_MODELS:
            raise ValueError(f"attitude {attitude!r} unknown; expected one of {ATTITUDE_MODELS}")
        for name, value in (("rate_limit", rate_limit), ("thrust_rate_limit", thrust_rate_limit)):
            checks.non_negative(name, value)
        checks.one_of("quadrotor plant form", plant, PLANT_FORMS)
        self.attitude = attitude
        self.plant_form = plant
        self._params = params or QuadrotorParams()
        self._rate_limit = float(rate_limit)
        self._thrust_rate_limit = float(thrust_rate_limit)

    def true_params(self) -> QuadrotorParams:
        return self._params

    def nominal_params(self, scale: float) -> QuadrotorParams:
        return self._params.scaled(scale)

    def make_plant(self, params: QuadrotorParams) -> QuadrotorSymbolicPlant | QuadrotorPlant:
        if self.plant_form == "symbolic":
            return QuadrotorSymbolicPlant(self.attitude, params)
        return QuadrotorPlant(attitude=self.attitude, params=params)

    def output_map(self, x: np.ndarray) -> np.ndarray:
        return x[[0, 1, 2, 5]]  # y = (x, y, z, yaw)

    def state_names(self) -> tuple[str, ...]:
        """The plant's ``STATE_NAMES``: positions, angles, their rates, thrust and its rate."""
        return tuple(STATE_NAMES)

    def default_state_box(self) -> StateBox:
        m, g = self._params.m, self._params.gravity
        r, r_thrust = self._rate_limit, self._thrust_rate_limit
        low = np.full(14, -0.3)
        high = np.full(14, 0.3)
        low[list(POSITION)], high[list(POSITION)] = -2.5, 2.5
        low[3:5], high[3:5] = -math.pi / 6, math.pi / 6
        low[5], high[5] = -math.pi, math.pi
        low[9], high[9] = m * (g - 3.0), m * (g + 3.0)
        low[10], high[10] = -r_thrust, r_thrust
        low[list(RATES)], high[list(RATES)] = -r, r
        return StateBox(tuple(low), tuple(high))
