"""The figure-eight of the quadrotor tracking study, with an oscillating yaw."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fbl_drake.systems.closed_form_reference import (
    ClosedFormReference,
    ReferenceParameters,
    check_num_outputs,
    sinusoid_chain,
)

#: The outputs of the quadrotor the references describe, in order.
QUADROTOR_OUTPUTS = ("x", "y", "z", "yaw")


def _x(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    return sinusoid_chain(t, order, p["amplitude"], p["frequency"])


def _y(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    return sinusoid_chain(t, order, p["amplitude"], 0.5 * p["frequency"], 0.5 * math.pi)


def _z(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    chain = sinusoid_chain(t, order, -p["altitude_amplitude"], p["frequency"])
    chain[0] += p["altitude"]
    return chain


def _yaw(t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    return sinusoid_chain(t, order, p["yaw_amplitude"], 0.5 * p["frequency"])


class FigureEightReference(ClosedFormReference):
    """A figure-eight in the horizontal plane with a bobbing altitude and an oscillating yaw.

    With A = ``amplitude``, w = ``frequency``, z0 = ``altitude``, h = ``altitude_amplitude``
    and a = ``yaw_amplitude``:

        x = A sin(w t),  y = A cos(w t / 2),  z = z0 − h sin(w t),  yaw = a sin(w t / 2).

    The defaults are the paper's quadrotor study's (docs/quadrotor.md): x = π sin t,
    y = π cos(t/2), z = 5 − 2 sin t, yaw = (π/2) sin(t/2), period 4π s. All derivatives are
    exact. The five parameters are numeric parameters of the Context (``SetReference``,
    ``GetReference``).

    Ports:
        xi_d (output): (x_d, ..., x_d^(gamma_1 - 1), ..., yaw_d^(gamma_4 - 1)), size |gamma|.
        feedforward (output): (x_d^(gamma_1), y_d^(gamma_2), z_d^(gamma_3),
            yaw_d^(gamma_4)), size 4.

    Args:
        relative_degree: (gamma_x, gamma_y, gamma_z, gamma_yaw), each >= 1; the quadrotor's
            is (4, 4, 4, 2).
        amplitude: A, the half-width of x and y (m).
        altitude: z0, the mean altitude (m).
        altitude_amplitude: h, the altitude swing (m).
        yaw_amplitude: a, the yaw swing (rad).
        frequency: w, the angular frequency of x and z (rad/s, >= 0); y and yaw run at w/2.

    Raises:
        ValueError: if the relative degree is not 4 positive integers, a value is not a
            finite number, or the frequency is negative.
    """

    NON_NEGATIVE = ("frequency",)

    def __init__(
        self,
        relative_degree: Sequence[int] = (4, 4, 4, 2),
        amplitude: float = math.pi,
        altitude: float = 5.0,
        altitude_amplitude: float = 2.0,
        yaw_amplitude: float = 0.5 * math.pi,
        frequency: float = 1.0,
    ):
        super().__init__(
            check_num_outputs(relative_degree, QUADROTOR_OUTPUTS),
            chains=(_x, _y, _z, _yaw),
            parameters=dict(
                amplitude=amplitude,
                altitude=altitude,
                altitude_amplitude=altitude_amplitude,
                yaw_amplitude=yaw_amplitude,
                frequency=frequency,
            ),
        )
