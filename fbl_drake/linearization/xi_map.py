"""xi(x): the outputs and their derivatives below the relative degree, from the state."""

from __future__ import annotations

from collections.abc import Sequence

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

    def state_with_xi(
        self, xi: np.ndarray, guess: np.ndarray, fixed: Sequence[int] = ()
    ) -> np.ndarray:
        """A state x with xi(x) = ``xi``, the entries ``fixed`` held at the guess's: when xi
        is linear, the solution nearest ``guess``, else a least-squares solve from ``guess``
        (Levenberg-Marquardt; a trust region where more entries are free than xi has). An underactuated family's internal states (which xi leaves free) are
        held so: a tracking run starts them at rest, at their part of the centre of X.

        Args:
            xi: the wanted xi, size num_xi.
            guess: the starting point, size num_states.
            fixed: indices of the entries of x kept at ``guess``.

        Raises:
            ValueError: if no state within 1e-8 of ``xi`` was found from ``guess``.
        """
        xi = np.asarray(xi, float)
        if xi.shape != (self.num_xi,):
            raise ValueError(f"xi must have {self.num_xi} entries, got shape {xi.shape}")
        x = np.array(guess, float)
        if x.shape != (self.num_states,):
            raise ValueError(f"guess must have {self.num_states} entries, got shape {x.shape}")
        fixed = np.asarray(fixed, int)
        free = np.setdiff1d(np.arange(self.num_states), fixed)
        if self.xi_matrix is not None:
            x[free] = self._nearest_free(xi, x, free, fixed)
            residual = float(np.max(np.abs(self.xi_matrix @ x - xi), initial=0.0))
        else:

            def error(z: np.ndarray) -> np.ndarray:
                x[free] = z
                return self.xi(x) - xi

            # Levenberg-Marquardt needs no more unknowns than equations.
            method = "lm" if free.size <= self.num_xi else "trf"
            solution = least_squares(error, x[free], method=method, xtol=1e-14)
            x[free] = solution.x
            residual = float(np.max(np.abs(solution.fun)))
        if residual > 1e-8:
            held = f" with the states {tuple(fixed)} held at the guess" if len(fixed) else ""
            raise ValueError(
                f"no state with the requested xi found from the guess{held} "
                f"(residual {residual:.3g})"
            )
        return x

    def _nearest_free(
        self, xi: np.ndarray, guess: np.ndarray, free: np.ndarray, fixed: np.ndarray
    ) -> np.ndarray:
        """The entries ``free`` of the state nearest ``guess`` with S x = ``xi`` (the
        others at the guess's): the unique solution when S's columns ``free`` have full
        rank, else plus the guess's part in their null space."""
        S_free = self.xi_matrix[:, free]
        pinv = np.linalg.pinv(S_free)
        z = pinv @ (xi - self.xi_matrix[:, fixed] @ guess[fixed])
        if np.linalg.matrix_rank(S_free) < free.size:
            z += guess[free] - pinv @ (S_free @ guess[free])
        return z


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
