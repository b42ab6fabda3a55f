"""Arrays of a batch of rollouts, all read from the training diagram's logs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RolloutBatch:
    """R rollouts of N samples.

    Attributes:
        x: (R, N + 1, n) states x_0..x_N.
        v: (R, N, q) virtual inputs.
        u_hat: (R, N, q) the controller's mean input u_hat_theta(x_k, v_k).
        u: (R, N, q) the applied (held) input u_k = u_hat_k + w_k.
        loss: (R, N) the loss l_k; a diverged step holds the penalty.
        valid: (R, N) True where the step completed with finite data.
        scored: (R, N) True where the step has a loss: the valid steps and, in a diverged
            rollout, the step that failed (scored with the penalty).
        diverged: (R,) True for rollouts that ended early.
        regularized: (R, N) True where the linearizing controller regularised a
            near-singular decoupling matrix at that step (derived controllers only).
    """

    x: np.ndarray
    v: np.ndarray
    u_hat: np.ndarray
    u: np.ndarray
    loss: np.ndarray
    valid: np.ndarray
    scored: np.ndarray
    diverged: np.ndarray
    regularized: np.ndarray

    @property
    def num_rollouts(self) -> int:
        return self.loss.shape[0]

    @property
    def num_transitions(self) -> int:
        return int(self.valid.sum())

    def transitions(self) -> dict[str, np.ndarray]:
        """The valid transitions flattened: x, x_next, v, u_hat, u, loss (T rows each)."""
        mask = self.valid
        return {
            "x": self.x[:, :-1][mask],
            "x_next": self.x[:, 1:][mask],
            "v": self.v[mask],
            "u_hat": self.u_hat[mask],
            "u": self.u[mask],
            "loss": self.loss[mask],
        }
