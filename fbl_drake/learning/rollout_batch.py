"""Arrays of a batch of rollouts, all read from the training diagram's logs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np


@dataclass
class RolloutBatch:
    """R rollouts of N samples.

    Attributes:
        x: (R, N + 1, n) states x_0..x_N.
        v: (R, N, q) virtual inputs.
        u_hat: (R, N, m) the controller's mean input u_hat_theta(x_k, v_k) (m >= q inputs).
        u: (R, N, m) the applied (held) input u_k = u_hat_k + w_k.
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

    @staticmethod
    def empty(
        num_rollouts: int,
        num_steps: int,
        num_states: int,
        num_inputs: int,
        num_outputs: int | None = None,
    ) -> RolloutBatch:
        """A batch of nothing yet: NaN arrays, every flag False (``v`` is NaN too); u of
        ``num_inputs`` (m) entries, v of ``num_outputs`` (q, default m)."""
        R, N, n, m = num_rollouts, num_steps, num_states, num_inputs
        q = m if num_outputs is None else num_outputs
        return RolloutBatch(
            x=np.full((R, N + 1, n), np.nan),
            v=np.full((R, N, q), np.nan),
            u_hat=np.full((R, N, m), np.nan),
            u=np.full((R, N, m), np.nan),
            loss=np.full((R, N), np.nan),
            valid=np.zeros((R, N), bool),
            scored=np.zeros((R, N), bool),
            diverged=np.zeros(R, bool),
            regularized=np.zeros((R, N), bool),
        )

    @staticmethod
    def concatenate(batches: Sequence[RolloutBatch]) -> RolloutBatch:
        """The rollouts of ``batches`` one after another, in order (no array is shared)."""
        if not batches:
            raise ValueError("concatenate needs at least one batch")
        return RolloutBatch(
            **{
                f.name: np.concatenate([getattr(b, f.name) for b in batches])
                for f in fields(RolloutBatch)
            }
        )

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

    def scored_steps(self, finite_prefix: bool = False) -> ScoredSteps:
        """The steps with a loss (``scored``: the valid ones and a divergence's penalised
        step), flattened in row order: the data of the policy-gradient learners.

        Args:
            finite_prefix: keep only the scored steps whose x_k, u_hat_k and u_k - u_hat_k
                are finite, and of those only each rollout's leading run (a rollout that
                failed before its first sample gives none), so that the kept steps of a
                row are a prefix of it (what PPO's GAE needs).
        """
        mask = self.scored
        x_grid = self.x[:, :-1]
        if finite_prefix:
            w_grid = self.u - self.u_hat
            mask = (
                mask
                & np.all(np.isfinite(x_grid), axis=-1)
                & np.all(np.isfinite(self.u_hat), axis=-1)
                & np.all(np.isfinite(w_grid), axis=-1)
            )
            mask &= np.cumprod(mask, axis=1).astype(bool)
        return ScoredSteps(
            mask=mask,
            x=x_grid[mask],
            v=self.v[mask],
            u_hat=self.u_hat[mask],
            u=self.u[mask],
            loss=self.loss[mask],
        )


@dataclass
class ScoredSteps:
    """Scored steps of a :class:`RolloutBatch` (:meth:`RolloutBatch.scored_steps`), T of
    them, flattened in row order.

    Attributes:
        mask: (R, N) where the steps stand in the batch.
        x: (T, n) the states x_k at the steps' starts.
        v: (T, q) virtual inputs.
        u_hat: (T, q) the controller's mean inputs.
        u: (T, q) the applied inputs.
        loss: (T,) the losses l_k.
    """

    mask: np.ndarray
    x: np.ndarray
    v: np.ndarray
    u_hat: np.ndarray
    u: np.ndarray
    loss: np.ndarray

    def __len__(self) -> int:
        return len(self.loss)

    @property
    def exploration(self) -> np.ndarray:
        """(T, q) the applied noise w_k = u_k - u_hat_k."""
        return self.u - self.u_hat

    def advantages(self, normalize: bool, antithetic: bool = False) -> np.ndarray:
        """Per-step credit (l_k depends only on x_k and u_k): the reward -l_k minus a
        baseline, divided by its standard deviation (+ 1e-12) if ``normalize``.

        The baseline is the mean over the steps; with ``antithetic`` (the batch's second
        half mirrors its first, :meth:`RolloutRequests.sample`), a step whose mirror step
        was scored too has the pair's mean loss instead, so that what x_k and v_k do to
        the loss cancels and only the noise's effect is credited.
        """
        baseline = np.full(self.mask.shape, np.mean(-self.loss))
        if antithetic:
            reward = np.full(self.mask.shape, np.nan)
            reward[self.mask] = -self.loss
            half = self.mask.shape[0] // 2
            mirror = np.concatenate([reward[half:], reward[:half]])
            paired = self.mask & np.isfinite(mirror)
            baseline[paired] = 0.5 * (reward[paired] + mirror[paired])
        advantage = -self.loss - baseline[self.mask]
        if normalize:
            advantage = advantage / (np.std(advantage) + 1e-12)
        return advantage


def score_diverged_steps(batch: RolloutBatch, divergence_penalty: float) -> RolloutBatch:
    """The batch-wide step of collection, run once on the whole batch (never on a shard):
    each step at which a rollout diverged scores ``max(divergence_penalty, worst completed
    loss of the batch)``, so a divergence never looks better than any completed step.

    Workers leave those steps at ``divergence_penalty``; running this on the concatenated
    shards gives the batch one worker would have returned, bit for bit (a max does not
    depend on the order of its terms). Changes ``batch`` in place and returns it.

    Args:
        batch: the whole batch, its diverged steps scored with ``divergence_penalty``.
        divergence_penalty: the workers' penalty (finite, >= 0).
    """
    failed = batch.scored & ~batch.valid
    if failed.any() and batch.valid.any():
        batch.loss[failed] = max(divergence_penalty, float(batch.loss[batch.valid].max()))
    return batch


def merge_shards(shards: Sequence[RolloutBatch], divergence_penalty: float) -> RolloutBatch:
    """The batch of consecutive shards of one request set: concatenated in order, then
    :func:`score_diverged_steps` on the whole.

    Args:
        shards: the workers' batches of consecutive slices of the requests, in order.
        divergence_penalty: the penalty the workers scored diverged steps with.
    """
    return score_diverged_steps(RolloutBatch.concatenate(shards), divergence_penalty)
