"""Layer 1 checks of the leaf systems: ports, and outputs at fixed inputs vs closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.controllers import InverseDynamics

from fbl_drake.bases import AngleFeatures, LinearCorrection, PolynomialBasis
from fbl_drake.plants import DoublePendulumFactory, DoublePendulumParams, MakeDoublePendulumPlant
from fbl_drake.systems.derived_linearizing_controller import DerivedLinearizingController
from fbl_drake.systems.learned_correction import LearnedCorrection
from fbl_drake.systems.loss_logger import LossLogger
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController
from fbl_drake.systems.sample_sequence_source import SampleSequenceSource

DT = 0.05
PARAMS = DoublePendulumParams(m1=1.3, m2=0.7, l1=0.9, l2=1.2, damping1=0.5, damping2=0.5)

# A single pendulum whose joint gets no actuator. Drake's SDF parser adds an actuator to
# every joint whose effort limit is non-zero, and SDFormat's default effort (-1) means
# "unlimited", so a joint without <limit><effort> is actuated; effort 0 gives none.
UNACTUATED_PENDULUM_SDF = """<?xml version="1.0"?>
<sdf version="1.7">
  <model name="single_pendulum">
    <link name="link">
      <inertial>
        <pose>0 0 -1 0 0 0</pose>
        <mass>1</mass>
        <inertia><ixx>0</ixx><iyy>0</iyy><izz>0</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia>
      </inertial>
    </link>
    <joint name="joint" type="revolute">
      <parent>world</parent>
      <child>link</child>
      <axis><xyz>0 1 0</xyz><limit><effort>0</effort></limit></axis>
    </joint>
  </model>
</sdf>
"""


def closed_form(p: DoublePendulumParams, x: np.ndarray) -> tuple[np.ndarray, ...]:
    """(M, C q', tau_g) of the point-mass double pendulum, q from the downward vertical."""
    q1, q2, qd1, qd2 = x
    m1, m2, l1, l2, g = p.m1, p.m2, p.l1, p.l2, p.gravity
    c2 = math.cos(q2)
    m12 = m2 * l2**2 + m2 * l1 * l2 * c2
    mass = np.array(
        [[(m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2, m12], [m12, m2 * l2**2]]
    )
    h = m2 * l1 * l2 * math.sin(q2)
    bias = np.array([-h * (2 * qd1 * qd2 + qd2**2), h * qd1**2])
    s12 = math.sin(q1 + q2)
    tau_g = np.array([-(m1 + m2) * g * l1 * math.sin(q1) - m2 * g * l2 * s12, -m2 * g * l2 * s12])
    return mass, bias, tau_g


def port_layout(system) -> tuple[dict[str, int], dict[str, int]]:
    inputs = {
        system.get_input_port(i).get_name(): system.get_input_port(i).size()
        for i in range(system.num_input_ports())
    }
    outputs = {
        system.get_output_port(i).get_name(): system.get_output_port(i).size()
        for i in range(system.num_output_ports())
    }
    return inputs, outputs


@pytest.fixture(scope="module")
def controller() -> MultibodyLinearizingController:
    return MultibodyLinearizingController(MakeDoublePendulumPlant(PARAMS))


@pytest.fixture(scope="module")
def parameterization() -> LinearCorrection:
    samples = DoublePendulumFactory().default_state_box().sample(np.random.default_rng(0), 500)
    features = AngleFeatures(4, (0, 1), samples)
    return LinearCorrection(features, PolynomialBasis(features.num_features, 1), 2)


@pytest.fixture(scope="module")
def states() -> np.ndarray:
    rng = np.random.default_rng(99)
    return np.hstack([rng.uniform(-math.pi, math.pi, (4, 2)), rng.uniform(-2, 2, (4, 2))])


# --- MultibodyLinearizingController --------------------------------------------------------


def test_controller_ports(controller):
    assert port_layout(controller) == ({"x": 4, "v": 2}, {"u": 2})


def test_controller_output_is_inverse_dynamics(controller, states):
    rng = np.random.default_rng(5)
    ctx = controller.CreateDefaultContext()
    for x in states:
        v = rng.normal(size=2)
        controller.GetInputPort("x").FixValue(ctx, x)
        controller.GetInputPort("v").FixValue(ctx, v)
        mass, bias, tau_g = closed_form(PARAMS, x)
        expected = mass @ v + bias - tau_g + 0.5 * x[2:]
        u = controller.GetOutputPort("u").Eval(ctx)
        np.testing.assert_allclose(u, expected, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(controller.CalcControl(x, v), expected, rtol=1e-11, atol=1e-11)


def test_controller_decoupling(controller, states):
    for x in states:
        beta, alpha = controller.CalcDecoupling(x)
        mass, bias, tau_g = closed_form(PARAMS, x)
        np.testing.assert_allclose(beta, bias - tau_g + 0.5 * x[2:], rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(alpha, mass, rtol=1e-12, atol=1e-12)
        v = np.array([0.3, -1.1])
        np.testing.assert_allclose(controller.CalcControl(x, v), beta + alpha @ v, rtol=1e-11)


def test_controller_on_true_plant_makes_qdd_equal_v(controller, states):
    plant = controller.model
    ctx = plant.CreateDefaultContext()
    v = np.array([0.8, -0.6])
    for x in states:
        plant.SetPositionsAndVelocities(ctx, x)
        plant.get_actuation_input_port().FixValue(ctx, controller.CalcControl(x, v))
        derivatives = plant.EvalTimeDerivatives(ctx).CopyToVector()
        np.testing.assert_allclose(derivatives[2:], v, rtol=1e-9, atol=1e-9)


def test_controller_rejects_unactuated_plant():
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromString(UNACTUATED_PENDULUM_SDF, "sdf")
    plant.Finalize()
    assert plant.num_actuators() == 0
    with pytest.raises(ValueError, match="singular|actuat"):
        MultibodyLinearizingController(plant)


def test_controller_rejects_unfinalized_plant():
    with pytest.raises(ValueError, match="finalized"):
        MultibodyLinearizingController(MultibodyPlant(time_step=0.0))


def _autodiff_control(controller, x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u and du/d(x, v) of ``controller.ToAutoDiffXd()`` through its port u."""
    converted = controller.ToAutoDiffXd()
    context = converted.CreateDefaultContext()
    z = InitializeAutoDiff(np.concatenate([x, v]))
    n = len(x)
    converted.GetInputPort("x").FixValue(context, z[:n, 0])
    converted.GetInputPort("v").FixValue(context, z[n:, 0])
    u = converted.GetOutputPort("u").Eval(context)
    return ExtractValue(u)[:, 0], ExtractGradient(u)


def _central_differences(controller, x: np.ndarray, v: np.ndarray, step=1e-6) -> np.ndarray:
    z = np.concatenate([x, v])
    n, columns = len(x), []
    for i in range(len(z)):
        plus, minus = z.copy(), z.copy()
        plus[i] += step
        minus[i] -= step
        up = controller.CalcControl(plus[:n], plus[n:])
        down = controller.CalcControl(minus[:n], minus[n:])
        columns.append((up - down) / (2 * step))
    return np.array(columns).T


def test_controller_converts_to_autodiff_with_the_right_derivatives(controller, states):
    rng = np.random.default_rng(8)
    for x in states:
        v = rng.normal(size=2)
        u, jacobian = _autodiff_control(controller, x, v)
        np.testing.assert_allclose(u, controller.CalcControl(x, v), rtol=1e-13, atol=1e-13)
        # du/dv is the decoupling matrix; du/dx against central differences.
        np.testing.assert_allclose(jacobian[:, 4:], controller.CalcDecoupling(x)[1], rtol=1e-12)
        expected = _central_differences(controller, x, v)
        np.testing.assert_allclose(jacobian, expected, rtol=1e-6, atol=1e-6)


def test_autodiff_derivatives_match_the_derived_controller():
    """The double pendulum's derived controller (its own symbolic Lie derivatives) and the
    converted multibody controller give the same Jacobian of u."""
    factory = DoublePendulumFactory()
    params = factory.true_params()
    multibody = MultibodyLinearizingController(factory.make_plant(params))
    derived = DerivedLinearizingController(factory.linearization(params))
    x, v = np.array([0.4, -1.1, 0.7, -0.3]), np.array([0.2, -0.5])
    _, jacobian = _autodiff_control(multibody, x, v)
    np.testing.assert_allclose(jacobian, _central_differences(derived, x, v), atol=1e-6)


def test_two_contexts_evaluated_interleaved_give_what_each_gives_alone(controller):
    rng = np.random.default_rng(12)
    pairs = {name: [(rng.uniform(-3, 3, 4), rng.normal(size=2)) for _ in range(5)] for name in "ab"}
    u_port = controller.GetOutputPort("u")

    def evaluate(context, x, v):
        controller.GetInputPort("x").FixValue(context, x)
        controller.GetInputPort("v").FixValue(context, v)
        return np.array(u_port.Eval(context))

    alone = {}
    for name, sequence in pairs.items():
        context = controller.CreateDefaultContext()
        alone[name] = [evaluate(context, x, v) for x, v in sequence]
    contexts = {name: controller.CreateDefaultContext() for name in "ab"}
    for k in range(5):
        for name in "ab":
            np.testing.assert_array_equal(evaluate(contexts[name], *pairs[name][k]), alone[name][k])
        # Each context still holds its own model state: re-evaluating a gives a's value.
        np.testing.assert_array_equal(u_port.Eval(contexts["a"]), alone["a"][k])
    clone = contexts["a"].Clone()
    np.testing.assert_array_equal(evaluate(clone, *pairs["b"][0]), alone["b"][0])
    np.testing.assert_array_equal(u_port.Eval(contexts["a"]), alone["a"][-1])


def test_contexts_and_numpy_calls_on_two_threads_give_the_serial_values(controller):
    import sys
    import threading

    rng = np.random.default_rng(13)
    work = [[(rng.uniform(-3, 3, 4), rng.normal(size=2)) for _ in range(200)] for _ in range(2)]
    serial = [[controller.CalcControl(x, v) for x, v in pairs] for pairs in work]
    results: list[list] = [[], [], [], []]

    def through_context(i):
        context = controller.CreateDefaultContext()
        for x, v in work[i]:
            controller.GetInputPort("x").FixValue(context, x)
            controller.GetInputPort("v").FixValue(context, v)
            results[i].append(np.array(controller.GetOutputPort("u").Eval(context)))

    def through_numpy(i):
        results[2 + i] = [controller.CalcControl(x, v) for x, v in work[i]]

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=f, args=(i,)) for f in (through_context, through_numpy)
                   for i in range(2)]  # fmt: skip
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        sys.setswitchinterval(interval)
    for i in range(2):
        np.testing.assert_array_equal(np.array(results[i]), np.array(serial[i]))
        np.testing.assert_array_equal(np.array(results[2 + i]), np.array(serial[i]))


# --- LearnedCorrection ---------------------------------------------------------------------


def test_learned_correction_ports_and_default_theta(parameterization):
    system = LearnedCorrection(parameterization)
    assert port_layout(system) == ({"x": 4, "v": 2}, {"delta_u": 2})
    ctx = system.CreateDefaultContext()
    np.testing.assert_array_equal(system.GetTheta(ctx), np.zeros(parameterization.num_parameters))
    assert system.parameterization is parameterization


def test_learned_correction_theta_round_trip(parameterization):
    system = LearnedCorrection(parameterization)
    ctx = system.CreateDefaultContext()
    theta = np.random.default_rng(6).normal(size=parameterization.num_parameters)
    system.SetTheta(ctx, theta)
    np.testing.assert_array_equal(system.GetTheta(ctx), theta)
    fresh = system.CreateDefaultContext()
    np.testing.assert_array_equal(system.GetTheta(fresh), 0.0)  # theta lives in the Context


def test_learned_correction_default_theta_argument(parameterization):
    theta = np.arange(parameterization.num_parameters, dtype=float)
    system = LearnedCorrection(parameterization, theta)
    np.testing.assert_array_equal(system.GetTheta(system.CreateDefaultContext()), theta)


@pytest.mark.parametrize("bad", ["short", "long", "matrix", "nan", "inf"])
def test_learned_correction_rejects_bad_theta(parameterization, bad):
    p = parameterization.num_parameters
    theta = {
        "short": np.zeros(p - 1),
        "long": np.zeros(p + 1),
        "matrix": np.zeros((1, p)),
        "nan": np.full(p, np.nan),
        "inf": np.concatenate([np.zeros(p - 1), [np.inf]]),
    }[bad]
    system = LearnedCorrection(parameterization)
    ctx = system.CreateDefaultContext()
    with pytest.raises(ValueError, match="theta"):
        system.SetTheta(ctx, theta)
    with pytest.raises(ValueError, match="theta"):
        LearnedCorrection(parameterization, theta)


def test_learned_correction_output_equals_parameterization(parameterization, states):
    system = LearnedCorrection(parameterization)
    ctx = system.CreateDefaultContext()
    rng = np.random.default_rng(8)
    theta = rng.normal(size=parameterization.num_parameters)
    system.SetTheta(ctx, theta)
    for x in states:
        v = rng.normal(size=2)
        system.GetInputPort("x").FixValue(ctx, x)
        system.GetInputPort("v").FixValue(ctx, v)
        np.testing.assert_allclose(
            system.GetOutputPort("delta_u").Eval(ctx),
            parameterization.correction(theta, x, v),
            rtol=1e-13,
        )


# --- SampleSequenceSource ------------------------------------------------------------------


def test_sample_sequence_source_ports():
    source = SampleSequenceSource(2, 5, DT)
    assert port_layout(source) == ({}, {"y": 2})
    assert source.num_samples == 5


def test_sample_sequence_source_plays_rows_then_holds_the_last():
    source = SampleSequenceSource(2, 4, DT)
    ctx = source.CreateDefaultContext()
    table = np.random.default_rng(9).normal(size=(4, 2))
    source.SetTable(ctx, table)
    port = source.GetOutputPort("y")
    for k in range(4):
        for t in (k * DT, (k + 0.5) * DT, (k + 1) * DT - 1e-6):
            ctx.SetTime(t)
            np.testing.assert_array_equal(port.Eval(ctx), table[k], err_msg=f"t={t}")
    for t in (4 * DT, 4.5 * DT, 100.0):
        ctx.SetTime(t)
        np.testing.assert_array_equal(port.Eval(ctx), table[-1])


def test_sample_sequence_source_sample_times_in_floating_point():
    """t_k computed as k * dt may round below k dt (3 * 0.05 / 0.05 < 3); row k still plays."""
    source = SampleSequenceSource(1, 10, DT)
    ctx = source.CreateDefaultContext()
    source.SetTable(ctx, np.arange(10.0)[:, None])
    for k in range(10):
        for t in (k * DT, sum([DT] * k)):
            ctx.SetTime(t)
            assert source.GetOutputPort("y").Eval(ctx)[0] == k


def test_sample_sequence_source_default_table_is_zero():
    source = SampleSequenceSource(3, 2, DT)
    ctx = source.CreateDefaultContext()
    np.testing.assert_array_equal(source.GetOutputPort("y").Eval(ctx), np.zeros(3))


@pytest.mark.parametrize("shape", [(4,), (3, 2), (4, 3), (2, 4), (8,)])
def test_sample_sequence_source_rejects_wrong_table_shape(shape):
    source = SampleSequenceSource(2, 4, DT)
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        source.SetTable(source.CreateDefaultContext(), np.zeros(shape))


@pytest.mark.parametrize("period", [0.0, -0.05, math.nan, math.inf])
def test_sample_sequence_source_rejects_bad_period(period):
    with pytest.raises(ValueError, match="period"):
        SampleSequenceSource(2, 4, period)


@pytest.mark.parametrize(("size", "num_samples"), [(0, 4), (2, 0)])
def test_sample_sequence_source_rejects_empty(size, num_samples):
    with pytest.raises(ValueError, match="num_samples"):
        SampleSequenceSource(size, num_samples, DT)


# --- LossLogger ----------------------------------------------------------------------------


def test_loss_logger_ports(reference):
    logger = LossLogger(reference)
    assert port_layout(logger) == ({"xi": 4, "v": 2}, {"loss": 1})
    ctx = logger.CreateDefaultContext()
    assert ctx.num_discrete_state_groups() == 1


def test_loss_logger_is_nan_before_its_first_sample(reference):
    logger = LossLogger(reference)
    ctx = logger.CreateDefaultContext()
    logger.GetInputPort("xi").FixValue(ctx, np.ones(4))
    logger.GetInputPort("v").FixValue(ctx, np.ones(2))
    assert np.isnan(logger.GetOutputPort("loss").Eval(ctx)[0])


def test_loss_logger_after_a_sample(reference):
    logger = LossLogger(reference)
    ctx = logger.CreateDefaultContext()
    rng = np.random.default_rng(10)
    xi_k, v_k, xi_next = rng.normal(size=4), rng.normal(size=2), rng.normal(size=4)
    xi_port = logger.GetInputPort("xi")
    xi_port.FixValue(ctx, xi_k)
    logger.GetInputPort("v").FixValue(ctx, v_k)
    attribute = logger.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (attribute.period_sec(), attribute.offset_sec()) == (DT, 0.0)
    ctx.SetTime(0.0)
    ctx.get_mutable_discrete_state().SetFrom(logger.EvalUniquePeriodicDiscreteUpdate(ctx))
    # At the sample itself the output compares xi_k with itself: only Bbar v_k - (I - Abar) xi_k.
    residual_now = reference.Bbar @ v_k - (xi_k - reference.Abar @ xi_k)
    np.testing.assert_allclose(
        logger.GetOutputPort("loss").Eval(ctx)[0], residual_now @ residual_now, rtol=1e-12
    )
    ctx.SetTime(DT)
    xi_port.FixValue(ctx, xi_next)
    logger.GetInputPort("v").FixValue(ctx, rng.normal(size=2))  # v now has no effect
    residual = reference.Bbar @ v_k - (xi_next - reference.Abar @ xi_k)
    loss = logger.GetOutputPort("loss").Eval(ctx)[0]
    np.testing.assert_allclose(loss, residual @ residual, rtol=1e-12)
    np.testing.assert_allclose(loss, reference.loss(xi_k, xi_next, v_k), rtol=1e-12)


def test_loss_logger_is_zero_on_the_reference(reference):
    logger = LossLogger(reference)
    ctx = logger.CreateDefaultContext()
    xi_k, v_k = np.array([0.1, -0.2, 0.3, 0.4]), np.array([1.0, -2.0])
    logger.GetInputPort("xi").FixValue(ctx, xi_k)
    logger.GetInputPort("v").FixValue(ctx, v_k)
    ctx.get_mutable_discrete_state().SetFrom(logger.EvalUniquePeriodicDiscreteUpdate(ctx))
    logger.GetInputPort("xi").FixValue(ctx, reference.Abar @ xi_k + reference.Bbar @ v_k)
    assert logger.GetOutputPort("loss").Eval(ctx)[0] == pytest.approx(0.0, abs=1e-28)


def test_linearizing_controller_agrees_with_drakes_inverse_dynamics():
    """An independent check: Drake's InverseDynamics (kInverseDynamics) computes
    M v + C q' - tau_g - tau_force-elements of the same model."""
    factory = DoublePendulumFactory()
    model = factory.make_plant(factory.nominal_params(0.5))
    ours = MultibodyLinearizingController(model)
    drake = InverseDynamics(model, InverseDynamics.InverseDynamicsMode.kInverseDynamics)
    context = drake.CreateDefaultContext()
    rng = np.random.default_rng(11)
    for _ in range(5):
        x = rng.uniform(-3, 3, 4)
        v = rng.uniform(-2, 2, 2)
        drake.get_input_port(0).FixValue(context, x)
        drake.get_input_port(1).FixValue(context, v)
        np.testing.assert_allclose(
            ours.CalcControl(x, v), drake.get_output_port(0).Eval(context), rtol=1e-12, atol=1e-12
        )
