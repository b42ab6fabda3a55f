"""Gaussian radial basis functions with seeded random centres."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.distance import pdist

from fbl_drake.bases.basis import Basis


class GaussianRbfBasis(Basis):
    """phi_k(z) = exp(-||z - c_k||² / (2 w²)).

    Args:
        centres: (K, d) centres c_k.
        width: the common width w (> 0).
    """

    def __init__(self, centres: np.ndarray, width: float):
        centres = np.asarray(centres, float)
        if centres.ndim != 2 or centres.shape[0] < 1:
            raise ValueError(
                f"RBF centres must be a (K, d) array with K >= 1, got shape {centres.shape}"
            )
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"RBF width must be finite and > 0, got {width}")
        self.centres = centres
        self.width = float(width)
        self.num_functions, self.num_features = centres.shape
        self._inv_two_w2 = 1.0 / (2.0 * self.width**2)
        self._centre_sq = np.sum(centres * centres, axis=1)
        # -2 c_k: scaling by -2 is exact, so (-2 C) z is (C z) times -2 bit for bit.
        self._minus_two_centres = -2.0 * centres

    @classmethod
    def from_samples(
        cls, samples: np.ndarray, num_functions: int, width_scale: float, rng: np.random.Generator
    ) -> GaussianRbfBasis:
        """Centres drawn at random among feature ``samples``; width = ``width_scale`` times
        the median distance between centres.

        Raises:
            ValueError: if ``num_functions`` < 2 or exceeds the number of samples, or
                ``width_scale`` is not > 0.
        """
        samples = np.asarray(samples, float)
        if not 2 <= num_functions <= len(samples):
            raise ValueError(f"num_functions must be in [2, {len(samples)}], got {num_functions}")
        if not (math.isfinite(width_scale) and width_scale > 0):
            raise ValueError(f"RBF width_scale must be finite and > 0, got {width_scale}")
        centres = samples[rng.choice(len(samples), size=num_functions, replace=False)]
        median = float(np.median(pdist(centres)))
        return cls(centres, width_scale * median)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = self._check(z)
        if z.ndim == 1:  # one point, once per control step: the same formula, in place
            sq = self._minus_two_centres @ z
            sq += float(z @ z)
            sq += self._centre_sq
        else:
            sq = (
                np.sum(z * z, axis=-1, keepdims=True) - 2.0 * (z @ self.centres.T) + self._centre_sq
            )
        np.maximum(sq, 0.0, out=sq)
        sq *= -self._inv_two_w2
        return np.exp(sq, out=sq)
