"""Plants with more inputs than outputs (m > q): the double pendulum with y = q1 alone
(m = 2 torques, q = 1 output; the second joint is internal), and a 3-input, 2-output
symbolic plant whose decoupling matrix loses rank. Every path of the library with m != q:
the derived controller's minimum-norm input, the corrections' sizes, rollouts, least
squares, tracking, REINFORCE, PPO, the Gym adapter, the transition log and the analysis."""

import numpy as np
import pytest
import torch
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.primitives import SymbolicVectorSystem

from fbl_drake.analysis.continuous_problem import continuous_loss, plant_samples
from fbl_drake.analysis.persistency_of_excitation import weighted_gram
from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.make_parameterization import make_parameterization
from fbl_drake.bases.polynomial_basis import PolynomialBasis
from fbl_drake.experiments.config import EvaluationConfig, SinusoidConfig, TrackingConfig
from fbl_drake.experiments.evaluation import Evaluator, track
from fbl_drake.experiments.transition_recording import record_batch
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.ppo import PPO, PPOConfig
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.linearization.derived_linearization import derive_linearization
from fbl_drake.plants.double_pendulum import DoublePendulumFactory
from fbl_drake.plants.plant_factory import PlantFactory
from fbl_drake.robot.transition_log import read_transitions
from fbl_drake.systems.derived_linearizing_controller import DerivedLinearizingController
from fbl_drake.systems.learned_correction import LearnedCorrection

M, Q, NX = 2, 1, 4
DT, NUM_STEPS = 0.05, 10


class FirstJointFactory(DoublePendulumFactory):
    """The double pendulum with y = q1 only: 2 inputs, 1 output, gamma = (2,); its
    controller and xi are the derived ones (A(x) is 1 x 2)."""

    name = "double-pendulum-q1"
    relative_degree = (2,)
    output_labels = ("q1 [rad]",)
    internal_states = (1, 3)

    def output_map(self, x: np.ndarray) -> np.ndarray:
        return x[:1]

    def make_controller(self, params):
        return PlantFactory.make_controller(self, params)

    def xi_map(self):
        return PlantFactory.xi_map(self)


@pytest.fixture(scope="module")
def factory():
    return FirstJointFactory()


def make_problem(factory, basis="polynomial", **settings) -> LinearizationProblem:
    rng = np.random.default_rng(3)
    samples = factory.default_state_box().sample(rng, 200)
    correction = make_parameterization(
        basis,
        samples,
        factory.angle_indices,
        factory.num_inputs,
        rng,
        num_outputs=factory.num_outputs,
        **settings,
    )
    return LinearizationProblem(factory, 0.8, DT, NUM_STEPS, correction)


@pytest.fixture(scope="module")
def problem(factory):
    return make_problem(factory, degree=3)


def test_the_family_has_two_inputs_and_one_output(factory, problem):
    assert (factory.num_inputs, factory.num_outputs) == (M, Q)
    assert (problem.num_inputs, problem.num_outputs) == (M, Q)
    linearization = factory.linearization(factory.true_params())
    b, A = linearization.drift_and_decoupling(np.zeros(NX))
    assert b.shape == (Q,) and A.shape == (Q, M)
    b, A = linearization.drift_and_decoupling(np.zeros((5, NX)))
    assert b.shape == (5, Q) and A.shape == (5, Q, M)


# The derived controller ------------------------------------------------------------------


def test_derived_controller_gives_the_minimum_norm_input(factory):
    controller = factory.make_controller(factory.true_params())
    assert controller.GetInputPort("v").size() == Q
    assert controller.GetOutputPort("u").size() == M
    linearization = controller.linearization
    rng = np.random.default_rng(0)
    states = factory.default_state_box().sample(rng, 20)
    v = rng.uniform(-1, 1, (20, Q))
    for x, vk in zip(states, v, strict=True):
        u = controller.CalcControl(x, vk)
        b, A = linearization.drift_and_decoupling(x)
        np.testing.assert_allclose(A @ u, vk - b, atol=1e-12 * (1 + np.abs(b).max()))
        # u lies in the row space of A: orthogonal to its null space.
        null = np.linalg.svd(A)[2][Q:]
        np.testing.assert_allclose(null @ u, 0.0, atol=1e-12 * np.linalg.norm(u))
        beta, alpha = controller.CalcDecoupling(x)
        assert beta.shape == (M,) and alpha.shape == (M, Q)
        np.testing.assert_allclose(beta + alpha @ vk, u, rtol=1e-12, atol=1e-12)
    beta, alpha = controller.CalcDecouplings(states)
    assert beta.shape == (20, M) and alpha.shape == (20, M, Q)
    for i, x in enumerate(states):
        np.testing.assert_allclose(alpha[i], controller.CalcDecoupling(x)[1], rtol=1e-12)
    assert not controller.RegularizedStates(states).any()


@pytest.fixture(scope="module")
def rank_losing_plant():
    """x1' = u1 + u3, x2' = u1 + x1 u2 + u3 with y = x: A = [[1, 0, 1], [1, x1, 1]] has
    rank 2 except at x1 = 0, where its rows agree."""
    x, u = MakeVectorVariable(2, "x"), MakeVectorVariable(3, "u")
    dynamics = [u[0] + u[2], u[0] + x[0] * u[1] + u[2]]
    return SymbolicVectorSystem(state=x, input=u, dynamics=dynamics, output=x)


def test_a_wide_decoupling_matrix_of_full_row_rank_is_accepted(rank_losing_plant):
    samples = np.random.default_rng(1).uniform(0.5, 1.0, (16, 2))
    linearization = derive_linearization(rank_losing_plant, lambda x: x, samples)
    assert (linearization.num_inputs, linearization.num_outputs) == (3, 2)
    assert linearization.relative_degree == (1, 1)
    # The same outputs over states that include x1 = 0: rank 1 there, an error.
    with pytest.raises(ValueError, match="decoupling matrix is singular"):
        derive_linearization(rank_losing_plant, lambda x: x, np.array([[0.0, 1.0], [1.0, 1.0]]))


def test_near_rank_loss_the_singular_values_are_floored(rank_losing_plant):
    samples = np.random.default_rng(1).uniform(0.5, 1.0, (16, 2))
    linearization = derive_linearization(rank_losing_plant, lambda x: x, samples)
    controller = DerivedLinearizingController(linearization, max_condition=1e3)
    v = np.array([0.3, -0.2])
    well, near = np.array([0.7, 0.0]), np.array([1e-6, 0.0])
    _, A = linearization.drift_and_decoupling(well)
    np.testing.assert_allclose(controller.CalcControl(well, v), np.linalg.pinv(A) @ v)
    assert not controller.IsRegularized(well)
    # At x1 = 1e-6 cond A ~ 2e6 > 1e3: the floored pseudo-inverse, bounded, flagged.
    _, A = linearization.drift_and_decoupling(near)
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    floored = (Vt.T / np.maximum(s, s[0] / 1e3)) @ U.T
    u = controller.CalcControl(near, v)
    np.testing.assert_allclose(u, floored @ v, rtol=1e-12)
    assert np.linalg.norm(u) < 1e3 * np.linalg.norm(v)
    assert controller.IsRegularized(near)
    assert controller.RegularizedStates(np.array([well, near])).tolist() == [False, True]
    beta, alpha = controller.CalcDecouplings(np.array([well, near]))
    np.testing.assert_allclose(alpha[1], floored, rtol=1e-12)


# Corrections -----------------------------------------------------------------------------


def _batched_correction(correction, theta, x, v, torch_atol: float) -> np.ndarray:
    """Delta u (N, m) of the states x and virtual inputs v (N, q), checked to equal the
    correction state by state and its torch form."""
    batched = correction.correction(theta, x, v)
    assert batched.shape == (len(x), M)
    one = np.array([correction.correction(theta, xi, vi) for xi, vi in zip(x, v, strict=True)])
    np.testing.assert_allclose(one, batched, rtol=1e-12, atol=1e-14)
    torch_form = correction.correction_torch(
        torch.from_numpy(theta), torch.from_numpy(x), torch.from_numpy(v)
    )
    np.testing.assert_allclose(torch_form.detach().numpy(), batched, rtol=1e-12, atol=torch_atol)
    return batched


def test_linear_correction_maps_v_of_q_to_delta_u_of_m():
    features = AngleFeatures(NX, (0, 1))
    basis = PolynomialBasis(features.num_features, 1)
    correction = LinearCorrection(features, basis, M, Q)
    K = basis.num_functions
    assert correction.num_design == K * (1 + Q)
    assert correction.num_parameters == M * K * (1 + Q)
    rng = np.random.default_rng(2)
    theta = rng.standard_normal(correction.num_parameters)
    x, v = rng.uniform(-1, 1, (6, NX)), rng.uniform(-1, 1, (6, Q))
    batched = _batched_correction(correction, theta, x, v, torch_atol=0.0)
    # Row i of Delta u is psi . theta_i: theta stored input by input.
    np.testing.assert_allclose(batched, correction.design(x, v) @ theta.reshape(M, -1).T)
    with pytest.raises(ValueError, match=r"v must have 1 entries \(q"):
        correction.correction(theta, x, np.zeros((6, M)))
    with pytest.raises(ValueError, match=r"num_outputs \(q.*<= num_inputs \(m.*q = 3, m = 2"):
        LinearCorrection(features, basis, M, 3)


@pytest.mark.parametrize("structure", ["affine", "joint"])
def test_mlp_correction_maps_v_of_q_to_delta_u_of_m(factory, structure):
    samples = factory.default_state_box().sample(np.random.default_rng(0), 50)
    mlp = make_parameterization(
        "mlp",
        samples,
        factory.angle_indices,
        M,
        np.random.default_rng(1),
        input_scale=(2.0, 0.5),
        num_outputs=Q,
        hidden_sizes=(8,),
        mlp_structure=structure,
    )
    assert (mlp.num_inputs, mlp.num_outputs) == (M, Q)
    outputs = M + M * Q if structure == "affine" else M
    assert mlp.network.layer_sizes[-1] == outputs
    rng = np.random.default_rng(4)
    theta = rng.standard_normal(mlp.num_parameters) * 0.3
    _batched_correction(mlp, theta, samples[:5], rng.uniform(-1, 1, (5, Q)), torch_atol=1e-14)
    with pytest.raises(ValueError, match=r"input_scale must be 2 finite values"):
        make_parameterization(
            "mlp", samples, (0, 1), M, np.random.default_rng(1), input_scale=(1.0,), num_outputs=Q
        )


def test_learned_correction_ports(problem):
    system = LearnedCorrection(problem.parameterization)
    assert system.GetInputPort("v").size() == Q
    assert system.GetOutputPort("delta_u").size() == M


def test_mismatched_sizes_are_errors_that_name_both(factory, problem):
    square = make_parameterization(
        "polynomial",
        factory.default_state_box().sample(np.random.default_rng(0), 50),
        (0, 1),
        2,
        np.random.default_rng(0),
        degree=1,
    )
    with pytest.raises(
        ValueError, match=r"v of size 2 to Delta u of size 2.*q = 1 outputs and m = 2"
    ):
        LinearizationProblem(factory, 0.8, DT, NUM_STEPS, square)
    worker = problem.make_worker("learned")
    x0 = np.zeros((1, NX))
    with pytest.raises(ValueError, match=r"\(n, q, m\) = \(4, 1, 3\).*\(4, 1, 2\)"):
        worker.collect(None, RolloutRequests(x0, np.zeros((1, 2, Q)), np.zeros((1, 2, 3))))


# Rollouts and learners ---------------------------------------------------------------------


def test_rollouts_have_v_of_q_and_u_of_m(problem):
    rng = np.random.default_rng(5)
    requests = RolloutRequests.sample(rng, problem.state_box, 3, NUM_STEPS, M, 0.1, num_outputs=Q)
    assert requests.v.shape == (3, NUM_STEPS, Q) and requests.w.shape == (3, NUM_STEPS, M)
    theta = np.random.default_rng(6).standard_normal(problem.parameterization.num_parameters)
    batch = problem.make_worker("learned").collect(0.01 * theta, requests)
    assert batch.v.shape == (3, NUM_STEPS, Q)
    assert batch.u.shape == batch.u_hat.shape == (3, NUM_STEPS, M)
    assert batch.valid.all()
    # u = u_hat + w, and u_hat = the nominal law plus the correction, at every step.
    np.testing.assert_allclose(batch.u, batch.u_hat + requests.w, rtol=1e-12, atol=1e-12)
    nominal = problem.make_controller("nominal")
    x, v = batch.x[0, :-1], batch.v[0]
    expected = [nominal.CalcControl(xk, vk) for xk, vk in zip(x, v, strict=True)]
    expected += problem.parameterization.correction(0.01 * theta, x, v)
    np.testing.assert_allclose(batch.u_hat[0], expected, rtol=1e-10, atol=1e-12)
    # With the ideal controller and no noise, y'' = v up to the hold's error.
    ideal = problem.make_worker("ideal").collect(
        None, RolloutRequests(requests.x0, requests.v, 0 * requests.w)
    )
    nominal_batch = problem.make_worker("nominal").collect(
        None, RolloutRequests(requests.x0, requests.v, 0 * requests.w)
    )
    assert ideal.loss.mean() < 0.05 * nominal_batch.loss.mean()


def test_least_squares_learns_and_tracks(problem):
    evaluator = Evaluator(problem, EvaluationConfig(num_samples=50))
    learner = LeastSquares(problem, LeastSquaresConfig(rounds=2, rollouts_per_round=60), seed=0)
    before = evaluator.evaluate(learner.theta)
    learner.learn()
    after = evaluator.evaluate(learner.theta)
    assert before.normalised == 1.0 and after.normalised < 0.1
    tracking = TrackingConfig(reference=SinusoidConfig(amplitude=0.5), duration=2.0)
    results = {
        c: track(problem, c, learner.theta, tracking) for c in ("ideal", "nominal", "learned")
    }
    for result in results.values():
        assert result.u.shape[1] == M and result.y.shape[1] == Q
        assert np.isfinite(result.rms_error)
    assert results["learned"].rms_error < 0.5 * results["nominal"].rms_error
    assert results["ideal"].rms_error < 0.5 * results["nominal"].rms_error


def test_reinforce_collects_updates_and_is_seeded(problem):
    def reinforce(seed):
        learner = Reinforce(
            problem, ReinforceConfig(epochs=2, rollouts_per_epoch=4, sigma=0.5), seed=seed
        )
        learner.learn()
        return learner.theta

    first, again = reinforce(0), reinforce(0)
    np.testing.assert_array_equal(first, again)
    assert np.all(np.isfinite(first)) and np.any(first != 0)


def test_ppo_collects_and_updates_with_actions_of_m(factory):
    problem = make_problem(factory, "mlp", hidden_sizes=(8,))
    config = PPOConfig(epochs=2, rollouts_per_epoch=4, minibatch_size=20, optimisation_epochs=2)
    learner = PPO(problem, config, seed=0)
    assert learner.actor_critic.log_std.shape == (M,)
    start = learner.theta.copy()
    learner.learn()
    assert np.all(np.isfinite(learner.theta)) and np.any(learner.theta != start)
    again = PPO(problem, config, seed=0)
    again.learn()
    np.testing.assert_array_equal(again.theta, learner.theta)


# Around the learners ----------------------------------------------------------------------


def test_gym_env_actions_have_m_entries(problem):
    pytest.importorskip("gymnasium", reason="the gym extra is not installed")
    from fbl_drake.envs import LinearizationEnv

    env = LinearizationEnv(problem, action_scale=(1.0, 2.0))
    assert env.action_space.shape == (M,)
    assert env.observation_space.shape == (NX + Q,)
    obs, info = env.reset(seed=2)
    actions = np.random.default_rng(0).uniform(-1, 1, (NUM_STEPS, M))
    rewards = [env.step(a.astype(np.float32))[1] for a in actions]
    w = np.array([1.0, 2.0]) * actions.astype(np.float32).astype(float)
    requests = RolloutRequests(info["x0"][None], info["v"][None], w[None])
    batch = problem.make_worker("nominal", blocks="python").collect(None, requests)
    np.testing.assert_array_equal(-np.array(rewards), batch.loss[0])


def test_the_transition_log_records_u_of_m(problem, tmp_path):
    requests = RolloutRequests.sample(
        np.random.default_rng(7), problem.state_box, 2, 3, M, 0.1, num_outputs=Q
    )
    batch = problem.make_worker("learned").collect(None, requests)
    assert record_batch(tmp_path, batch, None, {"dt": DT}) == 6
    records = read_transitions(tmp_path)
    assert records["v"].size == 6 * Q and records["u"].shape == (6, M)
    np.testing.assert_array_equal(records["u"], batch.u[batch.valid])


def test_the_continuous_problem_with_a_wide_a_p(problem, factory):
    rng = np.random.default_rng(8)
    x = factory.default_state_box().sample(rng, 30)
    v = rng.uniform(-1, 1, (30, Q))
    samples = plant_samples(problem, x, v)
    assert samples.a_p.shape == (30, Q, M) and samples.u_nominal.shape == (30, M)
    linearization = factory.linearization(factory.true_params())
    b, A = linearization.drift_and_decoupling(x)
    np.testing.assert_allclose(samples.a_p, A, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(samples.b_p, b, rtol=1e-10, atol=1e-10)
    # The target correction linearizes the true plant exactly.
    u = samples.u_nominal + samples.target_correction
    residual = np.einsum("nij,nj->ni", samples.a_p, u) + samples.b_p - samples.v
    np.testing.assert_allclose(residual, 0.0, atol=1e-10)
    theta = problem.parameterization.initial_parameters()
    nominal_residual = np.einsum("nij,nj->ni", A, samples.u_nominal) + b - v
    assert continuous_loss(problem.parameterization, theta, samples) == pytest.approx(
        np.mean(np.sum(nominal_residual**2, axis=1)), rel=1e-10
    )
    # W = E[Psi^T A_p^T A_p Psi] over theta's m K (1 + q) entries, positive semidefinite.
    W = weighted_gram(problem.parameterization, samples)
    D = problem.parameterization.num_design
    assert W.shape == (M * D, M * D)
    np.testing.assert_allclose(W, W.T, atol=1e-12 * np.abs(W).max())
    assert np.linalg.eigvalsh(W).min() > -1e-10 * np.abs(W).max()
