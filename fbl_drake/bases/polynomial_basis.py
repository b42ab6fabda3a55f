"""All monomials of the features up to a total degree."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from fbl_drake.bases.basis import Basis


def _exponents_of_degree(num_features: int, total: int) -> Iterator[tuple[int, ...]]:
    """The exponent tuples of ``num_features`` entries summing to ``total``, in ascending
    lexicographic order (the first feature's exponent varies slowest): the
    C(total + d - 1, d - 1) of them, without visiting the (total + 1)^d tuples of
    ``itertools.product`` (3^21 for the arm's 21 features at degree 2)."""
    if num_features == 1:
        yield (total,)
        return
    for first in range(total + 1):
        for rest in _exponents_of_degree(num_features - 1, total - first):
            yield (first, *rest)


class PolynomialBasis(Basis):
    """Monomials z^alpha with |alpha| <= degree, the constant 1 first.

    ``max_exponents`` caps the power of each feature: on angle features, capping every
    cos q at 1 keeps the span (cos² q = 1 - sin² q, also for standardised features, which
    are affine in sin q and cos q) and drops exactly the monomials that sin² + cos² = 1
    makes linearly dependent, so that the Gram matrix is positive definite
    (``make_parameterization(cos_degree=1)``).

    Args:
        num_features: dimension d of z.
        degree: the largest total degree (>= 0).
        max_exponents: the largest power of each feature (d integers >= 0; default: no cap
            below ``degree``).
    """

    def __init__(self, num_features: int, degree: int, max_exponents: Sequence[int] | None = None):
        if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 0:
            raise ValueError(f"polynomial degree must be an integer >= 0, got {degree!r}")
        if num_features < 1:
            raise ValueError(f"num_features must be >= 1, got {num_features}")
        self.num_features = int(num_features)
        self.degree = int(degree)
        caps = (self.degree,) * self.num_features if max_exponents is None else max_exponents
        if len(caps) != self.num_features or any(
            isinstance(c, bool) or not isinstance(c, int | np.integer) or c < 0 for c in caps
        ):
            raise ValueError(
                f"max_exponents must be {self.num_features} integers >= 0, got {max_exponents!r}"
            )
        self.max_exponents = tuple(int(c) for c in caps)
        exponents = [
            alpha
            for total in range(self.degree + 1)
            for alpha in _exponents_of_degree(self.num_features, total)
            if all(a <= c for a, c in zip(alpha, self.max_exponents, strict=True))
        ]
        self.exponents = np.array(exponents, dtype=int)
        self.num_functions = len(exponents)
        # Each monomial of degree t >= 1 is a monomial of degree t - 1 (its parent) times
        # one feature: evaluated degree by degree, one gather and one product each.
        index = {alpha: k for k, alpha in enumerate(exponents)}
        self._steps = []
        for total in range(1, self.degree + 1):
            ks = [k for k, alpha in enumerate(exponents) if sum(alpha) == total]
            features = [int(np.flatnonzero(exponents[k])[0]) for k in ks]
            parents = [
                index[tuple(a - (i == f) for i, a in enumerate(exponents[k]))]
                for k, f in zip(ks, features, strict=True)
            ]
            self._steps.append((np.array(ks), np.array(parents), np.array(features)))
        # The monomials of each degree are consecutive: for one point, each degree's
        # products are written into its slice (the same products as the gather above).
        self._slices = [
            (slice(int(ks[0]), int(ks[-1]) + 1), parents, features)
            for ks, parents, features in self._steps
        ]

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = self._check(z)
        if z.ndim == 1:  # one point, once per control step
            values = np.empty(self.num_functions)
            values[0] = 1.0
            for out, parents, features in self._slices:
                np.multiply(values.take(parents), z.take(features), out=values[out])
            return values
        values = np.empty(z.shape[:-1] + (self.num_functions,))
        values[..., 0] = 1.0
        for ks, parents, features in self._steps:
            values[..., ks] = values[..., parents] * z[..., features]
        return values
