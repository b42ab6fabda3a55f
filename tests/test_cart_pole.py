"""The cart-pole family: its model, its derived linearization (gamma = 2, A = (M⁻¹)₁₁ > 0),
its nominal model, its internal states and its Meshcat drawing."""

import math

import numpy as np
import pytest
from meshcat_html import keyframes

from fbl_drake.diagrams.tracking_diagram import TrackingResult
from fbl_drake.experiments import animation
from fbl_drake.plants import CartPoleFactory, CartPoleParams, MakeCartPolePlant


def closed_form(params: CartPoleParams, x: np.ndarray) -> tuple[float, float]:
    """b(x), A(x) of y = cart position for a point-mass pole with joint damping: the
    pole's mass at (x - l sin q, -l cos q) (a turn q about +y), so
    (m_c + m_p) x'' - m_p l cos q q'' + m_p l sin q q'² = u - d_c x' and
    -m_p l cos q x'' + m_p l² q'' + m_p g l sin q = -d_p q'."""
    mc, mp, length = params.cart_mass, params.pole_mass, params.pole_length
    _, q, v, w = x
    s, c = math.sin(q), math.cos(q)
    denominator = mc + mp * s**2
    drift = -params.cart_damping * v - mp * s * (params.gravity * c + length * w**2)
    drift -= params.pole_damping * c * w / length
    return drift / denominator, 1.0 / denominator


def test_the_model_has_one_actuator_on_the_cart_and_named_states():
    plant = MakeCartPolePlant(CartPoleParams())
    assert plant.num_positions() == 2 and plant.num_actuators() == 1
    np.testing.assert_array_equal(plant.MakeActuationMatrix(), [[1.0], [0.0]])
    assert CartPoleFactory().state_names() == ("cart_x", "pole_q", "cart_v", "pole_w")


def test_the_pole_hangs_down_at_angle_zero():
    plant = MakeCartPolePlant(CartPoleParams())
    context = plant.CreateDefaultContext()
    plant.get_actuation_input_port().FixValue(context, [0.0])
    for angle, sign in ((0.3, -1.0), (-0.3, 1.0)):  # gravity pulls it back towards 0
        plant.SetPositionsAndVelocities(context, [0.0, angle, 0.0, 0.0])
        derivatives = plant.EvalTimeDerivatives(context).CopyToVector()
        assert sign * derivatives[3] > 1.0
    plant.SetPositionsAndVelocities(context, [0.4, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(plant.EvalTimeDerivatives(context).CopyToVector(), 0, atol=1e-12)


def test_the_derived_linearization_is_the_closed_form_with_a_positive_decoupling():
    factory = CartPoleFactory()
    params = factory.true_params()
    linearization = factory.linearization(params)
    assert linearization.relative_degree == (2,)
    np.testing.assert_array_equal(linearization.xi_matrix, [[1, 0, 0, 0], [0, 0, 1, 0]])
    plant = MakeCartPolePlant(params)
    context = plant.CreateDefaultContext()
    states = factory.default_state_box().sample(np.random.default_rng(3), 20)
    states[0, 1] = 2.5  # beyond X: A stays positive at any angle
    for x in states:
        b, A = linearization.drift_and_decoupling(x)
        plant.SetPositionsAndVelocities(context, x)
        m_inverse = np.linalg.inv(plant.CalcMassMatrix(context))
        drift, decoupling = closed_form(params, x)
        assert A[0, 0] == pytest.approx(m_inverse[0, 0], rel=1e-12)
        assert A[0, 0] == pytest.approx(decoupling, rel=1e-12) and A[0, 0] > 0
        assert b[0] == pytest.approx(drift, rel=1e-10, abs=1e-12)


def test_the_nominal_model_scales_both_masses_only():
    factory = CartPoleFactory(CartPoleParams(cart_mass=2.0, pole_mass=0.4))
    nominal = factory.nominal_params(0.5)
    assert (nominal.cart_mass, nominal.pole_mass) == (1.0, 0.2)
    kept = ("pole_length", "cart_damping", "pole_damping", "gravity")
    assert all(getattr(nominal, k) == getattr(factory.true_params(), k) for k in kept)
    with pytest.raises(ValueError, match="scale"):
        factory.nominal_params(0.0)


def test_the_internal_states_are_the_pole_angle_and_rate_with_bounds():
    factory = CartPoleFactory(angle_bound=1.0, pole_rate_bound=6.0)
    assert factory.internal_states == (1, 3) and factory.angle_indices == (1,)
    assert factory.internal_bounds == ((-1.0, 1.0), (-6.0, 6.0))
    box = factory.default_state_box()
    assert box.low == (-1.0, -0.5, -1.0, -2.0) and box.high == (1.0, 0.5, 1.0, 2.0)


@pytest.mark.parametrize(
    ("make", "named"),
    [
        (lambda: CartPoleParams(pole_mass=0.0), "pole_mass"),
        (lambda: CartPoleParams(pole_length=-1.0), "pole_length"),
        (lambda: CartPoleParams(cart_damping=math.nan), "cart_damping"),
        (lambda: CartPoleFactory(angle_bound=0.0), "angle_bound"),
        (lambda: CartPoleFactory(rate_limit=-1.0), "rate_limit"),
    ],
)
def test_bad_parameters_are_named(make, named):
    with pytest.raises(ValueError, match=named):
        make()


def test_the_drawing_moves_the_cart_and_turns_the_pole(tmp_path):
    times = np.arange(5) * 0.05
    x = np.zeros((5, 4))
    x[:, 0] = np.linspace(0.0, 0.4, 5)
    x[:, 1] = np.linspace(0.0, 0.2, 5)
    y_desired = np.linspace(0.0, 0.5, 5)[:, None]
    run = TrackingResult(times, x[:, :1], y_desired, 0.0, False, x=x)
    html = animation.write_tracking_animation(CartPoleFactory(), run, tmp_path / "cp.html")
    tracks = keyframes(html.read_text(encoding="utf-8"))
    cart, pole, desired = (
        tracks[f"/drake/{p}"] for p in ("plant/cart", "plant/cart/pole", "desired/cart")
    )
    assert len(cart) == len(pole) == len(desired) == 5
    assert cart[-1][1][0] == pytest.approx(0.4) and desired[-1][1][0] == pytest.approx(0.5)
    assert cart[0][1][1:] == pytest.approx(cart[-1][1][1:])  # on its rail
