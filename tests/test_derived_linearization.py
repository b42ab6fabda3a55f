"""Feedback linearization derived from a plant's own dynamics: gamma, xi, b, A and the
controller built on them, against closed forms, finite differences and inverse dynamics."""

import numpy as np
import pytest
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import SymbolicVectorSystem

from fbl_drake.linearization.derived_linearization import derive_linearization
from fbl_drake.linearization.reference_chains import brunovsky_matrices
from fbl_drake.plant_interface import PlantInputPort
from fbl_drake.plants import DoublePendulumFactory, QuadrotorFactory
from fbl_drake.systems.derived_linearizing_controller import DerivedLinearizingController
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController


@pytest.fixture(scope="module")
def samples(factory):
    return factory.default_state_box().sample(np.random.default_rng(5), 64)


def symbolic_plant(dynamics, n, q):
    """A scalar-convertible plant x' = dynamics(x, u) with its state as output."""
    x, u = MakeVectorVariable(n, "x"), MakeVectorVariable(q, "u")
    return SymbolicVectorSystem(state=x, input=u, dynamics=dynamics(x, u), output=x)


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_double_pendulum_derived_controller_matches_inverse_dynamics(factory, samples, scale):
    params = factory.nominal_params(scale)
    plant = factory.make_plant(params)
    linearization = derive_linearization(plant, factory.output_map, samples)
    assert linearization.relative_degree == (2, 2)
    np.testing.assert_array_equal(linearization.xi_matrix, factory.xi_selector())
    derived = DerivedLinearizingController(linearization)
    multibody = MultibodyLinearizingController(plant)
    rng = np.random.default_rng(1)
    for x in samples[:20]:
        v = rng.normal(size=2)
        np.testing.assert_allclose(
            derived.CalcControl(x, v), multibody.CalcControl(x, v), atol=1e-11
        )
        for mine, theirs in zip(
            derived.CalcDecoupling(x), multibody.CalcDecoupling(x), strict=True
        ):
            np.testing.assert_allclose(mine, theirs, atol=1e-11)


def test_vectorised_calls_equal_one_state_calls(factory, samples):
    linearization = factory.linearization(factory.true_params())
    b, A = linearization.drift_and_decoupling(samples[:5])
    assert b.shape == (5, 2) and A.shape == (5, 2, 2)
    for k in range(5):
        bk, Ak = linearization.drift_and_decoupling(samples[k])
        np.testing.assert_allclose(b[k], bk, rtol=1e-13)
        np.testing.assert_allclose(A[k], Ak, rtol=1e-13)


FACTORIES = {
    "double-pendulum": DoublePendulumFactory,
    "quadrotor-paper": lambda: QuadrotorFactory("paper"),
    "quadrotor-rigid-body": lambda: QuadrotorFactory("rigid-body"),
}


@pytest.mark.parametrize("name", FACTORIES)
def test_xi_derivative_along_a_simulated_trajectory_is_the_chain_of_integrators(name):
    # d/dt xi(x(t)) = A_c xi + B_c (b(x) + A(x) u) for the reference chains (A_c, B_c):
    # checked by central differences of xi along a simulated trajectory under constant u,
    # at random states, on the nominal model (non-unit parameters).
    factory = FACTORIES[name]()
    params = factory.nominal_params(0.6)
    linearization = factory.linearization(params)
    A_c, B_c = brunovsky_matrices(linearization.relative_degree)
    plant = factory.make_plant(params)
    rng = np.random.default_rng(2)
    h = 1e-4
    for x0 in factory.default_state_box().sample(rng, 4):
        u = rng.normal(size=factory.num_outputs)
        simulator = Simulator(plant)
        simulator.get_mutable_integrator().set_target_accuracy(1e-12)
        context = simulator.get_mutable_context()
        context.SetContinuousState(x0)
        PlantInputPort(plant).FixValue(context, u)
        xs = []
        for t in (0.0, h, 2 * h):
            simulator.AdvanceTo(t)
            xs.append(context.get_continuous_state_vector().CopyToVector())
        xi = linearization.xi(np.array(xs))
        rate = (xi[2] - xi[0]) / (2 * h)
        b, A = linearization.drift_and_decoupling(xs[1])
        np.testing.assert_allclose(rate, A_c @ xi[1] + B_c @ (b + A @ u), rtol=1e-5, atol=1e-6)


def test_output_never_reached_by_the_input_is_an_error():
    # x1' = x2, x2' = u1, x3' = -x3, x4' = u2: output x3 is never reached.
    plant = symbolic_plant(lambda x, u: [x[1], u[0], -x[2], u[1]], 4, 2)
    samples = np.random.default_rng(0).uniform(-1, 1, (20, 4))
    with pytest.raises(ValueError, match="output 1 is never reached by the input"):
        derive_linearization(plant, lambda x: [x[0], x[2]], samples)


def test_relative_degree_changing_across_the_set_is_an_error():
    # y = x1 with x1' = x2 * u: the input enters y' where x2 != 0, but not at x2 = 0.
    plant = symbolic_plant(lambda x, u: [x[1] * u[0], -x[1]], 2, 1)
    samples = np.array([[0.5, 1.0], [0.1, 0.0], [-0.3, 2.0]])
    with pytest.raises(ValueError, match="relative degree of output 0 is not defined"):
        derive_linearization(plant, lambda x: [x[0]], samples)


def test_singular_decoupling_on_the_set_is_an_error():
    # y = (x1, x2), x' = (u1 + u2, 2 (u1 + u2), -x3): A has rank one everywhere.
    plant = symbolic_plant(lambda x, u: [u[0] + u[1], 2 * (u[0] + u[1]), -x[2]], 3, 2)
    samples = np.random.default_rng(0).uniform(-1, 1, (10, 3))
    with pytest.raises(ValueError, match="decoupling matrix is singular"):
        derive_linearization(plant, lambda x: [x[0], x[1]], samples)


def test_not_control_affine_is_an_error():
    plant = symbolic_plant(lambda x, u: [u[0] * u[0]], 1, 1)
    with pytest.raises(ValueError, match="not control-affine"):
        derive_linearization(plant, lambda x: [x[0]], np.ones((3, 1)))


def test_wrong_number_of_outputs_and_bad_samples_are_errors(factory, samples):
    plant = factory.make_plant(factory.true_params())
    with pytest.raises(ValueError, match=r"gives 3 outputs.*number of inputs \(2\)"):
        derive_linearization(plant, lambda x: x[:3], samples)
    with pytest.raises(ValueError, match=r"state_samples must have shape"):
        derive_linearization(plant, factory.output_map, samples[:, :3])
    with pytest.raises(ValueError, match="finite"):
        derive_linearization(plant, factory.output_map, np.full((2, 4), np.nan))


def test_nonlinear_xi_and_parameters_rebind():
    # x1' = x2, x2' = -k sin x1 + u, y = sin x1: gamma = 2, xi = (sin x1, x2 cos x1) is
    # nonlinear in x; k is a Context parameter.
    x, u, p = MakeVectorVariable(2, "x"), MakeVectorVariable(1, "u"), MakeVectorVariable(1, "k")
    from pydrake.symbolic import sin

    plant = SymbolicVectorSystem(
        state=x, input=u, parameter=p, dynamics=[x[1], -p[0] * sin(x[0]) + u[0]], output=x
    )
    samples = np.random.default_rng(0).uniform(-1, 1, (10, 2))
    with pytest.raises(ValueError, match="parameters must be finite"):
        derive_linearization(plant, lambda s: [sin(s[0])], samples)  # default k is NaN
    lin = derive_linearization(plant, lambda s: [sin(s[0])], samples, parameters=[2.0])
    assert lin.relative_degree == (2,) and lin.xi_matrix is None
    x0 = np.array([0.3, -0.7])
    np.testing.assert_allclose(lin.xi(x0), [np.sin(0.3), -0.7 * np.cos(0.3)], rtol=1e-14)
    for k in (2.0, 5.0):
        b, A = lin.with_parameters([k]).drift_and_decoupling(x0)
        # y'' = -x2^2 sin x1 + cos x1 (-k sin x1 + u)
        np.testing.assert_allclose(b, [-(0.7**2) * np.sin(0.3) - k * np.cos(0.3) * np.sin(0.3)])
        np.testing.assert_allclose(A, [[np.cos(0.3)]])
    # xi(x) = xi_d solved for x: the nonlinear map inverted from a guess.
    np.testing.assert_allclose(lin.state_with_xi(lin.xi(x0), np.zeros(2)), x0, atol=1e-10)


def test_regularised_near_singular_decoupling_is_bounded_and_reported():
    # y = x1, x1' = x2 u: A(x) = x2, singular at x2 = 0 (outside the derivation's samples).
    plant = symbolic_plant(lambda x, u: [x[1] * u[0], 0 * x[1]], 2, 1)
    lin = derive_linearization(plant, lambda x: [x[0]], np.array([[0.0, 1.0], [0.0, -2.0]]))
    controller = DerivedLinearizingController(lin, max_condition=1e3)
    # A 1x1 matrix has condition 1 unless it is exactly 0: a zero decoupling gives a
    # bounded input, flagged.
    u = controller.CalcControl(np.array([0.0, 0.0]), np.array([1.0]))
    assert np.all(np.isfinite(u)) and controller.IsRegularized(np.array([0.0, 0.0]))
    assert not controller.IsRegularized(np.array([0.0, 1.0]))
    np.testing.assert_allclose(controller.CalcControl(np.array([0.0, 2.0]), np.array([1.0])), [0.5])
    with pytest.raises(ValueError, match="max_condition"):
        DerivedLinearizingController(lin, max_condition=0.5)


def test_regularized_states_are_the_state_by_state_svd_decisions():
    """The batched flags (a Frobenius bound first, the SVD for what it leaves) are the
    SVD's decision state by state, on invertible but badly conditioned states too."""
    factory = QuadrotorFactory("paper")
    controller = factory.make_controller(factory.true_params())
    states = factory.default_state_box().sample(np.random.default_rng(3), 60)
    states[:20, 9] = np.logspace(-12, 0, 20)  # thrust from almost none up
    flags = controller.RegularizedStates(states)
    assert 0 < flags.sum() < 20
    assert flags.tolist() == [controller.IsRegularized(x) for x in states]


def test_decouplings_of_many_states_equal_one_state_calls_floored_or_not():
    factory = QuadrotorFactory("paper")
    controller = factory.make_controller(factory.true_params())
    states = factory.default_state_box().sample(np.random.default_rng(2), 40)
    # At zero thrust A(x) is singular: CalcDecoupling floors its singular values.
    states[:3, 9] = 0.0
    assert controller.RegularizedStates(states).tolist()[:4] == [True, True, True, False]
    beta, alpha = controller.CalcDecouplings(states)
    assert beta.shape == (40, 4) and alpha.shape == (40, 4, 4)
    for k, x in enumerate(states):
        beta_k, alpha_k = controller.CalcDecoupling(x)
        np.testing.assert_array_equal(beta[k], beta_k)
        np.testing.assert_array_equal(alpha[k], alpha_k)
    # The base class's state-by-state version gives the same for any controller.
    pendulum = DoublePendulumFactory()
    multibody = MultibodyLinearizingController(pendulum.make_plant(pendulum.true_params()))
    pendulum_states = pendulum.default_state_box().sample(np.random.default_rng(3), 6)
    beta, alpha = multibody.CalcDecouplings(pendulum_states)
    np.testing.assert_array_equal(alpha[4], multibody.CalcDecoupling(pendulum_states[4])[1])
    assert beta.shape == (6, 2) and alpha.shape == (6, 2, 2)


def test_control_equals_the_truncated_pseudo_inverse_at_every_conditioning():
    # CalcControl decides "regularise or not" without an SVD where a Frobenius bound
    # proves A well conditioned; everywhere it must give the SVD's truncated inverse.
    # Lowering the thrust shrinks two singular values of the quadrotor's A(x): the sweep
    # runs from well conditioned, through the band where the Frobenius bound is above
    # max_condition but the condition number is not, to regularised.
    factory = QuadrotorFactory("paper")
    controller = factory.make_controller(factory.true_params())
    lin, limit = controller.linearization, controller.max_condition
    state = factory.default_state_box().sample(np.random.default_rng(9), 1)[0]
    v = np.array([0.3, -1.2, 0.8, 0.5])
    kinds = set()
    for thrust in np.geomspace(1e-9, 20.0, 400):
        x = state.copy()
        x[9] = thrust
        b, A = lin.drift_and_decoupling(x)
        U, s, Vt = np.linalg.svd(A)
        s_inv = 1.0 / np.maximum(s, s[0] / limit)
        expected = Vt.T @ (s_inv * (U.T @ (v - b)))
        frobenius = np.linalg.norm(A) * np.linalg.norm(np.linalg.inv(A))
        regularised = s[-1] <= s[0] / limit
        kinds.add("regularised" if regularised else "bound" if frobenius >= limit else "fast")
        assert controller.IsRegularized(x) == regularised
        np.testing.assert_allclose(
            controller.CalcControl(x, v), expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max()
        )
    assert kinds == {"fast", "bound", "regularised"}
    # A non-finite state gives a non-finite input (the worker counts a divergence).
    x = state.copy()
    x[3] = np.nan
    assert not np.all(np.isfinite(controller.CalcControl(x, v)))
