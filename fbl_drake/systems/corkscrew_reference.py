"""A corkscrew (a climbing helix) with an oscillating yaw, for quadrotor tracking."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fbl_drake.systems.closed_form_reference import (
    ClosedFormReference,
    ReferenceParameters,
    check_num_outputs,
    polynomial_chain,
    sinusoid_chain,
)
from fbl_drake.systems.figure_eight_reference import QUADROTOR_OUTPUTS


def _x(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    return sinusoid_chain(t, order, p["radius"], p["angular_rate"], 0.5 * math.pi)


def _y(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    return sinusoid_chain(t, order, p["radius"], p["angular_rate"])


def _z(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    return polynomial_chain(t, order, (p["altitude"], p["climb_rate"]))


def _yaw(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    return sinusoid_chain(t, order, p["yaw_amplitude"], p["yaw_frequency"])


class CorkscrewReference(ClosedFormReference):
    """A helix about the z axis, climbing at a constant rate, with an oscillating yaw.

    With R = ``radius``, w = ``angular_rate``, z0 = ``altitude``, c = ``climb_rate``,
    a = ``yaw_amplitude`` and b = ``yaw_frequency``:

        x = R cos(w t),  y = R sin(w t),  z = z0 + c t,  yaw = a sin(b t).

    The paper does not specify its corkscrew; this is the natural reading. The defaults
    (R = 2 m, w = 1 rad/s, z0 = 1 m, c = 0.25 m/s, a = π/4, b = 0.5 rad/s) make 3.2 turns
    and climb from 1 m to 6 m in 20 s at 2 m/s. On the flat state of the unit-mass
    quadrotor they need a constant thrust ζ = m sqrt(g² + (R w²)²) ≈ 10.0 N (zero thrust
    rate), a constant tilt atan(R w² / g) ≈ 11.5° (roll and pitch each within ±11.5°),
    roll and pitch rates within ≈ 0.3 rad/s and a yaw rate within a b ≈ 0.39 rad/s. All
    derivatives are exact. The six parameters are numeric parameters of the Context
    (``SetReference``, ``GetReference``).

    Ports:
        xi_d (output): (x_d, ..., x_d^(gamma_1 - 1), ..., yaw_d^(gamma_4 - 1)), size |gamma|.
        feedforward (output): (x_d^(gamma_1), y_d^(gamma_2), z_d^(gamma_3),
            yaw_d^(gamma_4)), size 4.

    Args:
        relative_degree: (gamma_x, gamma_y, gamma_z, gamma_yaw), each >= 1; the quadrotor's
            is (4, 4, 4, 2).
        radius: R, the helix radius (m, >= 0).
        angular_rate: w, the rate of turn (rad/s); negative turns clockwise.
        altitude: z0, the altitude at t = 0 (m).
        climb_rate: c, the vertical speed (m/s); negative descends.
        yaw_amplitude: a, the yaw swing (rad).
        yaw_frequency: b, the angular frequency of the yaw (rad/s, >= 0).

    Raises:
        ValueError: if the relative degree is not 4 positive integers, a value is not a
            finite number, or the radius or yaw frequency is negative.
    """

    NON_NEGATIVE = ("radius", "yaw_frequency")

    def __init__(
        self,
        relative_degree: Sequence[int] = (4, 4, 4, 2),
        radius: float = 2.0,
        angular_rate: float = 1.0,
        altitude: float = 1.0,
        climb_rate: float = 0.25,
        yaw_amplitude: float = 0.25 * math.pi,
        yaw_frequency: float = 0.5,
    ):
        super().__init__(
            check_num_outputs(relative_degree, QUADROTOR_OUTPUTS),
            chains=(_x, _y, _z, _yaw),
            parameters=dict(
                radius=radius,
                angular_rate=angular_rate,
                altitude=altitude,
                climb_rate=climb_rate,
                yaw_amplitude=yaw_amplitude,
                yaw_frequency=yaw_frequency,
            ),
        )
