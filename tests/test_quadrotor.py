"""The quadrotor family: derived relative degree, decoupling matrix, singular sets, the
ideal controller at the loss floor, and least squares end to end on a small budget."""

import math

import numpy as np
import pytest

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import Evaluator, track
from fbl_drake.experiments.train_job import build_problem, make_learner
from fbl_drake.plants import QuadrotorFactory
from fbl_drake.plants.quadrotor_plant import QuadrotorParams

HOVER = np.array([0, 0, 0, 0, 0, 0, 0, 0, 0, 9.81, 0, 0, 0, 0], float)


@pytest.fixture(scope="module", params=["paper", "rigid-body"])
def factory(request):
    return QuadrotorFactory(request.param)


def test_relative_degree_is_4_4_4_2_and_xi_is_nonlinear(factory):
    linearization = factory.linearization(factory.true_params())
    assert linearization.relative_degree == (4, 4, 4, 2)
    assert linearization.xi_matrix is None  # accelerations and jerks depend on angles
    # At hover xi is the position, zero velocity, acceleration and jerk, yaw and its rate.
    x = HOVER.copy()
    x[[0, 1, 2, 5]] = [1.0, -2.0, 3.0, 0.4]
    expected = np.zeros(14)
    expected[[0, 4, 8, 12]] = [1.0, -2.0, 3.0, 0.4]
    np.testing.assert_allclose(factory.xi_map().xi(x), expected, atol=1e-12)


def test_xi_of_many_states_equals_one_state_calls(factory):
    """The batched xi (numpy, what the C++ form's loss evaluates after a rollout) against
    the one-state path (math, what the Python block evaluates in a rollout)."""
    xi_map = factory.xi_map()
    states = factory.default_state_box().sample(np.random.default_rng(7), 26)
    batch = xi_map.xi(states)
    assert batch.shape == (26, 14)
    np.testing.assert_allclose(xi_map.xi(states.reshape(2, 13, 14)), batch.reshape(2, 13, 14))
    for x, xi in zip(states, batch, strict=True):
        np.testing.assert_allclose(xi, xi_map.xi(x), rtol=1e-13, atol=1e-13)


def test_decoupling_determinant_matches_the_closed_form(factory):
    # det A = -zeta^2 cos(roll) / (Ix Iy Iz m^3), and / cos(pitch) for Euler-angle kinematics.
    params = QuadrotorParams(m=1.3, Ix=0.8, Iy=1.1, Iz=1.5)
    linearization = factory.linearization(params)
    for x in factory.default_state_box().sample(np.random.default_rng(3), 5):
        _, A = linearization.drift_and_decoupling(x)
        zeta, pitch, roll = x[9], x[3], x[4]
        expected = -(zeta**2) * math.cos(roll) / (0.8 * 1.1 * 1.5 * 1.3**3)
        if factory.attitude == "rigid-body":
            expected /= math.cos(pitch)
        assert np.linalg.det(A) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize(
    "where, index, value",
    [("zero thrust", 9, 0.0), ("roll +90°", 4, math.pi / 2), ("roll -90°", 4, -math.pi / 2)],
)
def test_singular_sets_give_bounded_flagged_inputs(factory, where, index, value):
    controller = factory.make_controller(factory.true_params())
    x = HOVER.copy()
    x[index] = value
    u = controller.CalcControl(x, np.ones(4))
    assert np.all(np.isfinite(u)), where
    assert np.max(np.abs(u)) < 1e8, where
    assert controller.IsRegularized(x) and controller.RegularizedStates(x[None])[0], where
    assert not controller.IsRegularized(HOVER)


def test_pitch_90_is_singular_only_for_euler_angle_kinematics(factory):
    controller = factory.make_controller(factory.true_params())
    x = HOVER.copy()
    x[3] = math.pi / 2
    u = controller.CalcControl(x, np.ones(4))
    assert np.all(np.isfinite(u))
    assert controller.IsRegularized(x) == (factory.attitude == "rigid-body")


def test_ideal_controller_sits_orders_below_nominal(factory):
    overrides = ["system=quadrotor", f"attitude={factory.attitude}", "evaluation.num_samples=200"]
    problem = build_problem(load_config(overrides=overrides))
    evaluator = Evaluator(problem, load_config(overrides=overrides).evaluation)
    ideal, nominal = evaluator.mean_loss("ideal"), evaluator.mean_loss("nominal")
    # Measured (paper attitude): 1.3e-3 of the nominal's; the hold sets that floor.
    assert ideal / nominal < 5e-3


def test_least_squares_learns_and_tracks_on_a_small_budget():
    overrides = [
        "system=quadrotor",
        "learner.rounds=2",
        "learner.rollouts_per_round=60",
        "basis.degree=2",
        "evaluation.num_samples=200",
        "tracking.duration=3.0",
    ]
    config = load_config(overrides=overrides)
    problem = build_problem(config)
    learner = make_learner(config, problem)
    history = learner.learn()
    assert sum(h["regularized"] for h in history) == 0
    losses = Evaluator(problem, config.evaluation).evaluate(learner.theta)
    # Measured: 0.20 of the nominal loss from 3,000 transitions (degree 3 and 18,750
    # transitions reach 1.2e-3: bench/quadrotor.py).
    assert losses.normalised < 0.4
    learned = track(problem, "learned", learner.theta, config.tracking).rms_error
    nominal = track(problem, "nominal", None, config.tracking).rms_error
    print(
        f"normalised {losses.normalised:.3g}, tracking RMS learned {learned:.3g} nominal {nominal:.3g}"
    )
    assert learned < 0.5 * nominal


def test_bad_settings_are_clear_errors():
    with pytest.raises(ValueError, match="attitude 'upside-down' unknown"):
        QuadrotorFactory("upside-down")
    with pytest.raises(ValueError, match="rate_limit must be finite"):
        QuadrotorFactory(rate_limit=-1.0)
    with pytest.raises(ValueError, match="attitude 'sideways' unknown"):
        load_config(overrides=["system=quadrotor", "attitude=sideways"])


def test_same_seed_gives_the_same_theta():
    overrides = [
        "system=quadrotor",
        "learner.rounds=1",
        "learner.rollouts_per_round=20",
        "learner.noise_std=0.3",
        "basis.degree=1",
    ]
    thetas = []
    for _ in range(2):
        config = load_config(overrides=overrides)
        learner = make_learner(config, build_problem(config))
        learner.learn()
        thetas.append(learner.theta)
    np.testing.assert_array_equal(thetas[0], thetas[1])
    assert np.any(thetas[0] != 0)
