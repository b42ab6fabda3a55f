"""A circle in space, for tracking a point's position (the arm's hand)."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence

import numpy as np

from fbl_drake.systems.closed_form_reference import (
    ClosedFormReference,
    ReferenceParameters,
    check_finite_number,
    check_num_outputs,
    sinusoid_chain,
)

#: The outputs a circle reference describes.
POSITION_OUTPUTS = ("x", "y", "z")


def circle_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (e_1, e_2) spanning the plane normal to ``normal``, with
    e_1 x e_2 along the normal: e_1 is horizontal (normal x world z) unless the normal is
    vertical (then world x)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    first = np.cross(n, (0.0, 0.0, 1.0))
    if np.linalg.norm(first) < 1e-9:
        first = np.array([1.0, 0.0, 0.0]) - n[0] * n
    first = first / np.linalg.norm(first)
    return first, np.cross(n, first)


def _coordinate(j: int, t: float, order: int, p: ReferenceParameters) -> np.ndarray:
    first, second = circle_axes(p["normal"])
    # c_j + R (e1_j cos(w t) + e2_j sin(w t)) = c_j + R rho_j sin(w t + phi_j).
    amplitude = p["radius"] * math.hypot(first[j], second[j])
    phase = math.atan2(first[j], second[j])
    chain = sinusoid_chain(t, order, amplitude, p["angular_rate"], phase)
    chain[0] += p["centre"][j]
    return chain


class CircleReference(ClosedFormReference):
    """A circle of radius R about a centre c in the plane normal to n, at angular rate w:

        p_d(t) = c + R (e_1 cos(w t) + e_2 sin(w t)),

    with (e_1, e_2) from :func:`circle_axes` (e_1 horizontal, e_1 x e_2 = n / |n|), so the
    path starts at c + R e_1 and turns counter-clockwise seen from the tip of n. Each
    coordinate is c_j + R rho_j sin(w t + phi_j): its derivatives are exact. Centre,
    normal, radius and rate are numeric parameters of the Context (``SetReference``).

    Ports:
        xi_d (output): (x_d, x_d', ..., z_d^(gamma_3 - 1)), size |gamma|.
        feedforward (output): (x_d^(gamma_1), y_d^(gamma_2), z_d^(gamma_3)), size 3.

    Args:
        relative_degree: (gamma_x, gamma_y, gamma_z), each >= 1; a point's position of a
            mechanical plant has (2, 2, 2).
        centre: c (m), three numbers.
        radius: R (m, >= 0).
        angular_rate: w (rad/s); negative turns the other way.
        normal: n, the plane's normal (three numbers, not all zero); default world x, a
            vertical circle in the y-z plane.

    Raises:
        ValueError: if the relative degree is not 3 positive integers, a value is not
            finite, the radius is negative, or the normal or centre is not 3 numbers (the
            normal not zero).
    """

    def __init__(
        self,
        relative_degree: Sequence[int] = (2, 2, 2),
        centre: Sequence[float] = (0.0, 0.0, 0.0),
        radius: float = 0.15,
        angular_rate: float = 2.0 * math.pi / 5.0,
        normal: Sequence[float] = (1.0, 0.0, 0.0),
    ):
        super().__init__(
            check_num_outputs(relative_degree, POSITION_OUTPUTS),
            chains=[functools.partial(_coordinate, j) for j in range(3)],
            parameters=dict(centre=centre, radius=radius, angular_rate=angular_rate, normal=normal),
        )

    def _check(self, values: Mapping[str, object]) -> dict[str, float | np.ndarray]:
        checked: dict[str, float | np.ndarray] = {}
        for name, value in values.items():
            if name in ("centre", "normal"):
                vector = np.asarray(value, float) if np.ndim(value) == 1 else None
                if vector is None or vector.shape != (3,) or not np.all(np.isfinite(vector)):
                    raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
                if name == "normal" and not np.linalg.norm(vector) > 0:
                    raise ValueError(f"normal must not be zero, got {value!r}")
                checked[name] = vector
            else:
                minimum = 0.0 if name == "radius" else None
                checked[name] = check_finite_number(name, value, minimum=minimum)
        return checked
