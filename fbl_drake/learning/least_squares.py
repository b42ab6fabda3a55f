"""Iterated least squares on relabelled transitions, for corrections linear in theta."""

import math
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
import torch

from fbl_drake import checks
from fbl_drake.learning.learner import Learner
from fbl_drake.learning.recursive_least_squares import (
    RecursiveLeastSquares,
    ridge_fit,
    ridge_grid,
)
from fbl_drake.learning.rollout_batch import RolloutBatch

#: Transitions relabelled and added to the normal equations at once (bounds the memory of
#: their design rows).
RELABEL_CHUNK = 8192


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
        incremental: keep the normal equations (sum psi psi^T, sum psi y^T) of the
            relabelled transitions, each relabelled and added once as it arrives, instead
            of relabelling and summing every transition again at each fit: a round then
            costs its new transitions, the held-out rows' design and one solve, and the
            memory is p^2 instead of every transition's design row. The same fit up to
            round-off; a run's figures move in the last digits, since round-off in one
            round's theta changes the next round's rollouts (False: the seeded figures).
    """

    rounds: int = 3
    rollouts_per_round: int = 1000
    noise_std: float = 0.5
    holdout_fraction: float = 0.2
    ridge_min: float = 1e-12
    ridge_max: float = 1e2
    ridge_count: int = 29
    incremental: bool = False

    def validate(self, prefix: str = "learner") -> Self:
        """Raise ConfigError naming the first bad setting.

        Args:
            prefix: the settings' key in the experiment config (``learner``).
        """
        checks.integer(checks.key(prefix, "rounds"), self.rounds)
        checks.integer(checks.key(prefix, "rollouts_per_round"), self.rollouts_per_round)
        checks.non_negative(checks.key(prefix, "noise_std"), self.noise_std)
        if not 0 < self.holdout_fraction < 1:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'holdout_fraction')} must be in (0, 1), got {self.holdout_fraction}"
            )
        if not (0 < self.ridge_min <= self.ridge_max and self.ridge_count >= 1):
            raise checks.ConfigError(
                f"{checks.key(prefix, 'ridge_min')}, ridge_max, ridge_count: the ridge grid needs 0 < "
                f"ridge_min <= ridge_max and ridge_count >= 1, got {self.ridge_min}, "
                f"{self.ridge_max}, {self.ridge_count}"
            )
        return self


class LeastSquares(Learner):
    """Model-free and iterated: each round collects rollouts with the current controller
    plus exploration noise, relabels every logged transition with the virtual input a_k it
    actually produced (Bbar a_k = xi_{k+1} - Abar xi_k, in the least-squares sense), and fits
    u_hat_theta(x_k, a_k) = u_k by ridge regression over all transitions so far, the ridge
    weight chosen on held-out transitions.

    With ``incremental`` each transition is relabelled once and added to the normal
    equations (:class:`~fbl_drake.learning.recursive_least_squares.RecursiveLeastSquares`).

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
        self._reset_normal_equations()

    def _reset_normal_equations(self) -> None:
        """No transition relabelled yet (after set-up and loading a checkpoint: the stored
        transitions are relabelled and added at the next fit)."""
        p = self.problem
        self._a = np.zeros((0, p.parameterization.num_outputs))
        self._target = np.zeros((0, p.num_inputs))
        self.normal_equations = RecursiveLeastSquares(p.parameterization.num_design, p.num_inputs)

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
        a, target = self.relabel_transitions(self._x, self._x_next, self._u)
        return self.problem.parameterization.design(self._x, a), target

    def relabel_transitions(
        self, x: np.ndarray, x_next: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(a_k, u_k - u_m(x_k, a_k)) of transitions (x_k, x_{k+1}, u_k), T rows each:
        the virtual input each produced (Bbar a_k = xi_{k+1} - Abar xi_k, least squares)
        and the correction that would have given u_k there."""
        p = self.problem
        a = p.reference.achieved_input(p.xi(x), p.xi(x_next))
        nominal = self._nominal
        u_m = np.array([nominal.CalcControl(xk, ak) for xk, ak in zip(x, a, strict=True)])
        return a, np.asarray(u, float) - u_m.reshape(len(x), -1)

    def _add_new_transitions(self) -> None:
        """Relabel the transitions stored since the last fit and add them to the normal
        equations, in chunks of RELABEL_CHUNK."""
        design = self.problem.parameterization.design
        for start in range(len(self._a), self.num_transitions, RELABEL_CHUNK):
            rows = slice(start, min(start + RELABEL_CHUNK, self.num_transitions))
            a, target = self.relabel_transitions(self._x[rows], self._x_next[rows], self._u[rows])
            self.normal_equations.add(design(self._x[rows], a), target)
            self._a = np.concatenate([self._a, a])
            self._target = np.concatenate([self._target, target])

    def fit(self) -> tuple[np.ndarray, float, float]:
        """Ridge fit of theta; returns (theta, chosen ridge weight, held-out RMS residual).

        A fresh random share ``holdout_fraction`` of every stored transition is held out
        to choose the weight (relative to the mean diagonal of the training Gram matrix),
        and theta is then fitted on every transition at that weight
        (:func:`~fbl_drake.learning.recursive_least_squares.ridge_fit`). With
        ``incremental`` the sums come from the normal equations updated as transitions
        arrived (each relabelled once), the training sums as theirs minus the held-out
        rows'; otherwise every transition is relabelled and summed again.
        """
        cfg = self.config
        if cfg.incremental:
            self._add_new_transitions()
        else:
            psi, target = self.relabel()
        T = self.num_transitions
        # The generator as the split found it: a refit of the same transitions
        # (``fbl_drake fit`` of this run's log) draws the same held-out set from it.
        self.split_state = self.rng.bit_generator.state
        order = self.rng.permutation(T)
        n_hold = max(1, int(round(cfg.holdout_fraction * T)))
        hold, train = order[:n_hold], order[n_hold:]
        grid = ridge_grid(cfg.ridge_min, cfg.ridge_max, cfg.ridge_count)
        if cfg.incremental:
            hold_design = self.problem.parameterization.design(self._x[hold], self._a[hold])
            result = self.normal_equations.fit(hold_design, self._target[hold], grid)
        else:
            train_sums = psi[train].T @ psi[train], psi[train].T @ target[train]
            result = ridge_fit(
                psi.T @ psi, psi.T @ target, *train_sums, psi[hold], target[hold], grid
            )
        return result.theta, result.ridge, result.holdout_rms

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
        self._reset_normal_equations()
