"""The closed-form references: figure-eight, corkscrew and their shared base."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbl_drake.systems.closed_form_reference import (
    ClosedFormReference,
    polynomial_chain,
    sinusoid_chain,
)
from fbl_drake.systems.corkscrew_reference import CorkscrewReference
from fbl_drake.systems.figure_eight_reference import FigureEightReference

QUADROTOR_GAMMA = (4, 4, 4, 2)
G = 9.81


def _figure_eight_outputs(t: float, a=math.pi, z0=5.0, h=2.0, yaw=math.pi / 2, w=1.0):
    return np.array(
        [
            a * math.sin(w * t),
            a * math.cos(w * t / 2),
            z0 - h * math.sin(w * t),
            yaw * math.sin(w * t / 2),
        ]
    )


def _corkscrew_outputs(t: float, r=2.0, w=1.0, z0=1.0, c=0.25, a=math.pi / 4, b=0.5):
    return np.array([r * math.cos(w * t), r * math.sin(w * t), z0 + c * t, a * math.sin(b * t)])


# Each case: (name, constructor keyword arguments, the closed form y(t) written here).
CASES = {
    "figure_eight": (FigureEightReference, {}, _figure_eight_outputs),
    "figure_eight_custom": (
        FigureEightReference,
        dict(amplitude=1.5, altitude=2.0, altitude_amplitude=0.5, yaw_amplitude=0.3, frequency=2.0),
        lambda t: _figure_eight_outputs(t, a=1.5, z0=2.0, h=0.5, yaw=0.3, w=2.0),
    ),
    "corkscrew": (CorkscrewReference, {}, _corkscrew_outputs),
    "corkscrew_custom": (
        CorkscrewReference,
        dict(
            radius=1.2,
            angular_rate=-0.7,
            altitude=-1.0,
            climb_rate=-0.4,
            yaw_amplitude=1.0,
            yaw_frequency=1.3,
        ),
        lambda t: _corkscrew_outputs(t, r=1.2, w=-0.7, z0=-1.0, c=-0.4, a=1.0, b=1.3),
    ),
}


def _chains(source, t: float) -> list[np.ndarray]:
    """Per output, (y, y', ..., y^(gamma_j)) read from the ports at time t."""
    context = source.CreateDefaultContext()
    context.SetTime(t)
    xi_d = source.GetOutputPort("xi_d").Eval(context)
    feedforward = source.GetOutputPort("feedforward").Eval(context)
    starts = np.cumsum((0,) + source.relative_degree[:-1])
    return [
        np.append(xi_d[s : s + g], feedforward[j])
        for j, (s, g) in enumerate(zip(starts, source.relative_degree, strict=True))
    ]


def _central_difference(f, t: float, order: int, h: float) -> np.ndarray:
    """The order-th derivative of f at t by the central difference of step h (error O(h²))."""
    return (
        sum(
            (-1) ** k * math.comb(order, k) * f(t + (0.5 * order - k) * h) for k in range(order + 1)
        )
        / h**order
    )


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("gamma", [QUADROTOR_GAMMA, (1, 2, 3, 5)])
@pytest.mark.parametrize("t", [0.0, 0.83, 4.1, 17.5])
def test_outputs_and_derivatives_match_finite_differences(case, gamma, t):
    cls, kwargs, closed_form = CASES[case]
    source = cls(gamma, **kwargs)
    chains = _chains(source, t)
    np.testing.assert_allclose([c[0] for c in chains], closed_form(t), rtol=1e-13, atol=1e-13)
    for j, chain in enumerate(chains):
        # Every derivative (xi_d slots and the feedforward) against differences of y itself.
        for k in range(1, gamma[j] + 1):
            expected = _central_difference(lambda s, j=j: closed_form(s)[j], t, k, h=1e-2)
            assert chain[k] == pytest.approx(expected, rel=1e-3, abs=1e-3), (j, k)
        # Each slot is the derivative of the one before, to the precision of a fine step.
        for k in range(1, gamma[j] + 1):
            h = 1e-6
            plus, minus = _chains(source, t + h)[j][k - 1], _chains(source, t - h)[j][k - 1]
            assert chain[k] == pytest.approx((plus - minus) / (2 * h), rel=1e-7, abs=1e-7), (j, k)


@pytest.mark.parametrize("case", sorted(CASES))
def test_ports_and_parameters_in_the_context(case):
    cls, kwargs, _ = CASES[case]
    source = cls(QUADROTOR_GAMMA, **kwargs)
    assert source.relative_degree == QUADROTOR_GAMMA
    assert source.num_input_ports() == 0
    assert source.GetOutputPort("xi_d").size() == 14
    assert source.GetOutputPort("feedforward").size() == 4
    context = source.CreateDefaultContext()
    assert context.num_continuous_states() == 0
    assert context.num_discrete_state_groups() == 0
    fields = source.GetReference(context)
    assert context.num_numeric_parameter_groups() == len(fields)
    for name, value in kwargs.items():
        assert fields[name] == value
    assert all(isinstance(value, float) for value in fields.values())


def test_figure_eight_follows_its_context():
    source = FigureEightReference()
    context = source.CreateDefaultContext()
    source.SetReference(context, amplitude=1.0, frequency=0.5)
    fields = source.GetReference(context)
    assert (fields["amplitude"], fields["frequency"], fields["altitude"]) == (1.0, 0.5, 5.0)
    context.SetTime(1.3)
    xi_d = source.GetOutputPort("xi_d").Eval(context)
    np.testing.assert_allclose(
        xi_d[[0, 4, 8, 12]],
        _figure_eight_outputs(1.3, a=1.0, w=0.5),
        rtol=1e-13,
    )


def test_corkscrew_follows_its_context():
    source = CorkscrewReference()
    context = source.CreateDefaultContext()
    source.SetReference(context, radius=0.5, climb_rate=-1.0)
    context.SetTime(2.0)
    chains = _chains(source, 2.0)  # A default context: still the default corkscrew.
    np.testing.assert_allclose([c[0] for c in chains], _corkscrew_outputs(2.0), rtol=1e-13)
    xi_d = source.GetOutputPort("xi_d").Eval(context)
    np.testing.assert_allclose(
        xi_d[[0, 4, 8, 12]], _corkscrew_outputs(2.0, r=0.5, c=-1.0), rtol=1e-13
    )
    np.testing.assert_allclose(xi_d[9:12], [-1.0, 0.0, 0.0], atol=1e-15)  # ż, z̈, z⃛


def _flat_thrust_and_tilt(source, t: float) -> tuple[float, float]:
    """Thrust per unit mass and tilt (rad) of the flat state that follows the reference."""
    chains = _chains(source, t)
    acceleration = np.array([chains[i][2] for i in range(3)])
    thrust_vector = acceleration + [0.0, 0.0, G]
    thrust = np.linalg.norm(thrust_vector)
    return thrust, math.acos(thrust_vector[2] / thrust)


def test_default_corkscrew_keeps_thrust_and_attitude_as_documented():
    source = CorkscrewReference()
    flat = np.array([_flat_thrust_and_tilt(source, t) for t in np.linspace(0.0, 20.0, 201)])
    # Constant thrust sqrt(g² + (R w²)²) and tilt atan(R w² / g): 10.01 and 11.5 degrees.
    np.testing.assert_allclose(flat[:, 0], math.hypot(G, 2.0), rtol=1e-12)
    np.testing.assert_allclose(np.degrees(flat[:, 1]), math.degrees(math.atan(2.0 / G)))
    assert np.degrees(flat[:, 1]).max() < 12.0
    # The reference's own yaw rate stays within a b.
    yaw_rates = [_chains(source, t)[3][1] for t in np.linspace(0.0, 20.0, 201)]
    assert max(np.abs(yaw_rates)) <= math.pi / 4 * 0.5 + 1e-12


def test_default_figure_eight_stays_within_thirty_degrees_of_tilt():
    source = FigureEightReference()
    flat = np.array([_flat_thrust_and_tilt(source, t) for t in np.linspace(0.0, 20.0, 401)])
    assert 7.5 < flat[:, 0].min() and flat[:, 0].max() < 12.5
    assert np.degrees(flat[:, 1]).max() < 30.0


# ------------------------------------------------------------------------- bad arguments


@pytest.mark.parametrize("cls", [FigureEightReference, CorkscrewReference])
@pytest.mark.parametrize(
    "relative_degree, message",
    [
        ((4, 4, 4), "4 entries, one per output"),
        ((4, 4, 4, 2, 1), "4 entries, one per output"),
        (4, "4 entries, one per output"),
        ((4, 4, 0, 2), "positive integers"),
        ((4, 4, 4, 2.0), "positive integers"),
    ],
)
def test_bad_relative_degree_is_rejected(cls, relative_degree, message):
    with pytest.raises(ValueError, match=message):
        cls(relative_degree)


@pytest.mark.parametrize(
    "cls, kwargs, message",
    [
        (FigureEightReference, {"amplitude": math.nan}, "amplitude must be a finite number"),
        (FigureEightReference, {"altitude": math.inf}, "altitude must be a finite number"),
        (FigureEightReference, {"yaw_amplitude": "big"}, "yaw_amplitude must be a finite"),
        (FigureEightReference, {"frequency": -1.0}, "frequency must be >= 0"),
        (CorkscrewReference, {"radius": -2.0}, "radius must be >= 0"),
        (CorkscrewReference, {"yaw_frequency": -0.5}, "yaw_frequency must be >= 0"),
        (CorkscrewReference, {"climb_rate": True}, "climb_rate must be a finite number"),
        (CorkscrewReference, {"angular_rate": [1.0]}, "angular_rate must be a finite number"),
    ],
)
def test_bad_parameters_name_the_field(cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cls(**kwargs)
    source = cls()
    with pytest.raises(ValueError, match=message):
        source.SetReference(source.CreateDefaultContext(), **kwargs)


def test_set_reference_rejects_unknown_names():
    source = CorkscrewReference()
    with pytest.raises(ValueError, match="no parameter pitch.*radius, angular_rate"):
        source.SetReference(source.CreateDefaultContext(), pitch=1.0)


# ------------------------------------------------------------------------------ the base


def test_chain_helpers_are_exact():
    np.testing.assert_allclose(
        sinusoid_chain(0.4, 3, 2.0, 3.0, 0.1),
        [
            2 * math.sin(1.3),
            6 * math.cos(1.3),
            -18 * math.sin(1.3),
            -54 * math.cos(1.3),
        ],
        rtol=1e-14,
    )
    np.testing.assert_array_equal(sinusoid_chain(1.0, 2, 1.5, 0.0, 0.5 * math.pi), [1.5, 0, 0])
    # p = 1 + 2 t + 3 t², at t = 2: (17, 14, 6, 0, 0).
    np.testing.assert_allclose(polynomial_chain(2.0, 4, (1.0, 2.0, 3.0)), [17, 14, 6, 0, 0])


def test_base_checks_its_chains():
    def constant(t, order, parameters):
        return [parameters["level"]] + [0.0] * order

    source = ClosedFormReference((3, 1), [constant, constant], {"level": 0.5})
    context = source.CreateDefaultContext()
    np.testing.assert_array_equal(source.GetOutputPort("xi_d").Eval(context), [0.5, 0, 0, 0.5])
    with pytest.raises(ValueError, match="has 1 outputs, but the relative degree"):
        ClosedFormReference((3, 1), [constant], {"level": 0.5})
    with pytest.raises(ValueError, match="output 1: the chain must return 2 finite values"):
        ClosedFormReference((3, 1), [constant, lambda t, order, p: [1.0]], {"level": 0.5})
    with pytest.raises(ValueError, match="level must be a finite number"):
        ClosedFormReference((3, 1), [constant, constant], {"level": math.nan})
