"""All monomials of the features up to a total degree."""

from __future__ import annotations

import itertools

import numpy as np

from fbl_drake.bases.basis import Basis


class PolynomialBasis(Basis):
    """Monomials z^alpha with |alpha| <= degree, the constant 1 first.

    Args:
        num_features: dimension d of z.
        degree: the largest total degree (>= 0).
    """

    def __init__(self, num_features: int, degree: int):
        if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 0:
            raise ValueError(f"polynomial degree must be an integer >= 0, got {degree!r}")
        if num_features < 1:
            raise ValueError(f"num_features must be >= 1, got {num_features}")
        self.num_features = int(num_features)
        self.degree = int(degree)
        exponents = [
            alpha
            for total in range(self.degree + 1)
            for alpha in itertools.product(range(total + 1), repeat=self.num_features)
            if sum(alpha) == total
        ]
        self.exponents = np.array(exponents, dtype=int)
        self.num_functions = len(exponents)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = self._check(z)
        powers = z[..., None, :] ** self.exponents  # (..., K, d)
        return np.prod(powers, axis=-1)
