"""u = A(x)^+ (v - b(x)) from a linearization derived from the model's own dynamics."""

from __future__ import annotations

import math

import numpy as np

from fbl_drake.linearization.derived_linearization import DerivedLinearization
from fbl_drake.systems.regularizing_controller import RegularizingController

#: Default bound on the decoupling matrix's condition number before it is regularised.
MAX_CONDITION = 1e6


def _proven_inverse(M: np.ndarray, max_condition: float) -> np.ndarray | None:
    """M^-1 where the Frobenius product proves M no worse conditioned than
    ``max_condition``, else None.

    cond_2(M) <= ||M||_F ||M^-1||_F, so a product below ``max_condition`` proves M would
    not be regularised, the same decision as its SVD's. None when the product is not below
    it, or M is singular or non-finite (inv raises or the product is NaN): the SVD decides.
    """
    try:
        M_inv = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        return None
    product = math.sqrt(float(np.vdot(M, M)) * float(np.vdot(M_inv, M_inv)))
    return M_inv if product < max_condition else None


class DerivedLinearizingController(RegularizingController):
    """Feedback linearization of any control-affine model: u = A(x)^-1 (v - b(x)).

    b and A come from :func:`~fbl_drake.linearization.derived_linearization.derive_linearization`
    on the model (nominal, or the true plant for the ideal controller). With more inputs
    than outputs (A is q x m, m > q) u = A(x)^+ (v - b(x)), the minimum-norm input with
    A u = v - b: it lies in the row space of A (orthogonal to the null space of A), and the
    null-space motion is left to the zero dynamics.

    Near a singular decoupling matrix (zero thrust, roll ±90° for the quadrotor; rank below
    q for a wide A) the exact inverse would return huge inputs or NaN. When the condition
    number of A(x) (sigma_max / sigma_min of its q singular values) exceeds
    ``max_condition``, its singular values are floored at sigma_max / ``max_condition``
    before inverting (a truncated pseudo-inverse): the input stays bounded, the law is
    exact wherever A is well conditioned, and the event is reported on the ``regularized``
    port (1.0 at that step, else 0.0) and by :meth:`RegularizedStates`, with which the
    rollout worker counts it per step (``RolloutBatch.regularized``). A non-finite A or b (a non-finite state) gives a non-finite u, which
    the rollout worker counts as a divergence.

    Ports:
        x (input), v (input), u (output): as :class:`LinearizingController`.
        regularized (output): 1.0 when A(x) was regularised, size 1.

    Args:
        linearization: the model's derived linearization.
        max_condition: the largest condition number of A(x) inverted as it is (> 1).

    Raises:
        ValueError: if ``max_condition`` is not a finite number > 1.
    """

    def __init__(self, linearization: DerivedLinearization, max_condition: float = MAX_CONDITION):
        super().__init__(linearization, max_condition)

    def _inverse(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(b(x), the (regularised) pseudo-inverse of A(x) (m, q), whether it was
        regularised)."""
        b, A = self._linearization.drift_and_decoupling(x)
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            return b, np.full(A.T.shape, np.nan), False
        U, s, Vt = np.linalg.svd(A, full_matrices=False)  # Vt (q, m): A^+ = V S^-1 U^T
        floor = s[0] / self._max_condition
        regularized = bool(s[-1] <= floor)  # also when A = 0
        if not regularized:
            return b, (Vt.T / s) @ U.T, False
        # Singular values floored at sigma_max / max_condition; A = 0 gives u = 0.
        s_inv = 1.0 / np.maximum(s, floor) if s[0] > 0 else np.zeros_like(s)
        return b, (Vt.T * s_inv) @ U.T, True

    def CalcControl(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        x, v = np.asarray(x, float), np.asarray(v, float)
        b, A = self._linearization.drift_and_decoupling(x)
        if A.shape[0] != A.shape[1]:
            return self._wide_control(x, v, b, A)
        # The common case, once per control step, without an SVD (a third of the cost);
        # otherwise the SVD decides.
        A_inv = _proven_inverse(A, self._max_condition)
        if A_inv is not None:
            return A_inv @ (v - b)
        b, A_inv, _ = self._inverse(x)
        return A_inv @ (v - b)

    def _wide_control(self, x: np.ndarray, v: np.ndarray, b: np.ndarray, A: np.ndarray):
        """A^+ (v - b) for a wide A (q < m): A^T (A A^T)^-1 (v - b) where the Frobenius
        bound proves cond(A A^T) = cond(A)^2 below max_condition^2, else by the SVD."""
        G_inv = _proven_inverse(A @ A.T, self._max_condition**2)
        if G_inv is not None:
            return A.T @ (G_inv @ (v - b))
        b, A_inv, _ = self._inverse(x)
        return A_inv @ (v - b)

    def CalcDecoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b, A_inv, _ = self._inverse(np.asarray(x, float))
        return -A_inv @ b, A_inv

    def CalcDecouplings(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`CalcDecoupling` for states (N, n): one evaluation of b and A,
        one batched SVD, the same floor as :meth:`CalcDecoupling` state by state."""
        x = np.atleast_2d(np.asarray(x, float))
        b, A = self._linearization.drift_and_decoupling(x)
        A_inv = np.full(np.swapaxes(A, 1, 2).shape, np.nan)
        finite = np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(b), axis=1)
        if finite.any():
            U, s, Vt = np.linalg.svd(A[finite], full_matrices=False)
            V, Ut = np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2)
            floor = s[:, :1] / self._max_condition
            regularized = s[:, -1:] <= floor
            s_inv = np.where(s[:, :1] > 0, 1.0 / np.maximum(s, floor), 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):  # rows that are floored
                exact = (V / s[:, None, :]) @ Ut
            floored = (V * s_inv[:, None, :]) @ Ut
            A_inv[finite] = np.where(regularized[:, :, None], floored, exact)
        beta = -np.einsum("nij,nj->ni", A_inv, b)
        return beta, A_inv

    def IsRegularized(self, x: np.ndarray) -> bool:
        """True when A(x) is conditioned worse than ``max_condition`` (regularised)."""
        return self._inverse(np.asarray(x, float))[2]

    def RegularizedStates(self, x: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`IsRegularized` for states (N, n) (one call per rollout)."""
        x = np.atleast_2d(np.asarray(x, float))
        _, A = self._linearization.drift_and_decoupling(x)
        undecided = np.all(np.isfinite(A), axis=(1, 2))
        flags = np.zeros(len(x), bool)
        if undecided.any() and A.shape[1] == A.shape[2]:
            # CalcControl's Frobenius bound clears the well-conditioned states without an
            # SVD (the SVDs took a fifth of a quadrotor rollout's Python outside Drake).
            undecided[undecided] = ~self._proven_well_conditioned(A[undecided])
        if undecided.any():
            s = np.linalg.svd(A[undecided], compute_uv=False)
            flags[undecided] = s[:, -1] <= s[:, 0] / self._max_condition
        return flags

    def _proven_well_conditioned(self, A: np.ndarray) -> np.ndarray:
        """For square matrices (N, q, q): True where ||A||_F ||A^-1||_F < max_condition,
        which bounds cond_2(A) (not regularised); False for the others, or for all if one
        is singular (the SVD decides those)."""
        try:
            A_inv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return np.zeros(len(A), bool)
        squares = np.sum(A * A, axis=(1, 2)) * np.sum(A_inv * A_inv, axis=(1, 2))
        with np.errstate(invalid="ignore"):
            return np.sqrt(squares) < self._max_condition
