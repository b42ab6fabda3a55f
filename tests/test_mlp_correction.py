"""The MLP correction: layout, numpy against torch, gradients at initialisation, seeding,
checkpoints and the LearnedCorrection system in the training diagram."""

import numpy as np
import pytest
import torch

from fbl_drake.bases import AngleFeatures, FlatMlp, MlpCorrection, make_parameterization
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plants import DoublePendulumFactory
from fbl_drake.systems.learned_correction import LearnedCorrection

N_STATES, ANGLES, Q = 4, (0, 1), 2


@pytest.fixture(scope="module")
def samples() -> np.ndarray:
    return DoublePendulumFactory().default_state_box().sample(np.random.default_rng(0), 500)


@pytest.fixture(scope="module")
def features(samples) -> AngleFeatures:
    return AngleFeatures(N_STATES, ANGLES, samples)


def make(features, seed=0, hidden=(16, 8), **kwargs) -> MlpCorrection:
    return MlpCorrection(features, Q, hidden, np.random.default_rng(seed), **kwargs)


def random_xv(rng, shape=()):
    x = rng.uniform(-3.0, 3.0, (*shape, N_STATES))
    v = rng.uniform(-1.0, 1.0, (*shape, Q))
    return x, v


# Layout and shapes -----------------------------------------------------------------------


def test_the_parameter_count_and_slices_follow_the_documented_layout(features):
    mlp = make(features, hidden=(16, 8))
    F, out = features.num_features, Q + Q * Q
    assert mlp.network.layer_sizes == (F, 16, 8, out)
    assert mlp.num_parameters == (F * 16 + 16) + (16 * 8 + 8) + (8 * out + out)
    slices = mlp.network.parameter_slices()
    assert list(slices) == [
        "layer0.weight", "layer0.bias", "layer1.weight", "layer1.bias",
        "layer2.weight", "layer2.bias",
    ]  # fmt: skip
    assert slices["layer0.weight"] == slice(0, F * 16)
    assert slices["layer0.bias"] == slice(F * 16, F * 16 + 16)
    assert slices["layer2.bias"].stop == mlp.num_parameters
    assert not mlp.is_linear


def test_the_output_splits_into_beta_then_alpha_row_major(features):
    """With the output weights zero, the output is its bias: beta = b[:q], alpha = b[q:]."""
    mlp = make(features)
    slices = mlp.network.parameter_slices()
    theta = mlp.initial_parameters()
    theta[slices["layer2.weight"]] = 0.0
    theta[slices["layer2.bias"]] = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]  # beta (1, 2), alpha rows
    x, v = np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.5, -2.0])
    expected = np.array([1.0, 2.0]) + np.array([[3.0, 4.0], [5.0, 6.0]]) @ v
    np.testing.assert_allclose(mlp.correction(theta, x, v), expected, rtol=1e-15)


def test_one_hidden_layer_matches_a_hand_written_network(features):
    mlp = make(features, hidden=(5,))
    theta = np.random.default_rng(3).standard_normal(mlp.num_parameters)
    F, out = features.num_features, Q + Q * Q
    W0 = theta[: 5 * F].reshape(5, F)
    b0 = theta[5 * F : 5 * F + 5]
    W1 = theta[5 * F + 5 : 5 * F + 5 + out * 5].reshape(out, 5)
    b1 = theta[5 * F + 5 + out * 5 :]
    x, v = random_xv(np.random.default_rng(4))
    o = W1 @ np.tanh(W0 @ features(x) + b0) + b1
    expected = o[:Q] + o[Q:].reshape(Q, Q) @ v
    np.testing.assert_allclose(mlp.correction(theta, x, v), expected, rtol=1e-12)


@pytest.mark.parametrize("shape", [(), (7,), (3, 5)])
def test_correction_shapes_and_numpy_torch_agreement(features, shape):
    mlp = make(features)
    rng = np.random.default_rng(5)
    theta = rng.standard_normal(mlp.num_parameters) * 0.3  # not the near-zero start
    x, v = random_xv(rng, shape)
    numpy_out = mlp.correction(theta, x, v)
    assert numpy_out.shape == (*shape, Q)
    torch_out = mlp.correction_torch(
        torch.from_numpy(theta), torch.from_numpy(x), torch.from_numpy(v)
    )
    assert torch_out.dtype == torch.float64
    np.testing.assert_allclose(torch_out.numpy(), numpy_out, rtol=1e-12, atol=1e-12)
    if shape:  # the one-vector fast path agrees with the batched form, row by row
        flat_x, flat_v = x.reshape(-1, N_STATES), v.reshape(-1, Q)
        rows = np.array([mlp.correction(theta, a, b) for a, b in zip(flat_x, flat_v, strict=True)])
        np.testing.assert_allclose(rows, numpy_out.reshape(-1, Q), rtol=1e-12, atol=1e-13)


# The joint form: one network of (z(x), v) ------------------------------------------------


def test_the_joint_form_is_one_hand_written_network_of_x_and_v(features):
    mlp = make(features, hidden=(5,), structure="joint", input_scale=[2.0, 0.5])
    F = features.num_features
    assert mlp.network.layer_sizes == (F + Q, 5, Q) and mlp.structure == "joint"
    theta = np.random.default_rng(3).standard_normal(mlp.num_parameters)
    W0, b0 = theta[: 5 * (F + Q)].reshape(5, F + Q), theta[5 * (F + Q) : 5 * (F + Q) + 5]
    W1 = theta[5 * (F + Q) + 5 : 5 * (F + Q) + 5 + 5 * Q].reshape(Q, 5)
    b1 = theta[5 * (F + Q) + 5 + 5 * Q :]
    x, v = random_xv(np.random.default_rng(4))
    expected = np.array([2.0, 0.5]) * (
        W1 @ np.tanh(W0 @ np.concatenate([features(x), v]) + b0) + b1
    )
    np.testing.assert_allclose(mlp.correction(theta, x, v), expected, rtol=1e-12)


@pytest.mark.parametrize("shape", [(7,), (3, 5)])
def test_the_joint_form_agrees_in_numpy_torch_batched_and_broadcast(features, shape):
    mlp = make(features, structure="joint")
    rng = np.random.default_rng(5)
    theta = rng.standard_normal(mlp.num_parameters) * 0.3
    x, v = random_xv(rng, shape)
    out = mlp.correction(theta, x, v)
    assert out.shape == (*shape, Q)
    torch_out = mlp.correction_torch(*(torch.from_numpy(a) for a in (theta, x, v)))
    np.testing.assert_allclose(torch_out.numpy(), out, rtol=1e-12, atol=1e-12)
    pairs = zip(x.reshape(-1, N_STATES), v.reshape(-1, Q), strict=True)
    rows = [mlp.correction(theta, a, b) for a, b in pairs]
    np.testing.assert_allclose(np.array(rows), out.reshape(-1, Q), rtol=1e-12, atol=1e-13)
    # One state for many v (and back): the leading shapes broadcast, as in the affine form.
    many = mlp.correction(theta, x.reshape(-1, N_STATES)[0], v.reshape(-1, Q))
    np.testing.assert_allclose(many[0], out.reshape(-1, Q)[0], rtol=1e-12)


def test_the_joint_form_is_not_affine_in_v_and_gets_gradients_everywhere(features):
    mlp = make(features, structure="joint")
    rng = np.random.default_rng(6)
    theta = rng.standard_normal(mlp.num_parameters) * 0.5
    x, v = random_xv(rng, (10,))
    mid = mlp.correction(theta, x, 0.5 * v)
    ends = 0.5 * (mlp.correction(theta, x, v) + mlp.correction(theta, x, np.zeros_like(v)))
    assert np.max(np.abs(mid - ends)) > 1e-6  # a tanh network of v: curved along v
    grads = _layer_gradients(mlp, mlp.initial_parameters())
    assert all(np.any(g != 0) for g in grads.values())


def test_the_config_selects_the_joint_form_and_rejects_an_unknown_one():
    overrides = ["basis=mlp", "basis.hidden_sizes=[8]", "basis.mlp_structure=joint"]
    mlp = build_problem(load_config(overrides=overrides)).parameterization
    assert mlp.structure == "joint" and mlp.network.layer_sizes[0] == mlp.features.num_features + 2
    assert load_config(overrides=["basis=mlp"]).basis.mlp_structure == "affine"
    with pytest.raises(ValueError, match=r"basis.mlp_structure 'bilinear' unknown.*'affine'"):
        load_config(overrides=["basis=mlp", "basis.mlp_structure=bilinear"])
    with pytest.raises(ValueError, match="MLP structure 'x' unknown"):
        make(mlp.features, structure="x")


def test_the_correction_is_affine_in_v(features):
    mlp = make(features)
    rng = np.random.default_rng(6)
    theta = rng.standard_normal(mlp.num_parameters) * 0.3
    x, v = random_xv(rng, (10,))
    beta = mlp.correction(theta, x, np.zeros_like(v))
    e = np.eye(Q)
    alpha = np.stack(
        [mlp.correction(theta, x, np.broadcast_to(e[j], v.shape)) - beta for j in range(Q)], -1
    )
    np.testing.assert_allclose(
        mlp.correction(theta, x, v), beta + np.einsum("tij,tj->ti", alpha, v), rtol=1e-10
    )


def test_bad_settings_and_inputs_raise(features):
    with pytest.raises(ValueError, match="hidden_sizes"):
        make(features, hidden=())
    with pytest.raises(ValueError, match="hidden_sizes"):
        make(features, hidden=(4, 0))
    with pytest.raises(ValueError, match="output_scale"):
        make(features, output_scale=0.0)
    with pytest.raises(ValueError, match="num_inputs"):
        MlpCorrection(features, 0, (4,), np.random.default_rng(0))
    mlp = make(features)
    with pytest.raises(ValueError, match="expects x"):
        mlp.correction(mlp.initial_parameters(), np.zeros(3), np.zeros(Q))
    with pytest.raises(ValueError, match="theta of shape"):
        mlp.check_parameters(np.zeros(3))
    with pytest.raises(ValueError, match="an input and an output size"):
        FlatMlp((4,))


# Initialisation --------------------------------------------------------------------------


def _layer_gradients(mlp, theta):
    rng = np.random.default_rng(7)
    x, v = random_xv(rng, (64,))
    weights = torch.from_numpy(rng.standard_normal((64, Q)))
    theta_t = torch.tensor(theta, requires_grad=True)
    delta = mlp.correction_torch(theta_t, torch.from_numpy(x), torch.from_numpy(v))
    torch.sum(weights * delta).backward()
    grad = theta_t.grad.numpy()
    return {name: grad[s] for name, s in mlp.network.parameter_slices().items()}


def test_at_initialisation_every_layer_gets_a_gradient(features):
    mlp = make(features, hidden=(64, 64))
    theta = mlp.initial_parameters()
    slices = mlp.network.parameter_slices()
    # The output layer starts small but not zero; the hidden ones at Glorot's scale.
    assert 0 < np.abs(theta[slices["layer2.weight"]]).max() < 0.01
    assert np.abs(theta[slices["layer0.weight"]]).max() > 0.1
    for name, grad in _layer_gradients(mlp, theta).items():
        assert np.linalg.norm(grad) > 1e-8, name
        assert np.count_nonzero(grad) > 0.5 * grad.size, name


def test_a_zero_output_layer_would_block_the_hidden_gradients(features):
    """Guards the test above: the authors' zero initialisation gives hidden layers none."""
    mlp = make(features, hidden=(64, 64))
    theta = mlp.initial_parameters()
    theta[mlp.network.parameter_slices()["layer2.weight"]] = 0.0
    grads = _layer_gradients(mlp, theta)
    for name in ("layer0.weight", "layer0.bias", "layer1.weight", "layer1.bias"):
        assert np.all(grads[name] == 0.0), name
    assert np.linalg.norm(grads["layer2.weight"]) > 0


def test_initial_parameters_come_from_the_seed_and_are_a_copy(features):
    first, second, other = make(features, 11), make(features, 11), make(features, 12)
    np.testing.assert_array_equal(first.initial_parameters(), second.initial_parameters())
    assert not np.array_equal(first.initial_parameters(), other.initial_parameters())
    theta = first.initial_parameters()
    theta[:] = 0.0
    assert np.any(first.initial_parameters() != 0.0)


def test_make_parameterization_builds_the_mlp(samples):
    mlp = make_parameterization(
        "mlp", samples, ANGLES, Q, np.random.default_rng(0), hidden_sizes=(32, 16)
    )
    assert isinstance(mlp, MlpCorrection) and mlp.hidden_sizes == (32, 16)


def test_the_config_selects_the_mlp_and_its_widths():
    problem = build_problem(load_config(overrides=["basis=mlp", "basis.hidden_sizes=[8, 4]"]))
    assert isinstance(problem.parameterization, MlpCorrection)
    assert problem.parameterization.hidden_sizes == (8, 4)
    assert load_config(overrides=["basis=mlp"]).basis.hidden_sizes == [64, 64]
    for bad in ("[]", "[8, 0]"):
        with pytest.raises(ValueError, match="basis.hidden_sizes"):
            load_config(overrides=["basis=mlp", f"basis.hidden_sizes={bad}"])


# In a learner and in the diagram ------------------------------------------------------------


PROBLEM_OVERRIDES = ["basis=mlp", "basis.hidden_sizes=[16, 16]"]


def test_theta_survives_a_learner_checkpoint(problem, tmp_path):
    learner = Reinforce(problem, ReinforceConfig(epochs=2, rollouts_per_epoch=6), seed=1)
    start = learner.theta.copy()
    np.testing.assert_array_equal(start, problem.parameterization.initial_parameters())
    learner.learn()
    assert not np.array_equal(learner.theta, start)
    learner.save(tmp_path / "c.pt")
    fresh = Reinforce(problem, ReinforceConfig(epochs=2, rollouts_per_epoch=6), seed=2)
    fresh.load(tmp_path / "c.pt")
    np.testing.assert_array_equal(fresh.theta, learner.theta)
    x, v = random_xv(np.random.default_rng(8), (5,))
    param = problem.parameterization
    np.testing.assert_array_equal(
        param.correction(fresh.theta, x, v), param.correction(learner.theta, x, v)
    )


def test_the_learned_correction_system_outputs_the_correction(problem):
    param = problem.parameterization
    theta = np.random.default_rng(9).standard_normal(param.num_parameters) * 0.2
    system = LearnedCorrection(param, theta)
    context = system.CreateDefaultContext()
    x, v = random_xv(np.random.default_rng(10))
    system.GetInputPort("x").FixValue(context, x)
    system.GetInputPort("v").FixValue(context, v)
    output = system.GetOutputPort("delta_u").Eval(context)
    np.testing.assert_allclose(output, param.correction(theta, x, v), rtol=1e-14)


def test_in_the_training_diagram_u_hat_is_the_nominal_law_plus_the_correction(problem):
    param = problem.parameterization
    theta = (
        param.initial_parameters()
        + np.random.default_rng(11).standard_normal(param.num_parameters) * 0.05
    )
    requests = RolloutRequests.sample(
        np.random.default_rng(12), problem.state_box, 4, problem.num_steps, Q, 0.3
    )
    batch = problem.make_worker("learned").collect(theta, requests)
    assert batch.valid.all()
    nominal = problem.make_controller("nominal")
    x, v = batch.x[:, :-1].reshape(-1, N_STATES), batch.v.reshape(-1, Q)
    u_m = np.array([nominal.CalcControl(a, b) for a, b in zip(x, v, strict=True)])
    delta = param.correction(theta, x, v)
    assert np.abs(delta).max() > 1e-2  # the correction is visible in the comparison
    np.testing.assert_allclose(batch.u_hat.reshape(-1, Q), u_m + delta, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(batch.u - batch.u_hat, requests.w, atol=1e-9)
