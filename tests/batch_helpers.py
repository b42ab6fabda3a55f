"""Rollout requests, batch comparisons and a fixed-rollout loss shared by the worker and
learner tests."""

from dataclasses import fields

import numpy as np

from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import RolloutRequests


def requests_for(problem, seed: int, num_rollouts: int, noise_std: float = 0.0):
    """Seeded requests of ``num_rollouts`` rollouts of ``problem``."""
    rng = np.random.default_rng(seed)
    return RolloutRequests.sample(
        rng, problem.state_box, num_rollouts, problem.num_steps, problem.num_inputs, noise_std
    )


def assert_batches_identical(a: RolloutBatch, b: RolloutBatch) -> None:
    """Every field of the two batches the same, bit for bit (NaN padding included), with the
    same dtype and shape."""
    for f in fields(RolloutBatch):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        np.testing.assert_array_equal(x, y, err_msg=f.name)  # NaN equals NaN here


def fixed_rollout_loss(problem):
    """The mean scored loss of a theta on 100 fixed, noiseless rollouts of ``problem``
    (seed 99, two inputs), as a function of theta."""
    fixed = RolloutRequests.sample(
        np.random.default_rng(99), problem.state_box, 100, problem.num_steps, 2, 0.0
    )
    worker = problem.make_worker("learned")

    def rollout_loss(theta):
        batch = worker.collect(theta, fixed)
        return float(batch.loss[batch.scored].mean())

    return rollout_loss
