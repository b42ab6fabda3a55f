"""Iterated least squares on relabelled transitions, for corrections linear in theta."""

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from fbl_drake import checks
from fbl_drake.learning.learner import Learner
from fbl_drake.learning.rollout_batch import RolloutBatch


@dataclass
class LeastSquaresConfig:
    """Settings of :class:`LeastSquares`.

    Attributes:
        rounds: rounds of collection and fitting (the learner's epochs).
        rollouts_per_round: rollouts collected each round (epoch).
        noise_std: exploration noise added to the applied input, in units of the plant's
            ``input_scale`` (input units when it has none).
        holdout_fraction: share of transitions held out to choose the ridge weight.
        ridge_min, ridge_max, ridge_count: the log-spaced grid of ridge weights tried.
    """

    rounds: int = 3
    rollouts_per_round: int = 1000
    noise_std: float = 0.5
    holdout_fraction: float = 0.2
    ridge_min: float = 1e-12
    ridge_max: float = 1e2
    ridge_count: int = 29

    def validate(self, prefix: str = "learner.") -> None:
        """Raise ConfigError naming the first bad setting.

        Args:
            prefix: the settings' path in the experiment config (``learner.``).
        """
        checks.integer(f"{prefix}rounds", self.rounds)
        checks.integer(f"{prefix}rollouts_per_round", self.rollouts_per_round)
        checks.non_negative(f"{prefix}noise_std", self.noise_std)
        if not 0 < self.holdout_fraction < 1:
            raise checks.ConfigError(
                f"{prefix}holdout_fraction must be in (0, 1), got {self.holdout_fraction}"
            )
        if not (0 < self.ridge_min <= self.ridge_max and self.ridge_count >= 1):
            raise checks.ConfigError(
                f"{prefix}ridge_min, ridge_max, ridge_count: the ridge grid needs 0 < "
                f"ridge_min <= ridge_max and ridge_count >= 1, got {self.ridge_min}, "
                f"{self.ridge_max}, {self.ridge_count}"
            )


class LeastSquares(Learner):
    """Model-free and iterated: each round collects rollouts with the current controller
    plus exploration noise, relabels every logged transition with the virtual input a_k it
    actually produced (Bbar a_k = xi_{k+1} - Abar xi_k, in the least-squares sense), and fits
    u_hat_theta(x_k, a_k) = u_k by ridge regression over all transitions so far, the ridge
    weight chosen on held-out transitions.

    Built as every :class:`Learner`, with a :class:`LeastSquaresConfig` (whose ``rounds``
    are the epochs) and a problem whose parameterization is linear in theta; the seed also
    draws the held-out split.
    """

    name = "least-squares"
    needs_linear_correction = True
    config: LeastSquaresConfig

    def _setup(self) -> None:
        problem = self.problem
        self.planned_epochs = self.config.rounds
        self._x = np.zeros((0, problem.factory.num_states))
        self._x_next = np.zeros_like(self._x)
        self._u = np.zeros((0, problem.num_inputs))
        self.ridge = math.nan
        self.split_state: dict[str, Any] | None = None
        self._nominal = problem.make_controller("nominal")  # u_m for the relabelling

    @property
    def num_transitions(self) -> int:
        return len(self._x)

    def num_rollouts(self) -> int:
        return self.config.rollouts_per_round

    def noise_std(self) -> np.ndarray:
        return self.config.noise_std * self.problem.input_scale

    def divergence_advice(self) -> str:
        return (
            f"Lower learner.noise_std (now {self.config.noise_std:g}), or raise "
            "learner.rollouts_per_round or the basis' ridge range (learner.ridge_min)."
        )

    def stop_reason(self) -> str | None:
        """The divergence stop's reason, or, once a round is done with fewer than 2
        transitions stored (every rollout diverged at its first step), that: there is
        nothing to fit (unless ``divergence_stop.enabled`` is false)."""
        if self.divergence_stop.enabled and self.history and self.num_transitions < 2:
            last = self.history[-1]
            return (
                f"after round {self.epoch}, {self.num_transitions} transitions are stored "
                f"({int(last['diverged'])} of {int(last['rollouts'])} rollouts of round "
                f"{self.epoch} diverged at their first step): nothing to fit"
            )
        return super().stop_reason()

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        t = batch.transitions()
        self.add_transitions(t["x"], t["x_next"], t["u"])
        return self.refit()

    def add_transitions(self, x: np.ndarray, x_next: np.ndarray, u: np.ndarray) -> None:
        """Store transitions (x_k, x_{k+1}, u_k), T rows each, after those stored so far
        (what :meth:`update` does with a batch's valid transitions; ``fbl_drake fit`` with
        logged ones)."""
        self._x = np.concatenate([self._x, np.asarray(x, float)])
        self._x_next = np.concatenate([self._x_next, np.asarray(x_next, float)])
        self._u = np.concatenate([self._u, np.asarray(u, float)])

    def refit(self) -> dict[str, float]:
        """Fit theta to every stored transition (:meth:`fit`); the update's metrics."""
        if self.num_transitions < 2:
            # Every rollout so far diverged at its first step: nothing to fit yet.
            return {"ridge": self.ridge, "holdout_rms": math.nan, "data": self.num_transitions}
        self.theta, self.ridge, holdout_error = self.fit()
        return {"ridge": self.ridge, "holdout_rms": holdout_error, "data": self.num_transitions}

    def stored_transitions(self) -> dict[str, np.ndarray]:
        """Copies of the stored x, x_next and u (T rows each), in the order stored."""
        return {"x": self._x.copy(), "x_next": self._x_next.copy(), "u": self._u.copy()}

    def relabel(self) -> tuple[np.ndarray, np.ndarray]:
        """(design psi(x_k, a_k), target u_k - u_m(x_k, a_k)) of all stored transitions."""
        p = self.problem
        a = p.reference.achieved_input(p.xi(self._x), p.xi(self._x_next))
        nominal = self._nominal
        u_m = np.array([nominal.CalcControl(x, ak) for x, ak in zip(self._x, a, strict=True)])
        return p.parameterization.design(self._x, a), self._u - u_m

    def fit(self) -> tuple[np.ndarray, float, float]:
        """Ridge fit of theta; returns (theta, chosen ridge weight, held-out RMS residual)."""
        psi, target = self.relabel()
        cfg = self.config
        T = len(psi)
        # The generator as the split found it: a refit of the same transitions
        # (``fbl_drake fit`` of this run's log) draws the same held-out set from it.
        self.split_state = self.rng.bit_generator.state
        order = self.rng.permutation(T)
        n_hold = max(1, int(round(cfg.holdout_fraction * T)))
        hold, train = order[:n_hold], order[n_hold:]
        grid = np.geomspace(cfg.ridge_min, cfg.ridge_max, cfg.ridge_count)
        # Ridge weights are relative to the mean diagonal of the Gram matrix; one symmetric
        # eigendecomposition serves the whole grid.
        gram, rhs = psi[train].T @ psi[train], psi[train].T @ target[train]
        scale = np.trace(gram) / len(gram)
        eigenvalues, V = np.linalg.eigh(gram)
        Vt_rhs = V.T @ rhs
        errors = []
        for lam in grid:
            w = V @ (Vt_rhs / (eigenvalues + lam * scale)[:, None])
            errors.append(np.mean((psi[hold] @ w - target[hold]) ** 2))
        best = int(np.argmin(errors))
        lam = float(grid[best])
        gram_all = psi.T @ psi
        w = np.linalg.solve(gram_all + lam * scale * np.eye(len(gram_all)), psi.T @ target)
        return w.T.ravel(), lam, float(np.sqrt(errors[best]))

    def _extra_state(self) -> dict[str, Any]:
        return {
            "x": torch.from_numpy(self._x.copy()),
            "x_next": torch.from_numpy(self._x_next.copy()),
            "u": torch.from_numpy(self._u.copy()),
            "ridge": self.ridge,
            "split_rng": self.split_state or {},
        }

    def _load_extra_state(self, extra: dict[str, Any]) -> None:
        self._x = extra["x"].numpy().copy()
        self._x_next = extra["x_next"].numpy().copy()
        self._u = extra["u"].numpy().copy()
        self.ridge = float(extra["ridge"])
        self.split_state = extra.get("split_rng") or None  # absent from older checkpoints
