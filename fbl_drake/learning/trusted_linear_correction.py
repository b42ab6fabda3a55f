"""A correction linear in theta, trusted by a sketched coverage: one command's correction
and its trust weight from one matrix product."""

from __future__ import annotations

import math

import numpy as np

from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.online_least_squares import Coverage
from fbl_drake.learning.recursive_least_squares import TrustedCorrection, trust_weight


class TrustedLinearCorrection(TrustedCorrection):
    """The :class:`TrustedCorrection` of Delta u_theta = Theta psi(x, v) under a
    :class:`Coverage` whose leverage is sketched, h = ||M psi||^2, with a fast path for one
    command (:meth:`trusted`, the reference's :meth:`TrustedCorrection.trusted`).

    psi(x, v) = (1, v) kron phi(x) (``LinearCorrection.design``), so both Theta psi and
    M psi are (1, v) contractions of blocks times phi: theta's and M's rows cut into blocks
    of K (views of them, m (1 + q) and k (1 + q) rows) give both from one phi and two
    products, without forming psi's K (1 + q) entries
    (measured on the arm, p = 1,968, k = 128: 40 us a command, against 100 us for the
    law with its correction and :meth:`blend`). Equal to the reference to
    round-off: the sums run in another order.

    Args:
        parameterization: the correction's family.
        theta: its parameters (the law in use's).
        coverage: the coverage of the fit's transitions (its ``sketch`` M, (k, p)).
        low, high, box, v_radius, authority_floor: as :class:`TrustedCorrection`.
    """

    def __init__(
        self,
        parameterization: LinearCorrection,
        theta: np.ndarray,
        coverage: Coverage,
        low: float = 10.0,
        high: float = 100.0,
        box: tuple[np.ndarray, np.ndarray] | None = None,
        v_radius: float | None = None,
        authority_floor: float = -math.inf,
    ):
        theta = np.array(theta, float)
        super().__init__(
            lambda x, v: parameterization.correction(theta, x, v), coverage, low, high, box,
            v_radius, authority_floor,
        )  # fmt: skip
        self.parameterization = parameterization
        m, q = parameterization.num_inputs, parameterization.num_outputs
        functions, k = parameterization.basis.num_functions, len(coverage.sketch)
        # Views, not copies: a new law or coverage is taken between two commands.
        self._theta_blocks = theta.reshape(m * (1 + q), functions)
        self._sketch_blocks = coverage.sketch.reshape(k * (1 + q), functions)
        self._weights = np.empty(1 + q)
        self._weights[0] = 1.0

    def trusted(
        self, x: np.ndarray, v: np.ndarray, alpha: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        if self.box is not None:
            x = np.minimum(np.maximum(x, self.box[0]), self.box[1])
        p = self.parameterization
        phi = p.basis(p.features(x))
        weights = self._weights
        weights[1:] = v
        blocks = (self._theta_blocks @ phi).reshape(p.num_inputs, -1)  # (beta, its slope)
        correction = blocks @ weights
        if self.v_radius is not None:  # the leverage at v scaled into V's ball
            norm = float(np.sqrt(v @ v))
            if norm > self.v_radius:
                weights[1:] *= self.v_radius / norm
        z = (self._sketch_blocks @ phi).reshape(-1, len(weights)) @ weights
        weight = float(trust_weight(z @ z, self.h0, self.h1))
        return self._floored(x, v, weight * correction, weight, alpha, blocks[:, 1:]), weight
