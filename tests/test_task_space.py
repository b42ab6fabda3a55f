"""The task-space linearization of the arm's hand, its controller and the circle reference."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from fbl_drake.linearization.task_space_linearization import (
    TaskSpaceLinearization,
    check_task_space_derivatives,
)
from fbl_drake.plants.arm_hand import HAND_FRAME, ArmHandFactory, MakeHandLinearization
from fbl_drake.plants.arm_plant import ArmFrictionForces, ArmParams, MakeArmModel
from fbl_drake.systems.circle_reference import CircleReference, circle_axes
from fbl_drake.systems.task_space_linearizing_controller import (
    PostureTask,
    TaskSpaceLinearizingController,
)

#: A posture where the hand's Jacobian loses rank (s_min / s_max ~ 1e-13): the elbow (e1)
#: folded back onto the shoulder and the forearm aligned, found by minimising J's least
#: singular value from q = 0 (Nelder-Mead); the test checks that it is singular.
SINGULAR_POSTURE = (0.200490893, -0.321384075, -6.91448877e-12, 0.160415868, 4.23116508e-11,
                    0.0267108970, 0.100547482)  # fmt: skip


@pytest.fixture(scope="module")
def factory() -> ArmHandFactory:
    return ArmHandFactory()


@pytest.fixture(scope="module")
def true_rigid_body(factory) -> ArmParams:
    return factory.true_params().rigid_body()


def states(factory, count, seed):
    return factory.default_state_box().sample(np.random.default_rng(seed), count)


@pytest.mark.parametrize("model", ["true", "nominal"])
def test_b_and_a_agree_with_the_plants_own_derivatives_to_1e_6(factory, true_rigid_body, model):
    params = true_rigid_body if model == "true" else ArmParams()
    linearization = MakeHandLinearization(params)
    # Inside the effort limits (20 N·m at the wrist), which the plant's actuation clamps to.
    inputs = np.random.default_rng(3).uniform(-15.0, 15.0, size=(3, 7))
    errors = check_task_space_derivatives(
        linearization, MakeArmModel(params), states(factory, 4, 1), inputs,
        generalized_forces=ArmFrictionForces(params),
    )  # fmt: skip
    assert errors["max"] <= 1e-6, errors
    # The check can fail: the friction left out of the linearization is seen.
    if model == "true":
        frictionless = TaskSpaceLinearization(MakeArmModel(params), HAND_FRAME)
        wrong = check_task_space_derivatives(
            frictionless, MakeArmModel(params), states(factory, 2, 1), inputs,
            generalized_forces=ArmFrictionForces(params),
        )  # fmt: skip
        assert wrong["drift"] > 1e-3


def test_xi_is_the_hands_position_then_its_rate_per_coordinate(factory, true_rigid_body):
    linearization = MakeHandLinearization(true_rigid_body)
    x = states(factory, 3, 2)
    xi = linearization.xi(x)
    assert xi.shape == (3, 6)
    np.testing.assert_allclose(xi[:, 0::2], linearization.position(x[:, :7]))
    for i in range(3):
        terms = linearization.terms(x[i])
        np.testing.assert_allclose(xi[i, 1::2], terms.jacobian @ x[i, 7:])
    # Inverse: a state with a given xi, near a guess.
    target = xi[0] + np.array([0.02, 0.1, -0.01, 0.0, 0.03, -0.05])
    found = linearization.state_with_xi(target, x[1])
    np.testing.assert_allclose(linearization.xi(found), target, atol=1e-9)
    with pytest.raises(ValueError, match="no posture with the hand at"):
        linearization.state_with_xi(np.array([5.0, 0, 0, 0, 0, 0]), x[1])


@pytest.mark.parametrize("metric", ["inertia", "euclidean"])
def test_the_law_solves_a_u_equals_v_minus_b_with_least_norm(factory, true_rigid_body, metric):
    linearization = MakeHandLinearization(true_rigid_body)
    bare = TaskSpaceLinearizingController(linearization, metric=metric)
    posture = TaskSpaceLinearizingController(linearization, PostureTask(factory.posture_centre),
                                             metric=metric)  # fmt: skip
    rng = np.random.default_rng(4)
    for x in states(factory, 5, 5):
        v = rng.normal(size=3)
        terms = linearization.terms(x)
        b, A, M = terms.drift, terms.decoupling, terms.mass_matrix
        u = bare.CalcControl(x, v)
        np.testing.assert_allclose(A @ u, v - b, atol=1e-9)
        if metric == "euclidean":
            np.testing.assert_allclose(u, np.linalg.pinv(A) @ (v - b), atol=1e-9)
        else:  # the operational-space law J^T Lambda (v - b) (B = I on the arm)
            J = terms.jacobian
            Lambda = np.linalg.inv(J @ np.linalg.solve(M, J.T))
            np.testing.assert_allclose(u, J.T @ Lambda @ (v - b), atol=1e-8)
        # The posture term moves u but not y''.
        with_posture = posture.CalcControl(x, v)
        assert np.linalg.norm(with_posture - u) > 1e-3
        np.testing.assert_allclose(A @ with_posture, v - b, atol=1e-9)
        beta, alpha = posture.CalcDecoupling(x)
        assert alpha.shape == (7, 3) and beta.shape == (7,)
        np.testing.assert_allclose(beta + alpha @ v, with_posture, atol=1e-12)


def test_a_singular_posture_is_regularised_bounded_and_counted(true_rigid_body):
    linearization = MakeHandLinearization(true_rigid_body)
    controller = TaskSpaceLinearizingController(linearization, max_condition=1e3)
    singular = np.concatenate([SINGULAR_POSTURE, np.zeros(7)])
    s = np.linalg.svd(linearization.terms(singular).jacobian, compute_uv=False)
    assert s[-1] / s[0] < 1e-9  # the premise: J has lost rank here
    centre = np.concatenate([ArmHandFactory.posture_centre, np.zeros(7)])
    v = np.array([0.5, -0.5, 0.5])
    sizes = []
    for offset in (0.0, 1e-6, 1e-4, 1e-2):
        x = singular + offset * np.r_[np.ones(7), np.zeros(7)]
        u = controller.CalcControl(x, v)
        assert np.all(np.isfinite(u))
        sizes.append(np.abs(u).max())
    # Bounded as the posture approaches the singularity (an exact inverse grows as 1/s).
    assert max(sizes) < 10 * sizes[-1]
    flags = controller.RegularizedStates(np.stack([singular, centre]))
    assert flags.tolist() == [True, False]
    context = controller.CreateDefaultContext()
    controller.GetInputPort("x").FixValue(context, singular)
    controller.GetInputPort("v").FixValue(context, v)
    assert controller.GetOutputPort("regularized").Eval(context)[0] == 1.0
    assert controller.GetOutputPort("u").Eval(context).shape == (7,)


def test_threads_evaluate_on_their_own_model_contexts(factory, true_rigid_body):
    controller = factory.make_controller(factory.true_params())
    x = states(factory, 40, 6)
    v = np.random.default_rng(7).normal(size=(40, 3))
    serial = np.array([controller.CalcControl(xi, vi) for xi, vi in zip(x, v, strict=True)])
    results = {}

    def run(name, order):
        results[name] = {i: controller.CalcControl(x[i], v[i]) for i in order for _ in (0, 1)}

    threads = [
        threading.Thread(target=run, args=(k, list(range(40))[::step]))
        for k, step in ((0, 1), (1, -1))
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for answers in results.values():
        for i, u in answers.items():
            np.testing.assert_array_equal(u, serial[i])


def test_bad_settings_are_named(true_rigid_body):
    linearization = MakeHandLinearization(true_rigid_body)
    with pytest.raises(ValueError, match="max_condition"):
        TaskSpaceLinearizingController(linearization, max_condition=1.0)
    with pytest.raises(ValueError, match="metric"):
        TaskSpaceLinearizingController(linearization, metric="l1")
    with pytest.raises(ValueError, match="posture rest must be 7"):
        TaskSpaceLinearizingController(linearization, PostureTask((0.0, 0.0)))
    with pytest.raises(ValueError, match="no frame named 'right_foot'"):
        TaskSpaceLinearization(MakeArmModel(), "right_foot")


@pytest.mark.parametrize("normal", [(1.0, 0.0, 0.0), (0.3, -0.5, 0.8), (0.0, 0.0, 2.0)])
def test_the_circle_and_its_derivatives(normal):
    centre, radius, rate = np.array([0.7, -0.6, 0.1]), 0.15, 1.3
    reference = CircleReference((2, 2, 2), centre, radius, rate, normal)
    context = reference.CreateDefaultContext()

    def at(t):
        context.SetTime(t)
        xi = reference.GetOutputPort("xi_d").Eval(context)
        return xi[0::2], xi[1::2], reference.GetOutputPort("feedforward").Eval(context)

    unit = np.asarray(normal) / np.linalg.norm(normal)
    first, second = circle_axes(normal)
    np.testing.assert_allclose(np.cross(first, second), unit, atol=1e-12)
    h = 1e-5
    for t in np.linspace(0.0, 6.0, 7):
        p, dp, ddp = at(t)
        assert abs(np.linalg.norm(p - centre) - radius) < 1e-12
        assert abs((p - centre) @ unit) < 1e-12
        np.testing.assert_allclose(p, centre + radius * (np.cos(rate * t) * first
                                                         + np.sin(rate * t) * second))  # fmt: skip
        (p1, dp1, _), (p0, dp0, _) = at(t + h), at(t - h)
        np.testing.assert_allclose((p1 - p0) / (2 * h), dp, atol=1e-8)
        np.testing.assert_allclose((dp1 - dp0) / (2 * h), ddp, atol=1e-8)
    with pytest.raises(ValueError, match="normal must not be zero"):
        CircleReference(normal=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="radius"):
        CircleReference(radius=-1.0)


def test_a_short_arm_hand_run_learns_and_tracks_the_circle():
    # A reduced budget (1 round of 1,000 one-step rollouts, polynomials of degree 1, a 2 s
    # circle): the library's least squares on the non-square arm (u: 7, v: 3) through the
    # training and tracking diagrams; bench/plants_hand.py has the full budget.
    from fbl_drake.experiments.config import apply_overrides, defaults_for
    from fbl_drake.experiments.evaluation import Evaluator, track_all
    from fbl_drake.experiments.train_job import build_problem, make_learner

    config = apply_overrides(
        defaults_for("arm-hand"),
        ["learner.rounds=1", "learner.rollouts_per_round=1000", "basis.degree=1",
         "tracking.duration=2.0", "evaluation.num_samples=100"],
    )  # fmt: skip
    problem = build_problem(config)
    assert (problem.num_inputs, problem.factory.num_outputs) == (7, 3)
    learner = make_learner(config, problem)
    learner.learn()
    losses = Evaluator(problem, config.evaluation).evaluate(learner.theta)
    # Most of the way from the nominal's held-out loss to the ideal's (the hold and the lag
    # keep the ideal's above zero).
    assert losses.gap_closed > 0.8, losses
    results = track_all(problem, learner.theta, config.tracking, ("ideal", "nominal"))
    for result in results.values():
        assert not result.diverged and result.u.shape[1] == 7 and result.y.shape[1] == 3
    # The ideal law knows the springs and friction: it tracks far better than the nominal.
    assert results["ideal"].rms_error < 0.5 * results["nominal"].rms_error
