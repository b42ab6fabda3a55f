"""The reference model of feedback linearization: decoupled chains of integrators."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np
from scipy.linalg import expm


def check_relative_degree(relative_degree: Sequence[int]) -> tuple[int, ...]:
    """The vector relative degree as a tuple of ints, each >= 1.

    Raises:
        ValueError: if it is empty or holds an entry that is not a positive integer.
    """
    values = tuple(relative_degree)
    if not values or any(
        isinstance(g, bool) or not isinstance(g, int | np.integer) or g < 1 for g in values
    ):
        raise ValueError(f"relative degree must be positive integers, got {values!r}")
    return tuple(int(g) for g in values)


def brunovsky_matrices(relative_degree: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A, B) of the chains y_j^(gamma_j) = v_j, state xi stacked per output.

    xi = (y_1, y_1', ..., y_1^(gamma_1 - 1), ..., y_q, ..., y_q^(gamma_q - 1)).

    Args:
        relative_degree: the vector relative degree (gamma_1, ..., gamma_q), each >= 1.

    Returns:
        A of shape (|gamma|, |gamma|) and B of shape (|gamma|, q).

    Raises:
        ValueError: if ``relative_degree`` is empty or holds an entry < 1.
    """
    gamma = check_relative_degree(relative_degree)
    n, q = sum(gamma), len(gamma)
    A, B = np.zeros((n, n)), np.zeros((n, q))
    start = 0
    for j, g in enumerate(gamma):
        for i in range(g - 1):
            A[start + i, start + i + 1] = 1.0
        B[start + g - 1, j] = 1.0
        start += g
    return A, B


def discretize_exactly(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: (e^{A dt}, int_0^dt e^{A s} B ds), by one matrix
    exponential of the augmented matrix [[A, B], [0, 0]] dt (never by Euler).

    Raises:
        ValueError: if ``dt`` is not a finite positive number.
    """
    if isinstance(dt, bool) or not (isinstance(dt, numbers.Real) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"sample period dt must be a finite number > 0, got {dt!r}")
    n, q = B.shape
    augmented = np.zeros((n + q, n + q))
    augmented[:n, :n], augmented[:n, n:] = A, B
    phi = expm(augmented * dt)
    return phi[:n, :n], phi[:n, n:]


class ReferenceModel:
    """The continuous and sampled reference model for a vector relative degree.

    Attributes ``A, B`` (continuous), ``Abar, Bbar`` (sampled, exact) are read-only arrays.

    Args:
        relative_degree: (gamma_1, ..., gamma_q).
        dt: the sample period of the zero-order hold (s).
    """

    def __init__(self, relative_degree: Sequence[int], dt: float):
        self.A, self.B = brunovsky_matrices(relative_degree)
        self.Abar, self.Bbar = discretize_exactly(self.A, self.B, dt)
        self.relative_degree = tuple(int(g) for g in relative_degree)
        self.dt = float(dt)
        self.Bbar_pinv = np.linalg.pinv(self.Bbar)
        for matrix in (self.A, self.B, self.Abar, self.Bbar, self.Bbar_pinv):
            matrix.setflags(write=False)

    def __repr__(self) -> str:
        return f"ReferenceModel(relative_degree={self.relative_degree}, dt={self.dt})"

    @property
    def num_xi(self) -> int:
        return sum(self.relative_degree)

    @property
    def num_inputs(self) -> int:
        return len(self.relative_degree)

    @property
    def y_slots(self) -> np.ndarray:
        """The index of each output y_j within xi (the first slot of its chain), shape (q,)."""
        return np.cumsum((0,) + self.relative_degree[:-1])

    def loss(self, xi: np.ndarray, xi_next: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The per-step loss ||Bbar v - (xi_next - Abar xi)||², vectorised over leading axes."""
        if np.ndim(xi) == np.ndim(xi_next) == np.ndim(v) == 1:  # one step, in the loop: in place
            residual = self.Bbar @ v
            residual -= xi_next
            residual += self.Abar @ xi
            return residual @ residual
        residual = v @ self.Bbar.T - (xi_next - xi @ self.Abar.T)
        return np.sum(residual * residual, axis=-1)

    def achieved_input(self, xi: np.ndarray, xi_next: np.ndarray) -> np.ndarray:
        """The virtual input a that best explains a step: argmin_a ||Bbar a - (xi_next - Abar xi)||."""
        return (xi_next - xi @ self.Abar.T) @ self.Bbar_pinv.T
