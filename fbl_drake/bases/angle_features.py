"""Feature map of the learned bases: angles enter as (sin, cos), other states as they are."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class AngleFeatures:
    """z(x) = (sin x_a, cos x_a for angle indices a, then the other used states), standardised.

    The affine standardisation (mean, scale) is fixed at construction from samples of the
    state distribution, so every basis sees features of unit scale.

    Args:
        num_states: length n of the state x.
        angle_indices: indices of x that are angles.
        state_samples: (N, n) samples of the state distribution X used for standardising;
            ``None`` leaves the features unscaled.
        feature_indices: the states that enter the features (default: all); states the
            dynamics do not depend on (a quadrotor's position and velocity) can be left out.
            The angle indices must be among them.
    """

    def __init__(
        self,
        num_states: int,
        angle_indices: Sequence[int] = (),
        state_samples: np.ndarray | None = None,
        feature_indices: Sequence[int] | None = None,
    ):
        angles = tuple(int(i) for i in angle_indices)
        used = tuple(range(num_states)) if feature_indices is None else tuple(feature_indices)
        if any(not 0 <= int(i) < num_states for i in used) or len(set(used)) != len(used):
            raise ValueError(f"feature_indices {used} must be distinct indices below {num_states}")
        if not set(angles) <= set(used):
            raise ValueError(f"angle_indices {angles} must be among feature_indices {used}")
        if (
            num_states < 1
            or any(not 0 <= i < num_states for i in angles)
            or len(set(angles)) != len(angles)
        ):
            raise ValueError(
                f"angle_indices {tuple(angle_indices)} must be distinct indices below {num_states}"
            )
        self.num_states = int(num_states)
        self.angle_indices = np.array(angles, dtype=int)
        self.other_indices = np.array([int(i) for i in used if i not in angles], dtype=int)
        self.num_features = 2 * len(angles) + len(self.other_indices)
        self.mean = np.zeros(self.num_features)
        self.scale = np.ones(self.num_features)
        # The same indices as slices where they are contiguous: the one-state path below
        # then reads views instead of copying through index arrays.
        self._angle_take = _as_slice(self.angle_indices)
        self._other_take = _as_slice(self.other_indices)
        if state_samples is not None:
            raw = self._raw(np.asarray(state_samples, float))
            self.mean = raw.mean(axis=0)
            std = raw.std(axis=0)
            self.scale = np.where(std > 1e-12, std, 1.0)

    def _raw(self, x: np.ndarray) -> np.ndarray:
        a = x[..., self.angle_indices]
        return np.concatenate([np.sin(a), np.cos(a), x[..., self.other_indices]], axis=-1)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Features of x, shape (..., num_features)."""
        x = np.asarray(x, float)
        if x.shape[-1] != self.num_states:
            raise ValueError(
                f"AngleFeatures expects states of length {self.num_states}, got shape {x.shape}"
            )
        if x.ndim == 1:  # one state, once per control step: the same values, in place
            k, raw = len(self.angle_indices), np.empty(self.num_features)
            a = x[self._angle_take]
            np.sin(a, out=raw[:k])
            np.cos(a, out=raw[k : 2 * k])
            raw[2 * k :] = x[self._other_take]
            raw -= self.mean
            raw /= self.scale
            return raw
        return (self._raw(x) - self.mean) / self.scale


def _as_slice(indices: np.ndarray) -> slice | np.ndarray:
    """``indices`` as an equivalent slice if they are consecutive and increasing, else
    themselves."""
    if indices.size and np.array_equal(indices, np.arange(indices[0], indices[0] + indices.size)):
        return slice(int(indices[0]), int(indices[0]) + indices.size)
    return indices
