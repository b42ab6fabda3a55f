"""A basis: a fixed set of K scalar functions of the feature vector z."""

from __future__ import annotations

import abc

import numpy as np


class Basis(abc.ABC):
    """K scalar functions phi_1..phi_K of features z; ``basis(z)`` has shape (..., K)."""

    num_features: int
    num_functions: int

    @abc.abstractmethod
    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Evaluate all functions at features z of shape (..., num_features)."""

    def _check(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, float)
        if z.shape[-1] != self.num_features:
            raise ValueError(
                f"{type(self).__name__} expects {self.num_features} features, got shape {z.shape}"
            )
        return z
