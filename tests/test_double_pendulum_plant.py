"""Layer 1 checks of the double pendulum plant against the textbook point-mass model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbl_drake.models import model_text
from fbl_drake.plants import DoublePendulumFactory, DoublePendulumParams, MakeDoublePendulumPlant

NON_UNIT = DoublePendulumParams(
    m1=1.3, m2=0.7, l1=0.9, l2=1.2, damping1=0.5, damping2=0.5, gravity=9.81
)
PARAMS = {"default": DoublePendulumParams(), "non_unit": NON_UNIT}


def closed_form(p: DoublePendulumParams, x: np.ndarray) -> tuple[np.ndarray, ...]:
    """(M, C q', tau_g) of the point-mass double pendulum, q from the downward vertical."""
    q1, q2, qd1, qd2 = x
    m1, m2, l1, l2, g = p.m1, p.m2, p.l1, p.l2, p.gravity
    c2 = math.cos(q2)
    m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2
    m12 = m2 * l2**2 + m2 * l1 * l2 * c2
    m22 = m2 * l2**2
    mass = np.array([[m11, m12], [m12, m22]])
    h = m2 * l1 * l2 * math.sin(q2)
    bias = np.array([-h * (2 * qd1 * qd2 + qd2**2), h * qd1**2])
    s12 = math.sin(q1 + q2)
    tau_g = np.array([-(m1 + m2) * g * l1 * math.sin(q1) - m2 * g * l2 * s12, -m2 * g * l2 * s12])
    return mass, bias, tau_g


@pytest.fixture(scope="module", params=sorted(PARAMS))
def plant_and_params(request):
    params = PARAMS[request.param]
    return MakeDoublePendulumPlant(params), params


@pytest.fixture(scope="module")
def states() -> np.ndarray:
    """Six seeded states: angles anywhere, rates up to 3 rad/s."""
    rng = np.random.default_rng(20240611)
    q = rng.uniform(-math.pi, math.pi, size=(6, 2))
    qd = rng.uniform(-3.0, 3.0, size=(6, 2))
    return np.hstack([q, qd])


def test_plant_structure(plant_and_params):
    plant, _ = plant_and_params
    assert plant.is_finalized()
    assert plant.time_step() == 0.0
    assert (plant.num_positions(), plant.num_velocities(), plant.num_actuators()) == (2, 2, 2)
    assert plant.get_state_output_port().size() == 4
    assert plant.get_actuation_input_port().size() == 2
    np.testing.assert_array_equal(plant.MakeActuationMatrix(), np.eye(2))


@pytest.mark.parametrize(
    ("method", "term"),
    [("CalcMassMatrix", 0), ("CalcBiasTerm", 1), ("CalcGravityGeneralizedForces", 2)],
)
def test_the_plant_matches_the_closed_form(plant_and_params, states, method, term):
    """The mass matrix, the bias term and the gravity forces of the closed form."""
    plant, params = plant_and_params
    ctx = plant.CreateDefaultContext()
    for x in states:
        plant.SetPositionsAndVelocities(ctx, x)
        expected = closed_form(params, x)[term]
        np.testing.assert_allclose(getattr(plant, method)(ctx), expected, rtol=1e-12, atol=1e-12)


def test_hanging_down_is_an_equilibrium(plant_and_params):
    plant, _ = plant_and_params
    ctx = plant.CreateDefaultContext()
    plant.get_actuation_input_port().FixValue(ctx, np.zeros(2))
    np.testing.assert_array_equal(plant.GetPositionsAndVelocities(ctx), np.zeros(4))
    derivatives = plant.EvalTimeDerivatives(ctx).CopyToVector()
    np.testing.assert_allclose(derivatives, np.zeros(4), atol=1e-14)


def test_unforced_dynamics_include_joint_friction(plant_and_params, states):
    """With u = 0: q'' solves M q'' = -C q' + tau_g - 0.5 q'."""
    plant, params = plant_and_params
    ctx = plant.CreateDefaultContext()
    plant.get_actuation_input_port().FixValue(ctx, np.zeros(2))
    damping = np.array([params.damping1, params.damping2])
    np.testing.assert_array_equal(damping, [0.5, 0.5])
    for x in states:
        plant.SetPositionsAndVelocities(ctx, x)
        mass, bias, tau_g = closed_form(params, x)
        expected_qdd = np.linalg.solve(mass, -bias + tau_g - damping * x[2:])
        derivatives = plant.EvalTimeDerivatives(ctx).CopyToVector()
        np.testing.assert_allclose(derivatives[:2], x[2:], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(derivatives[2:], expected_qdd, rtol=1e-10, atol=1e-10)


def test_actuation_enters_as_joint_torque(plant_and_params, states):
    plant, params = plant_and_params
    ctx = plant.CreateDefaultContext()
    u = np.array([1.7, -0.4])
    plant.get_actuation_input_port().FixValue(ctx, u)
    x = states[0]
    plant.SetPositionsAndVelocities(ctx, x)
    mass, bias, tau_g = closed_form(params, x)
    expected_qdd = np.linalg.solve(mass, u - bias + tau_g - 0.5 * x[2:])
    derivatives = plant.EvalTimeDerivatives(ctx).CopyToVector()
    np.testing.assert_allclose(derivatives[2:], expected_qdd, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("field", ["m1", "m2", "l1", "l2"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_params_reject_non_positive_mass_or_length(field, value):
    with pytest.raises(ValueError, match=rf"DoublePendulumParams\.{field} must be > 0"):
        DoublePendulumParams(**{field: value})


@pytest.mark.parametrize("field", ["damping1", "damping2", "gravity"])
def test_params_reject_negative_damping_or_gravity(field):
    with pytest.raises(ValueError, match=rf"DoublePendulumParams\.{field} must be >= 0"):
        DoublePendulumParams(**{field: -0.1})


@pytest.mark.parametrize("field", ["m1", "l2", "damping1", "gravity"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_params_reject_non_finite(field, value):
    with pytest.raises(ValueError, match=rf"DoublePendulumParams\.{field} must be finite"):
        DoublePendulumParams(**{field: value})


def test_params_accept_zero_damping_and_gravity():
    params = DoublePendulumParams(damping1=0.0, damping2=0.0, gravity=0.0)
    assert (params.damping1, params.damping2, params.gravity) == (0.0, 0.0, 0.0)


def test_scaled_scales_masses_and_lengths_only():
    scaled = NON_UNIT.scaled(mass=2.0, length=0.5)
    assert scaled == DoublePendulumParams(
        m1=2.6, m2=1.4, l1=0.45, l2=0.6, damping1=0.5, damping2=0.5, gravity=9.81
    )
    assert NON_UNIT.m1 == 1.3  # frozen original untouched


def test_factory_nominal_params_halves_masses_and_lengths():
    factory = DoublePendulumFactory(NON_UNIT)
    assert factory.true_params() == NON_UNIT
    nominal = factory.nominal_params(0.5)
    np.testing.assert_allclose(
        [nominal.m1, nominal.m2, nominal.l1, nominal.l2], [0.65, 0.35, 0.45, 0.6], rtol=1e-15
    )
    assert (nominal.damping1, nominal.damping2, nominal.gravity) == (0.5, 0.5, 9.81)
    assert factory.nominal_params(1.0) == NON_UNIT


@pytest.mark.parametrize("scale", [0.0, -0.5, math.nan, math.inf])
def test_factory_rejects_bad_scale(scale):
    with pytest.raises(ValueError, match="scale"):
        DoublePendulumFactory().nominal_params(scale)


def test_factory_structure():
    factory = DoublePendulumFactory()
    assert factory.relative_degree == (2, 2)
    assert factory.angle_indices == (0, 1)
    assert factory.num_outputs == 2
    assert factory.num_states == 4


def test_xi_selector_reorders_state_per_output():
    selector = DoublePendulumFactory().xi_selector()
    assert selector.shape == (4, 4)
    x = np.array([1.0, 2.0, 3.0, 4.0])  # (q1, q2, q1', q2')
    np.testing.assert_array_equal(selector @ x, [1.0, 3.0, 2.0, 4.0])  # (q1, q1', q2, q2')


def test_default_state_box():
    box = DoublePendulumFactory(rate_limit=0.5).default_state_box()
    np.testing.assert_allclose(box.low, [-math.pi, -math.pi, -0.5, -0.5])
    np.testing.assert_allclose(box.high, [math.pi, math.pi, 0.5, 0.5])
    samples = box.sample(np.random.default_rng(3), 2000)
    assert samples.shape == (2000, 4)
    assert np.all(samples >= np.array(box.low)) and np.all(samples <= np.array(box.high))
    again = box.sample(np.random.default_rng(3), 2000)
    np.testing.assert_array_equal(samples, again)


@pytest.mark.parametrize("rate_limit", [-1.0, math.nan, math.inf])
def test_factory_rejects_bad_rate_limit(rate_limit):
    with pytest.raises(ValueError, match="rate_limit"):
        DoublePendulumFactory(rate_limit=rate_limit)


def test_model_text_reads_shipped_template():
    text = model_text("double_pendulum.sdf")
    assert "<sdf" in text and "${m1}" in text


def test_model_text_unknown_name_lists_shipped_files():
    with pytest.raises(FileNotFoundError, match="no_such_model.urdf") as info:
        model_text("no_such_model.urdf")
    assert "double_pendulum.sdf" in str(info.value)
