"""The training diagram, layer by layer: ports; a short ZOH simulation; loss floor; determinism."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from fbl_drake.bases import AngleFeatures, LinearCorrection, PolynomialBasis
from fbl_drake.diagrams.training_diagram import BuildTrainingDiagram, TrainingDiagram
from fbl_drake.linearization import ReferenceModel

DT = 0.05
NUM_STEPS = 5


@dataclass
class Rollouts:
    """A training diagram with one reused Simulator, reset from a default context per run."""

    td: TrainingDiagram
    simulator: Simulator
    default_context: object

    @classmethod
    def Make(cls, td: TrainingDiagram) -> Rollouts:
        return cls(td, Simulator(td.diagram), td.diagram.CreateDefaultContext())

    def run(
        self, x0: np.ndarray, v: np.ndarray, w: np.ndarray | None = None
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Simulate N steps; return {signal: (sample_times, data (size, N + 1))}."""
        td, ctx = self.td, self.simulator.get_mutable_context()
        ctx.SetTimeStateAndParametersFrom(self.default_context)
        td.plant.SetPositionsAndVelocities(td.plant.GetMyMutableContextFromRoot(ctx), x0)
        td.virtual_input.SetTable(td.virtual_input.GetMyMutableContextFromRoot(ctx), v)
        if w is not None:
            noise = td.exploration_noise
            noise.SetTable(noise.GetMyMutableContextFromRoot(ctx), w)
        for logger in td.loggers.values():
            logger.FindMutableLog(ctx).Clear()
        # A reused integrator starts from the step size the last run ended with: reset it,
        # as SerialRolloutWorker does, so that a run does not depend on the one before.
        integrator = self.simulator.get_mutable_integrator()
        accuracy, max_step = integrator.get_target_accuracy(), integrator.get_maximum_step_size()
        integrator.Reset()
        integrator.set_target_accuracy(accuracy)
        integrator.set_maximum_step_size(max_step)
        self.simulator.Initialize()
        self.simulator.AdvanceTo(td.num_steps * td.reference.dt)
        return {
            name: (logger.FindLog(ctx).sample_times().copy(), logger.FindLog(ctx).data().copy())
            for name, logger in td.loggers.items()
        }


def unit_disc(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform samples of the unit disc in R², shape (*shape, 2)."""
    radius = np.sqrt(rng.uniform(size=shape))
    angle = rng.uniform(0.0, 2 * np.pi, size=shape)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


@pytest.fixture(scope="module")
def parameterization(factory) -> LinearCorrection:
    samples = factory.default_state_box().sample(np.random.default_rng(0), 500)
    features = AngleFeatures(4, factory.angle_indices, samples)
    return LinearCorrection(features, PolynomialBasis(features.num_features, 1), 2)


def make_diagram(factory, reference, scale: float, parameterization=None, num_steps=NUM_STEPS):
    return BuildTrainingDiagram(
        factory.make_plant(factory.true_params()),
        factory.make_plant(factory.nominal_params(scale)),
        factory.xi_selector(),
        reference,
        num_steps,
        parameterization,
    )


@pytest.fixture(scope="module")
def nominal_rollouts(factory, reference, parameterization) -> Rollouts:
    return Rollouts.Make(make_diagram(factory, reference, 0.5, parameterization))


@pytest.fixture(scope="module")
def ideal_rollouts(factory, reference) -> Rollouts:
    return Rollouts.Make(make_diagram(factory, reference, 1.0))


# --- (a) structure -------------------------------------------------------------------------


def test_exported_output_ports(nominal_rollouts):
    diagram = nominal_rollouts.td.diagram
    sizes = {
        diagram.get_output_port(i).get_name(): diagram.get_output_port(i).size()
        for i in range(diagram.num_output_ports())
    }
    assert sizes == {"x": 4, "xi": 4, "u_hat": 2, "u": 2, "loss": 1}
    assert diagram.num_input_ports() == 0
    assert set(nominal_rollouts.td.loggers) == {"x", "u_hat", "u", "loss"}
    assert nominal_rollouts.td.law.correction is not None


def test_exported_xi_is_the_selected_state(nominal_rollouts, factory):
    td = nominal_rollouts.td
    ctx = td.diagram.CreateDefaultContext()
    x = np.array([0.1, -0.2, 0.3, -0.4])
    td.plant.SetPositionsAndVelocities(td.plant.GetMyMutableContextFromRoot(ctx), x)
    np.testing.assert_array_equal(td.diagram.GetOutputPort("x").Eval(ctx), x)
    np.testing.assert_array_equal(
        td.diagram.GetOutputPort("xi").Eval(ctx), factory.xi_selector() @ x
    )


# --- (b) a short simulation through the ZOH -------------------------------------------------


@pytest.fixture(scope="module")
def noisy_rollout(nominal_rollouts, factory):
    rng = np.random.default_rng(31)
    x0 = factory.default_state_box().sample(rng, 1)[0]
    v = unit_disc(rng, (NUM_STEPS,))
    w = 0.3 * rng.normal(size=(NUM_STEPS, 2))
    return x0, v, w, nominal_rollouts.run(x0, v, w)


def test_logs_hold_samples_at_t0_to_tN(noisy_rollout):
    x0, _, _, logs = noisy_rollout
    for name, (times, data) in logs.items():
        np.testing.assert_allclose(times, DT * np.arange(NUM_STEPS + 1), atol=1e-12, err_msg=name)
        assert data.shape[1] == NUM_STEPS + 1
    np.testing.assert_array_equal(logs["x"][1][:, 0], x0)
    assert np.isnan(logs["loss"][1][0, 0])
    assert np.all(np.isfinite(logs["loss"][1][0, 1:]))


def test_logged_loss_equals_reference_loss(noisy_rollout, factory, reference):
    _, v, _, logs = noisy_rollout
    xi = (factory.xi_selector() @ logs["x"][1]).T  # (N + 1, 4): xi_0 .. xi_N
    recomputed = reference.loss(xi[:-1], xi[1:], v)
    np.testing.assert_allclose(logs["loss"][1][0, 1:], recomputed, rtol=1e-10, atol=1e-14)


def test_held_input_is_u_hat_plus_noise(noisy_rollout):
    _, _, w, logs = noisy_rollout
    u_hat, u = logs["u_hat"][1], logs["u"][1]
    np.testing.assert_array_equal(u[:, 0], 0.0)  # the hold has not sampled yet at t_0
    np.testing.assert_allclose(u[:, 1:], u_hat[:, :-1] + w.T, rtol=1e-12, atol=1e-12)


def test_u_hat_is_the_nominal_law_at_logged_states(noisy_rollout, nominal_rollouts):
    _, v, _, logs = noisy_rollout
    controller = nominal_rollouts.td.law.controller
    x, u_hat = logs["x"][1], logs["u_hat"][1]
    for k in range(NUM_STEPS):  # theta = 0, so u_hat = u_m(x_k, v_k)
        np.testing.assert_allclose(u_hat[:, k], controller.CalcControl(x[:, k], v[k]), rtol=1e-12)


# --- (c) with the true model as nominal the loss is at its floor ---------------------------


def mean_loss(rollouts: Rollouts, x0s: np.ndarray, vs: np.ndarray) -> float:
    losses = [rollouts.run(x0, v)["loss"][1][0, 1:] for x0, v in zip(x0s, vs, strict=True)]
    return float(np.mean(losses))


def test_ideal_controller_loss_is_orders_below_nominal(
    ideal_rollouts, nominal_rollouts, factory, record_property
):
    rng = np.random.default_rng(2024)
    x0s = factory.default_state_box().sample(rng, 50)
    vs = unit_disc(rng, (50, NUM_STEPS))
    ideal = mean_loss(ideal_rollouts, x0s, vs)
    nominal = mean_loss(nominal_rollouts, x0s, vs)
    ratio = ideal / nominal
    record_property("ideal_over_nominal_loss", ratio)
    print(f"ideal {ideal:.3e}  nominal(0.5) {nominal:.3e}  ratio {ratio:.3e}")
    assert nominal > 1e-2
    assert ratio < 1e-2


# --- (d) determinism ------------------------------------------------------------------------


def test_same_rollout_twice_is_bit_identical(nominal_rollouts, factory):
    rng = np.random.default_rng(77)
    x0 = factory.default_state_box().sample(rng, 1)[0]
    v = unit_disc(rng, (NUM_STEPS,))
    w = 0.1 * rng.normal(size=(NUM_STEPS, 2))
    first = nominal_rollouts.run(x0, v, w)
    other = nominal_rollouts.run(-x0, -v)  # a different rollout in between
    second = nominal_rollouts.run(x0, v, w)
    for name in first:
        np.testing.assert_array_equal(first[name][0], second[name][0], err_msg=name)
        np.testing.assert_array_equal(first[name][1], second[name][1], err_msg=name)
    assert not np.array_equal(first["x"][1], other["x"][1])


# --- (e) construction errors -----------------------------------------------------------------


def test_rejects_wrong_xi_selector_shape(factory, reference):
    with pytest.raises(ValueError, match=r"xi map must be of shape \(4, 4\)"):
        BuildTrainingDiagram(
            factory.make_plant(factory.true_params()),
            factory.make_plant(factory.true_params()),
            np.eye(4)[:3],
            reference,
            NUM_STEPS,
        )


@pytest.mark.parametrize("num_steps", [0, -3])
def test_rejects_non_positive_num_steps(factory, reference, num_steps):
    with pytest.raises(ValueError, match="num_steps"):
        make_diagram(factory, reference, 1.0, num_steps=num_steps)


def test_rejects_mismatched_parameterization(factory, reference):
    features = AngleFeatures(3, (0,))
    wrong = LinearCorrection(features, PolynomialBasis(features.num_features, 1), 2)
    with pytest.raises(ValueError, match="parameterization"):
        make_diagram(factory, reference, 1.0, parameterization=wrong)
    features = AngleFeatures(4, (0, 1))
    wrong = LinearCorrection(features, PolynomialBasis(features.num_features, 1), 1)
    with pytest.raises(ValueError, match="parameterization"):
        make_diagram(factory, reference, 1.0, parameterization=wrong)


def test_rejects_mismatched_reference_model(factory):
    with pytest.raises(ValueError, match="reference model has 4 inputs, plant has 2 actuators"):
        make_diagram(factory, ReferenceModel((1, 1, 1, 1), DT), 1.0)
