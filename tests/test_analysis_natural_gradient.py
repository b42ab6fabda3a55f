"""The natural-gradient learner: its step is F^-1 g with the Gram matrix as Fisher matrix."""

import math

import numpy as np
import pytest

from fbl_drake.analysis import design_gram
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import make_learner
from fbl_drake.learning.natural_gradient import (
    NaturalGradient,
    NaturalGradientConfig,
    natural_gradient_step,
)
from fbl_drake.learning.rollout_requests import RolloutRequests


def test_step_is_the_hand_computed_inverse_fisher_times_gradient():
    # Two steps, psi = (1, 0) and (0, 2), one input, u - u_hat = 1 at both, advantages +1
    # and -1, sigma = 1: g = E[A psi r] = (0.5, -1); F = E[psi psi^T] = diag(0.5, 2);
    # F^-1 g = (1, -0.5); n^T F n = 1, so for max_kl = 0.5, eta = sqrt(2 * 0.5 / 1) = 1.
    psi = np.array([[1.0, 0.0], [0.0, 2.0]])
    step, metrics = natural_gradient_step(
        psi, np.ones((2, 1)), np.array([1.0, -1.0]), sigma=1.0, max_kl=0.5, damping=1e-14
    )
    np.testing.assert_allclose(step, [1.0, -0.5], rtol=1e-12)
    assert metrics["eta"] == pytest.approx(1.0) and metrics["kl"] == pytest.approx(0.5)
    assert metrics["grad_norm"] == pytest.approx(math.hypot(0.5, 1.0))
    # sigma = 2 scales g and F by 1/4: the direction is the same, eta = sqrt(2 * 0.5 / 0.25).
    step2, metrics2 = natural_gradient_step(
        psi, np.ones((2, 1)), np.array([1.0, -1.0]), sigma=2.0, max_kl=0.5, damping=1e-14
    )
    np.testing.assert_allclose(step2, [2.0, -1.0], rtol=1e-12)
    assert metrics2["kl"] == pytest.approx(0.5)


def test_a_sigma_per_input_is_the_block_diagonal_fisher_step():
    # Input i's Fisher block is G / sigma_i²: the step is the dense one on the block-diagonal
    # F = diag(G / s1², G / s2²) with damping relative to each block's trace.
    rng = np.random.default_rng(3)
    psi, residual, advantage = (
        rng.normal(size=(40, 3)),
        rng.normal(size=(40, 2)),
        rng.normal(size=40),
    )
    sigmas, damping = np.array([0.5, 2.0]), 1e-3
    step, metrics = natural_gradient_step(psi, residual, advantage, sigmas, 0.01, damping)
    G = psi.T @ psi / 40
    expected, curvature = [], 0.0
    for i, s in enumerate(sigmas):
        g = (psi * advantage[:, None]).T @ residual[:, i] / (40 * s**2)
        F = G / s**2
        n = np.linalg.solve(F + damping * np.trace(F) / 3 * np.eye(3), g)
        expected.append(n)
        curvature += n @ F @ n
    eta = math.sqrt(2 * 0.01 / curvature)
    np.testing.assert_allclose(step, eta * np.concatenate(expected), rtol=1e-10)
    assert metrics["kl"] == pytest.approx(0.01)
    # Equal entries take the one-sigma path exactly.
    same, _ = natural_gradient_step(psi, residual, advantage, np.array([0.7, 0.7]), 0.01, damping)
    scalar, _ = natural_gradient_step(psi, residual, advantage, 0.7, 0.01, damping)
    assert np.array_equal(same, scalar)


PROBLEM_OVERRIDES = ["basis=rbf", "basis.num_functions=10"]


def test_learner_update_is_the_step_on_its_batch_with_the_gram_as_fisher(problem):
    config = NaturalGradientConfig(epochs=2, rollouts_per_epoch=6, max_kl=0.02)
    learner = NaturalGradient(problem, config, seed=3)
    batch = learner.collect_rollouts()
    before = learner.theta.copy()
    metrics = learner.update(batch)
    mask = batch.scored
    x, v = batch.x[:, :-1][mask], batch.v[mask]
    psi = problem.parameterization.design(x, v)
    # The Fisher matrix of each output's block is the design Gram matrix over sigma².
    fisher = design_gram(problem.parameterization, x, v) / config.sigma**2
    delta = (learner.theta - before).reshape(problem.num_inputs, -1)
    kl = 0.5 * sum(d @ fisher @ d for d in delta)
    assert kl == pytest.approx(config.max_kl, rel=1e-9) and metrics["kl"] == pytest.approx(kl)
    advantage = -batch.loss[mask] + np.mean(batch.loss[mask])
    advantage /= np.std(advantage) + 1e-12
    g = (
        (psi * advantage[:, None]).T
        @ (batch.u[mask] - batch.u_hat[mask])
        / (len(psi) * config.sigma**2)
    )
    damped = fisher + config.damping * np.trace(fisher) / len(fisher) * np.eye(len(fisher))
    direction = np.linalg.solve(damped, g).T  # (q, D)
    np.testing.assert_allclose(delta / np.linalg.norm(delta), direction / np.linalg.norm(direction), rtol=1e-9, atol=1e-12)  # fmt: skip


def test_natural_gradient_is_a_learner_of_the_config_and_deterministic(problem):
    config = load_config(
        overrides=[
            "learner=natural-gradient",
            "basis=rbf",
            "basis.num_functions=10",
            "learner.epochs=2",
            "learner.rollouts_per_epoch=5",
        ]
    )
    first, second = make_learner(config, problem), make_learner(config, problem)
    assert isinstance(first, NaturalGradient)
    first.learn()
    second.learn()
    np.testing.assert_array_equal(first.theta, second.theta)
    assert first.epoch == 2 and np.any(first.theta != 0)


def test_bad_settings_and_nonlinear_corrections_are_rejected(problem):
    with pytest.raises(ValueError, match="learner.max_kl"):
        NaturalGradient(problem, NaturalGradientConfig(max_kl=0.0))
    with pytest.raises(ValueError, match="natural_gradient.damping"):
        load_config(overrides=["natural_gradient.damping=-1"])  # the old block: named too
    with pytest.raises(ValueError, match="learner.damping"):
        load_config(overrides=["learner=natural-gradient", "learner.damping=-1"])


def test_natural_gradient_lowers_the_loss_on_a_small_budget(problem):
    learner = NaturalGradient(
        problem, NaturalGradientConfig(epochs=15, rollouts_per_epoch=20), seed=0
    )
    requests = RolloutRequests.sample(np.random.default_rng(8), problem.state_box, 100, 1, 2)
    worker = problem.make_worker("learned")
    before = worker.collect(learner.theta, requests).loss.mean()
    learner.learn()
    after = worker.collect(learner.theta, requests).loss.mean()
    assert after < 0.9 * before


def test_running_fisher_average_and_its_checkpoint(problem, tmp_path):
    config = NaturalGradientConfig(epochs=2, rollouts_per_epoch=5, fisher_decay=0.75)
    learner = NaturalGradient(problem, config, seed=1)
    grams = []
    for _ in range(2):
        batch = learner.collect_rollouts()
        mask = batch.scored
        grams.append(design_gram(problem.parameterization, batch.x[:, :-1][mask], batch.v[mask]))
        learner.update(batch)
        learner.epoch += 1
    np.testing.assert_allclose(learner._gram, 0.75 * grams[0] + 0.25 * grams[1], rtol=1e-12)
    learner.save(tmp_path / "checkpoint.pt")
    restored = NaturalGradient(problem, config, seed=1)
    restored.load(tmp_path / "checkpoint.pt")
    np.testing.assert_array_equal(restored._gram, learner._gram)
    with pytest.raises(ValueError, match="fisher_decay"):
        NaturalGradient(problem, NaturalGradientConfig(fisher_decay=1.0))
