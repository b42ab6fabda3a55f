"""Rollout requests and the serial rollout worker: shapes, sampling, determinism, divergence."""

import functools
import multiprocessing
import time
from dataclasses import fields

import numpy as np
import pytest
from batch_helpers import assert_batches_identical, requests_for

from fbl_drake.learning.divergence_stop import DivergenceStop, LearningDiverged
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import (
    RolloutRequests,
    sample_unit_ball,
    scaled_into_ball,
    step_within_ball,
)
from fbl_drake.learning.rollout_worker import SerialRolloutWorker

R, N, Q, NX = 4, 5, 2, 4  # rollouts, steps, inputs, states of the double pendulum
PENALTY = 100.0
#: Seconds a spawned child may take to import pydrake and torch and build its diagram.
STARTUP_TIMEOUT_S = 120.0


PROBLEM_OVERRIDES = ["basis=rbf", "basis.num_functions=10", "seed=3"]


@pytest.fixture(scope="module")
def worker(problem):
    return problem.make_worker("learned")


requests_for = functools.partial(requests_for, num_rollouts=R)


# RolloutRequests ---------------------------------------------------------------------------


def test_sample_shapes_and_ranges(problem):
    requests = requests_for(problem, seed=0, num_rollouts=7, noise_std=0.3)
    assert requests.x0.shape == (7, NX)
    assert requests.v.shape == requests.w.shape == (7, N, Q)
    assert (requests.num_rollouts, requests.num_steps) == (7, N)
    box = problem.state_box
    assert np.all(requests.x0 >= np.asarray(box.low)) and np.all(
        requests.x0 <= np.asarray(box.high)
    )
    assert np.all(np.linalg.norm(requests.v, axis=-1) <= 1.0)
    no_noise = requests_for(problem, seed=0, num_rollouts=7)
    assert np.all(no_noise.w == 0.0)


def test_noise_has_the_requested_standard_deviation(problem):
    rng = np.random.default_rng(11)
    requests = RolloutRequests.sample(rng, problem.state_box, 2000, N, Q, noise_std=0.3)
    # 20000 draws: the sample std of N(0, 0.09) is within 0.3 * 3 / sqrt(2 * 20000) ~ 0.005.
    assert np.std(requests.w) == pytest.approx(0.3, abs=0.01)
    assert abs(np.mean(requests.w)) < 0.01


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_unit_ball_samples_are_inside_and_uniform(dim):
    rng = np.random.default_rng(100 + dim)
    m = 40000
    v = sample_unit_ball(rng, (m,), dim)
    assert v.shape == (m, dim)
    radius2 = np.sum(v**2, axis=-1)
    assert np.all(radius2 <= 1.0 + 1e-12)
    # Uniform in the ball: |v|^2 = U^(2/d), mean d/(d+2), variance d/(d+4) - (d/(d+2))^2;
    # the standard error at 40000 samples is below 0.0015, the tolerance is over 5 of them.
    assert np.mean(radius2) == pytest.approx(dim / (dim + 2), abs=0.008)
    # Half the radius holds (1/2)^d of the volume.
    assert np.mean(radius2 <= 0.25) == pytest.approx(0.5**dim, abs=0.01)
    # No preferred direction.
    assert np.all(np.abs(v.mean(axis=0)) < 0.01)


def test_a_step_within_the_ball_keeps_the_base_and_shortens_the_step():
    radius = 3.0
    base, step = np.array([1.0, 0.0, 0.0]), np.array([0.0, 4.0, 0.0])
    inside = step_within_ball(base, 0.5 * step, radius)
    np.testing.assert_array_equal(inside, base + 0.5 * step)  # room: the whole step
    shortened = step_within_ball(base, step, radius)
    assert np.linalg.norm(shortened) == pytest.approx(radius, rel=1e-12)
    np.testing.assert_allclose(shortened, [1.0, np.sqrt(8.0), 0.0], rtol=1e-12)
    outside = np.array([0.0, 0.0, 3.5])
    np.testing.assert_array_equal(step_within_ball(outside, step, radius), outside)
    # Points along the last axis: each row as alone.
    rng = np.random.default_rng(0)
    bases, steps = rng.normal(size=(200, 7)) * 1.5, 3 * sample_unit_ball(rng, (200,), 7)
    rows = step_within_ball(bases, steps, radius)
    for row, b, s in zip(rows, bases, steps, strict=True):
        np.testing.assert_allclose(row, step_within_ball(b, s, radius), rtol=1e-12, atol=1e-12)
    norms = np.linalg.norm(rows, axis=1)
    base_norms = np.linalg.norm(bases, axis=1)
    assert np.all(norms <= np.maximum(radius, base_norms) + 1e-12)
    np.testing.assert_allclose(scaled_into_ball(bases, radius), bases * np.minimum(
        1.0, radius / base_norms)[:, None], rtol=1e-12)  # fmt: skip


def test_sample_is_reproducible_from_the_seed(problem):
    a, b = requests_for(problem, seed=5), requests_for(problem, seed=5)
    c = requests_for(problem, seed=6)
    for name in ("x0", "v", "w"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.x0, c.x0)
    assert not np.array_equal(a.v, c.v)


@pytest.mark.parametrize("name", ["x0", "v", "w"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_requests_raise_naming_the_array(name, bad):
    arrays = {"x0": np.zeros((2, NX)), "v": np.zeros((2, N, Q)), "w": np.zeros((2, N, Q))}
    arrays[name].flat[1] = bad
    with pytest.raises(ValueError, match=rf"\b{name}\b.*non-finite"):
        RolloutRequests(**arrays)


def test_inconsistent_request_shapes_raise():
    with pytest.raises(ValueError, match="one R and N"):
        RolloutRequests(np.zeros((2, NX)), np.zeros((2, N, Q)), np.zeros((2, N + 1, Q)))
    with pytest.raises(ValueError, match=r"w of 1 inputs \(m\) for v of 2 outputs \(q\)"):
        RolloutRequests(np.zeros((2, NX)), np.zeros((2, N, Q)), np.zeros((2, N, 1)))
    with pytest.raises(ValueError, match="rollouts"):
        RolloutRequests(np.zeros((3, NX)), np.zeros((2, N, Q)), np.zeros((2, N, Q)))
    with pytest.raises(ValueError, match="x0"):
        RolloutRequests(np.zeros(NX), np.zeros((1, N, Q)), np.zeros((1, N, Q)))


# SerialRolloutWorker ------------------------------------------------------------------------


def test_batch_shapes_losses_and_transitions(problem, worker):
    requests = requests_for(problem, seed=1, noise_std=0.2)
    theta = problem.parameterization.initial_parameters()
    batch = worker.collect(theta, requests)
    assert batch.x.shape == (R, N + 1, NX)
    assert batch.v.shape == batch.u_hat.shape == batch.u.shape == (R, N, Q)
    assert batch.loss.shape == batch.valid.shape == batch.scored.shape == (R, N)
    assert batch.diverged.shape == (R,)
    assert batch.num_rollouts == R
    assert batch.valid.all() and batch.scored.all() and not batch.diverged.any()
    assert np.all(np.isfinite(batch.loss)) and np.all(batch.loss > 0)
    assert np.all(np.isfinite(batch.x)) and np.all(np.isfinite(batch.u))
    np.testing.assert_array_equal(batch.x[:, 0], requests.x0)
    np.testing.assert_array_equal(batch.v, requests.v)
    # The applied (held) input is the policy mean plus the requested noise.
    np.testing.assert_allclose(batch.u - batch.u_hat, requests.w, atol=1e-9)

    t = batch.transitions()
    assert batch.num_transitions == R * N
    assert set(t) == {"x", "x_next", "v", "u_hat", "u", "loss"}
    for name, width in (("x", NX), ("x_next", NX), ("v", Q), ("u_hat", Q), ("u", Q)):
        assert t[name].shape == (R * N, width), name
    assert t["loss"].shape == (R * N,)
    np.testing.assert_array_equal(t["x_next"], batch.x[:, 1:].reshape(-1, NX))
    np.testing.assert_array_equal(t["x"], batch.x[:, :-1].reshape(-1, NX))


def test_fresh_workers_give_bit_identical_batches(problem):
    requests = requests_for(problem, seed=2, noise_std=0.5)
    theta = np.random.default_rng(0).normal(0.0, 0.5, problem.parameterization.num_parameters)
    first = problem.make_worker("learned").collect(theta, requests)
    second = problem.make_worker("learned").collect(theta, requests)
    assert_batches_identical(first, second)


def test_same_requests_twice_on_one_worker_give_bit_identical_batches(problem, worker):
    # Regression: the reused Simulator once kept the integrator's step size from the previous
    # rollout, so repeated requests differed by 1e-7.
    requests = requests_for(problem, seed=2, noise_std=0.5)
    theta = np.random.default_rng(0).normal(0.0, 0.5, problem.parameterization.num_parameters)
    first = worker.collect(theta, requests)
    worker.collect(np.zeros_like(theta), requests_for(problem, seed=3))  # something else between
    assert_batches_identical(first, worker.collect(theta, requests))


def test_a_rollout_does_not_depend_on_its_place_in_the_batch(problem, worker):
    requests = requests_for(problem, seed=2, noise_std=0.5)
    theta = np.random.default_rng(0).normal(0.0, 0.5, problem.parameterization.num_parameters)
    batch = worker.collect(theta, requests)
    alone = worker.collect(
        theta, RolloutRequests(requests.x0[2:3], requests.v[2:3], requests.w[2:3])
    )
    for f in fields(RolloutBatch):
        np.testing.assert_array_equal(getattr(alone, f.name)[0], getattr(batch, f.name)[2])


def test_a_correction_changes_the_batch(problem, worker):
    requests = requests_for(problem, seed=2)
    zero = worker.collect(problem.parameterization.initial_parameters(), requests)
    theta = np.full(problem.parameterization.num_parameters, 0.5)
    other = worker.collect(theta, requests)
    np.testing.assert_array_equal(zero.x[:, 0], other.x[:, 0])
    assert not np.allclose(zero.u_hat, other.u_hat)


def test_theta_none_means_the_built_correction_whatever_ran_before(problem):
    # Regression: collect(None, ...) once reused the theta of the previous collect.
    requests = requests_for(problem, seed=4)
    used = problem.make_worker("learned")
    used.collect(np.full(problem.parameterization.num_parameters, 10.0), requests)
    fresh = problem.make_worker("learned")
    assert_batches_identical(used.collect(None, requests), fresh.collect(None, requests))
    zero = problem.parameterization.initial_parameters()  # linear bases: a zero correction
    assert_batches_identical(used.collect(None, requests), used.collect(zero, requests))


def test_wrong_size_requests_raise(problem, worker):
    theta = problem.parameterization.initial_parameters()
    with pytest.raises(ValueError, match=r"\(n, q, m\) = \(3, 2, 2\)"):
        worker.collect(
            theta, RolloutRequests(np.zeros((1, 3)), np.zeros((1, N, Q)), np.zeros((1, N, Q)))
        )
    with pytest.raises(ValueError, match=r"\(n, q, m\) = \(4, 3, 3\)"):
        worker.collect(
            theta, RolloutRequests(np.zeros((1, NX)), np.zeros((1, N, 3)), np.zeros((1, N, 3)))
        )
    too_long = np.zeros((1, N + 1, Q))
    with pytest.raises(ValueError, match="steps"):
        worker.collect(theta, RolloutRequests(np.zeros((1, NX)), too_long, too_long))


def test_wrong_size_theta_raises(problem, worker):
    with pytest.raises(ValueError, match="theta"):
        worker.collect(np.zeros(3), requests_for(problem, seed=0))


def test_theta_for_a_diagram_without_correction_raises(problem):
    nominal = problem.make_worker("nominal")
    with pytest.raises(ValueError, match="no learned correction"):
        nominal.collect(problem.parameterization.initial_parameters(), requests_for(problem, 0))
    batch = nominal.collect(None, requests_for(problem, 0))
    assert batch.valid.all()


def test_bad_worker_settings_raise(problem):
    training = problem.build_training_diagram("nominal")
    with pytest.raises(ValueError, match="divergence_penalty"):
        SerialRolloutWorker(training, divergence_penalty=float("inf"))
    with pytest.raises(ValueError, match="integrator_accuracy"):
        SerialRolloutWorker(training, integrator_accuracy=0.0)


# Divergence -------------------------------------------------------------------------------
#
# With theta = 30 the pendulum spins up to rates of 10..50 rad/s within 5 steps; a worker
# whose state_bound is 10 counts that as divergence, quickly and deterministically (measured
# with requests of seed 0: rollouts 0 and 3 diverge, at steps 1 and 0).

BIG_THETA = 30.0


@pytest.fixture
def tight_worker(problem):
    return SerialRolloutWorker(
        problem.build_training_diagram("learned"), divergence_penalty=PENALTY, state_bound=10.0
    )


def test_a_diverging_rollout_is_scored_with_the_penalty(problem, tight_worker):
    requests = requests_for(problem, seed=0)
    theta = np.full(problem.parameterization.num_parameters, BIG_THETA)
    batch = tight_worker.collect(theta, requests)
    diverged = batch.diverged
    assert diverged.any() and diverged.sum() < R, "the seed gives a mix of rollouts"
    for r in range(R):
        completed = int(batch.valid[r].sum())
        # valid is a prefix: the steps before the failure.
        assert batch.valid[r, :completed].all() and not batch.valid[r, completed:].any()
        assert np.all(np.isfinite(batch.loss[r, :completed]))
        assert np.all(np.abs(batch.x[r, : completed + 1]) < 10.0)
        if not diverged[r]:
            assert completed == N and batch.scored[r].all()
            continue
        assert completed < N
        # The penalty, or the batch's worst completed loss if that is worse.
        assert batch.loss[r, completed] == max(PENALTY, batch.loss[batch.valid].max())
        assert batch.loss[r, completed] >= batch.loss[batch.valid].max()
        assert batch.scored[r, : completed + 1].all() and not batch.scored[r, completed + 1 :].any()
        assert np.all(np.isfinite(batch.u_hat[r, : completed + 1]))
        assert np.all(np.isnan(batch.loss[r, completed + 1 :]))
    scored_loss = batch.loss[batch.scored]
    assert np.all(np.isfinite(scored_loss))
    assert batch.num_transitions == int(batch.valid.sum())
    assert len(batch.transitions()["x"]) == batch.num_transitions
    # The same requests diverge the same way.
    assert_batches_identical(batch, tight_worker.collect(theta, requests))


@pytest.mark.parametrize("learner_name", ["reinforce", "least-squares"])
def test_learners_update_from_a_batch_with_diverged_rollouts(problem, tight_worker, learner_name):
    if learner_name == "reinforce":
        config = ReinforceConfig(epochs=1, rollouts_per_epoch=8, sigma=0.5, sigma_final=0.5)
        learner = Reinforce(problem, config, worker=tight_worker, seed=0)
    else:
        config = LeastSquaresConfig(rounds=1, rollouts_per_round=8)
        learner = LeastSquares(problem, config, worker=tight_worker, seed=0)
    start = np.full(problem.parameterization.num_parameters, BIG_THETA)
    learner.theta = start.copy()
    history = learner.learn(1)
    assert learner.epoch == 1 and len(history) == 1
    assert 0 < history[0]["diverged"] < 8
    assert history[0]["transitions"] > 0
    assert np.isfinite(history[0]["batch_loss"])
    assert np.all(np.isfinite(learner.theta))
    assert not np.array_equal(learner.theta, start)


def test_least_squares_survives_a_round_without_valid_transitions(problem):
    # Regression: LeastSquares.relabel once crashed on zero transitions ("operands could not
    # be broadcast together with shapes (0,2) (0,)").
    everything_diverges = SerialRolloutWorker(
        problem.build_training_diagram("learned"), state_bound=1e-3
    )
    config = LeastSquaresConfig(rounds=2, rollouts_per_round=R)
    learner = LeastSquares(problem, config, worker=everything_diverges, seed=0)
    # With nothing to fit the run stops after the round, as diverging.
    with pytest.raises(LearningDiverged, match="0 transitions are stored .* nothing to fit"):
        learner.learn()
    assert learner.epoch == 1
    assert learner.history[0]["diverged"] == R and learner.history[0]["transitions"] == 0
    np.testing.assert_array_equal(learner.theta, problem.parameterization.initial_parameters())
    # The stop switched off, the rounds go on.
    learner = LeastSquares(
        problem, config, worker=everything_diverges, seed=0,
        divergence_stop=DivergenceStop(enabled=False),
    )  # fmt: skip
    assert [row["transitions"] for row in learner.learn()] == [0, 0]


def test_reinforce_survives_a_batch_without_valid_transitions(problem):
    everything_diverges = SerialRolloutWorker(
        problem.build_training_diagram("learned"), state_bound=1e-3
    )
    config = ReinforceConfig(epochs=1, rollouts_per_epoch=R)
    learner = Reinforce(problem, config, worker=everything_diverges, seed=0)
    history = learner.learn(1)
    assert history[0]["diverged"] == R and history[0]["transitions"] == 0
    assert history[0]["batch_loss"] == float("inf")  # no valid step to average
    # Every scored step holds the same penalty: no advantage, so theta stays where it was.
    np.testing.assert_array_equal(learner.theta, problem.parameterization.initial_parameters())


def _collect_and_update_in_child(conn, problem, theta, requests):
    # A spawned child imports everything afresh and builds its own worker (pydrake objects
    # do not pickle; the problem does). It reports when it is ready, then the result and
    # how long collection and the update took.
    worker = problem.make_worker("learned")
    learner = Reinforce(problem, ReinforceConfig(epochs=1, rollouts_per_epoch=2), worker=worker)
    conn.send("ready")
    start = time.perf_counter()
    batch = worker.collect(theta, requests)
    learner.theta = theta.copy()
    learner.update(batch)
    conn.send((batch, learner.theta, time.perf_counter() - start))
    conn.close()


def collect_and_update_with_timeout(problem, theta, requests, timeout_s: float):
    """``collect`` and a REINFORCE update from its batch, in a child process, so a rollout
    that never ends fails the test instead of hanging it.

    The child is started with ``spawn``, never ``fork``: a forked child that runs torch
    after the parent has run autograd hangs for ever (docs/architecture.md). Start-up
    (imports, building the diagram) is not timed: the child says when it is ready, and
    only then does ``timeout_s`` start. Returns (batch, theta after the update,
    seconds taken), or None on timeout."""
    context = multiprocessing.get_context("spawn")
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(
        target=_collect_and_update_in_child, args=(sender, problem, theta, requests)
    )
    child.start()
    sender.close()
    try:
        if not receiver.poll(STARTUP_TIMEOUT_S):
            raise AssertionError(f"child process did not start within {STARTUP_TIMEOUT_S} s")
        assert receiver.recv() == "ready"
        return receiver.recv() if receiver.poll(timeout_s) else None
    finally:
        child.kill()
        child.join()


@pytest.mark.parametrize("case", ["theta=1e8", "rates=1e7"])
def test_violent_divergence_is_handled_quickly(problem, case):
    # Regression: without a minimum step size the error-controlled integrator crept along
    # at tiny steps for minutes (one rollout with rates 1e7 did not end in 200 s).
    requests = requests_for(problem, seed=0, num_rollouts=2)
    theta = problem.parameterization.initial_parameters()
    if case == "theta=1e8":
        theta = np.full_like(theta, 1e8)
    else:
        x0 = requests.x0.copy()
        x0[0, 2:] = 1e7
        requests = RolloutRequests(x0, requests.v, requests.w)
    result = collect_and_update_with_timeout(problem, theta, requests, timeout_s=10.0)
    assert result is not None, f"collect with {case} did not return within 10 s"
    batch, updated, _ = result
    assert batch.diverged[0]
    completed = int(batch.valid[0].sum())
    assert batch.loss[0, completed] == problem.divergence_penalty
    assert np.all(np.isfinite(batch.loss[batch.scored]))
    assert np.all(np.isfinite(updated))
