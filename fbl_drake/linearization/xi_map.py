"""xi(x): the outputs and their derivatives below the relative degree, from the state."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


class XiMap:
    """The map x -> xi(x) = (y_1, y_1', ..., y_1^(gamma_1 - 1), ..., y_q^(gamma_q - 1)).

    Subclasses set ``num_states``, ``num_xi`` and ``xi_matrix`` (S with xi = S x when xi is
    linear in x, else None) and implement :meth:`xi`.
    """

    num_states: int
    num_xi: int
    xi_matrix: np.ndarray | None = None

    def xi(self, x: np.ndarray) -> np.ndarray:
        """xi of states of shape (n,) or (..., n)."""
        raise NotImplementedError

    def state_with_xi(self, xi: np.ndarray, guess: np.ndarray) -> np.ndarray:
        """A state x with xi(x) = ``xi``: the least-norm solution when xi is linear, else
        a Levenberg-Marquardt solve from ``guess``.

        Raises:
            ValueError: if no state within 1e-8 of ``xi`` was found from ``guess``.
        """
        xi = np.asarray(xi, float)
        if xi.shape != (self.num_xi,):
            raise ValueError(f"xi must have {self.num_xi} entries, got shape {xi.shape}")
        if self.xi_matrix is not None:
            return np.linalg.pinv(self.xi_matrix) @ xi
        solution = least_squares(
            lambda x: self.xi(x) - xi, np.asarray(guess, float), method="lm", xtol=1e-14
        )
        residual = float(np.max(np.abs(solution.fun)))
        if residual > 1e-8:
            raise ValueError(
                f"no state with the requested xi found from the guess (residual {residual:.3g})"
            )
        return solution.x


class LinearXiMap(XiMap):
    """xi = S x, for plants whose outputs and their derivatives are states (y = q).

    Args:
        matrix: S, shape (|gamma|, n).
    """

    def __init__(self, matrix: np.ndarray):
        matrix = np.array(matrix, float)
        if matrix.ndim != 2 or not np.all(np.isfinite(matrix)):
            raise ValueError(f"xi matrix must be a finite 2-D array, got shape {matrix.shape}")
        matrix.setflags(write=False)
        self.xi_matrix = matrix
        self.num_xi, self.num_states = matrix.shape

    def xi(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        if x.shape[-1:] != (self.num_states,):
            raise ValueError(f"expected states of size {self.num_states}, got shape {x.shape}")
        return x @ self.xi_matrix.T

    @classmethod
    def mechanical(cls, num_positions: int) -> LinearXiMap:
        """xi = (q_1, q_1', ..., q_m, q_m') for a mechanical state x = (q, q') and y = q."""
        m = int(num_positions)
        order = [i for j in range(m) for i in (j, m + j)]
        return cls(np.eye(2 * m)[order])
