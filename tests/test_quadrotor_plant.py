"""Layer 1-2 checks of the 14-state quadrotor against an independent closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression, MakeVectorVariable, Variable
from pydrake.systems.analysis import Simulator

from fbl_drake.plants.quadrotor_plant import (
    ATTITUDE_MODELS,
    INPUT_NAMES,
    STATE_NAMES,
    QuadrotorParams,
    QuadrotorPlant,
)

# Unequal inertias, so that the rigid-body model's gyroscopic terms are exercised.
NON_UNIT = QuadrotorParams(m=1.3, Ix=0.8, Iy=1.1, Iz=1.5, gravity=9.81)


def _rotation(axis: int, angle: float) -> np.ndarray:
    """The elementary rotation about x (0), y (1) or z (2)."""
    c, s = math.cos(angle), math.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    rotation = np.eye(3)
    rotation[i, i], rotation[i, j], rotation[j, i], rotation[j, j] = c, -s, s, c
    return rotation


def _attitude_matrix(pitch: float, roll: float, yaw: float) -> np.ndarray:
    return _rotation(2, yaw) @ _rotation(1, pitch) @ _rotation(0, roll)


def _euler_rate_matrix(pitch: float, roll: float) -> np.ndarray:
    """E with ω_body = E (roll', pitch', yaw'), built from R = Rz Ry Rx column by column."""
    e = np.eye(3)
    roll_axis = e[0]  # Rx is applied last: a roll rate spins about the body x axis.
    pitch_axis = _rotation(0, roll).T @ e[1]
    yaw_axis = (_rotation(1, pitch) @ _rotation(0, roll)).T @ e[2]
    return np.column_stack([roll_axis, pitch_axis, yaw_axis])


def closed_form(x: np.ndarray, u: np.ndarray, p: QuadrotorParams, attitude: str) -> np.ndarray:
    """ẋ from rotation matrices and Euler's equations, written independently of the plant."""
    pitch, roll, yaw = x[3:6]
    thrust, thrust_rate = x[9:11]
    q, r, rate_p = x[11:14]
    acceleration = thrust / p.m * _attitude_matrix(pitch, roll, yaw)[:, 2] - [0, 0, p.gravity]
    if attitude == "paper":
        pitch_dot, roll_dot, yaw_dot = q, r, rate_p
        rates_dot = np.array([u[1] / p.Ix, u[2] / p.Iy, u[3] / p.Iz])
    else:
        omega = np.array([r, q, rate_p])  # Body (x, y, z) = (roll, pitch, yaw) axes.
        inertia = np.diag([p.Ix, p.Iy, p.Iz])
        torque = np.array([u[2], u[1], u[3]])
        omega_dot = np.linalg.solve(inertia, torque - np.cross(omega, inertia @ omega))
        roll_dot, pitch_dot, yaw_dot = np.linalg.solve(_euler_rate_matrix(pitch, roll), omega)
        rates_dot = omega_dot[[1, 0, 2]]  # Back to the (q, r, p) slots.
    return np.concatenate(
        [x[6:9], [pitch_dot, roll_dot, yaw_dot], acceleration, [thrust_rate, u[0]], rates_dot]
    )


def _random_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States with angles up to ±60° (pitch up to ±70°), rates and inputs up to ±2."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2.0, 2.0, size=(n, 14))
    x[:, 3] = rng.uniform(-1.2, 1.2, size=n)
    x[:, 4:6] = rng.uniform(-1.0, 1.0, size=(n, 2))
    x[:, 9] = rng.uniform(5.0, 15.0, size=n)
    u = rng.uniform(-2.0, 2.0, size=(n, 4))
    return x, u


def _derivatives(plant, x: np.ndarray, u: np.ndarray, params: QuadrotorParams | None = None):
    context = plant.CreateDefaultContext()
    if params is not None:
        plant.SetParams(context, params)
    context.SetContinuousState(x)
    plant.get_input_port().FixValue(context, u)
    return plant.EvalTimeDerivatives(context).CopyToVector()


@pytest.fixture(scope="module", params=ATTITUDE_MODELS)
def attitude(request) -> str:
    return request.param


# ------------------------------------------------------------------------------- structure


def test_ports_state_and_parameters(attitude):
    plant = QuadrotorPlant(attitude=attitude, params=NON_UNIT)
    assert plant.attitude == attitude
    assert (plant.num_input_ports(), plant.num_output_ports()) == (1, 1)
    assert plant.GetInputPort("u").size() == len(INPUT_NAMES) == 4
    assert plant.GetOutputPort("x").size() == len(STATE_NAMES) == 14
    assert not plant.HasDirectFeedthrough(0, 0)
    context = plant.CreateDefaultContext()
    assert context.num_continuous_states() == 14
    assert context.num_numeric_parameter_groups() == 1
    assert plant.GetParams(context) == NON_UNIT
    # The default state is hover at the origin for the constructor's parameters.
    expected = np.zeros(14)
    expected[9] = NON_UNIT.m * NON_UNIT.gravity
    np.testing.assert_array_equal(context.get_continuous_state_vector().CopyToVector(), expected)
    np.testing.assert_array_equal(plant.GetOutputPort("x").Eval(context), expected)


def test_unknown_attitude_model_is_rejected():
    with pytest.raises(ValueError, match="attitude must be one of"):
        QuadrotorPlant(attitude="quaternion")
    with pytest.raises(ValueError, match="QuadrotorParams"):
        QuadrotorPlant(params={"m": 1.0})


# --------------------------------------------------------------------- derivatives, float


@pytest.mark.parametrize("params", [QuadrotorParams(), NON_UNIT], ids=["unit", "non_unit"])
def test_derivatives_match_the_closed_form(attitude, params):
    plant = QuadrotorPlant(attitude=attitude, params=params)
    states, inputs = _random_states(8, seed=20240611)
    for x, u in zip(states, inputs, strict=True):
        np.testing.assert_allclose(
            _derivatives(plant, x, u), closed_form(x, u, params, attitude), rtol=1e-12, atol=1e-12
        )


def test_models_agree_at_zero_angles_with_equal_roll_and_pitch_inertias():
    params = QuadrotorParams(m=0.9, Ix=1.2, Iy=1.2, Iz=0.7)
    x, u = _random_states(1, seed=7)
    x[0, 3:6] = 0.0
    x[0, 11:14] = [0.0, 0.0, 0.4]  # Only a yaw rate: no gyroscopic coupling.
    paper, rigid = (
        _derivatives(QuadrotorPlant(attitude=name, params=params), x[0], u[0])
        for name in ATTITUDE_MODELS
    )
    np.testing.assert_allclose(paper, rigid, rtol=1e-14, atol=1e-14)


def test_parameters_in_the_context_change_the_derivatives(attitude):
    plant = QuadrotorPlant(attitude=attitude)
    x, u = _random_states(1, seed=11)
    nominal = NON_UNIT.scaled(0.6)
    context = plant.CreateDefaultContext()
    before = _derivatives(plant, x[0], u[0])
    plant.SetParams(context, nominal)
    assert plant.GetParams(context) == nominal
    after = _derivatives(plant, x[0], u[0], params=nominal)
    np.testing.assert_allclose(after, closed_form(x[0], u[0], nominal, attitude), rtol=1e-12)
    # Every acceleration row (translation and rotation) sees the mass or an inertia.
    changed = np.abs(after - before) > 1e-9
    np.testing.assert_array_equal(np.flatnonzero(changed), [6, 7, 8, 11, 12, 13])


# -------------------------------------------------------------------------- AutoDiffXd


def test_autodiff_derivatives_and_jacobians_match_float_and_finite_differences(attitude):
    plant = QuadrotorPlant(attitude=attitude, params=NON_UNIT)
    plant_ad = plant.ToAutoDiffXd()
    assert plant_ad.attitude == attitude
    states, inputs = _random_states(3, seed=5)
    for x, u in zip(states, inputs, strict=True):
        context = plant.CreateDefaultContext()
        context.SetContinuousState(x)
        plant.get_input_port().FixValue(context, u)
        context_ad = plant_ad.CreateDefaultContext()
        context_ad.SetTimeStateAndParametersFrom(context)
        # Seed the gradient with (x, u): columns 0-13 are d/dx, 14-17 are d/du.
        seeded = InitializeAutoDiff(np.concatenate([x, u]))[:, 0]
        context_ad.SetContinuousState(seeded[:14])
        plant_ad.get_input_port().FixValue(context_ad, seeded[14:])
        xdot_ad = plant_ad.EvalTimeDerivatives(context_ad).CopyToVector()
        assert isinstance(xdot_ad[0], AutoDiffXd)
        np.testing.assert_allclose(
            ExtractValue(xdot_ad)[:, 0], plant.EvalTimeDerivatives(context).CopyToVector()
        )
        jacobian = ExtractGradient(xdot_ad)
        h = 1e-6
        for k in range(18):
            step = np.zeros(18)
            step[k] = h
            plus = _derivatives(plant, x + step[:14], u + step[14:])
            minus = _derivatives(plant, x - step[:14], u - step[14:])
            np.testing.assert_allclose(
                jacobian[:, k], (plus - minus) / (2 * h), rtol=1e-6, atol=1e-7
            )


def test_input_jacobian_is_the_control_matrix_of_the_paper_model():
    plant_ad = QuadrotorPlant(params=NON_UNIT).ToAutoDiffXd()
    context = plant_ad.CreateDefaultContext()
    x, _ = _random_states(1, seed=3)
    context.SetContinuousState(np.array([AutoDiffXd(value) for value in x[0]]))  # Constant.
    plant_ad.get_input_port().FixValue(context, InitializeAutoDiff(np.zeros(4))[:, 0])
    g = ExtractGradient(plant_ad.EvalTimeDerivatives(context).CopyToVector())
    expected = np.zeros((14, 4))
    expected[10, 0] = 1.0
    expected[11, 1], expected[12, 2], expected[13, 3] = (
        1 / NON_UNIT.Ix,
        1 / NON_UNIT.Iy,
        1 / NON_UNIT.Iz,
    )
    np.testing.assert_allclose(g, expected, rtol=1e-15)


# ---------------------------------------------------------------------------- symbolic


def test_symbolic_derivatives_evaluate_to_the_float_ones(attitude):
    plant = QuadrotorPlant(attitude=attitude, params=NON_UNIT)
    plant_sym = plant.ToSymbolic()
    assert plant_sym.attitude == attitude
    context = plant_sym.CreateDefaultContext()
    x_sym, u_sym = MakeVectorVariable(14, "x"), MakeVectorVariable(4, "u")
    context.SetContinuousState(x_sym)
    plant_sym.get_input_port().FixValue(context, u_sym)
    xdot_sym = plant_sym.EvalTimeDerivatives(context).CopyToVector()
    # The position rates are the velocities, exactly.
    for i in range(3):
        assert xdot_sym[i].EqualTo(Expression(x_sym[6 + i]))
    states, inputs = _random_states(4, seed=13)
    for x, u in zip(states, inputs, strict=True):
        env = dict(zip(list(x_sym) + list(u_sym), np.concatenate([x, u]), strict=True))
        values = np.array([e.Evaluate(env) for e in xdot_sym])
        np.testing.assert_allclose(values, _derivatives(plant, x, u), rtol=1e-13, atol=1e-13)


def test_symbolic_parameters_can_be_variables():
    plant_sym = QuadrotorPlant().ToSymbolic()
    context = plant_sym.CreateDefaultContext()
    m = Variable("m")
    context.get_mutable_numeric_parameter(0).SetFromVector(np.array([m, 1.0, 1.0, 1.0, 9.81]))
    plant_sym.get_input_port().FixValue(context, np.zeros(4))
    zddot = plant_sym.EvalTimeDerivatives(context).CopyToVector()[8]
    assert m in zddot.GetVariables()
    with pytest.raises(RuntimeError):
        plant_sym.GetParams(context)  # A symbolic context must hold constants to read back.


# -------------------------------------------------------------------------- simulation


@pytest.mark.parametrize(
    "params", [QuadrotorParams(), NON_UNIT.scaled(0.6)], ids=["unit", "scaled"]
)
def test_hover_input_keeps_the_quadrotor_in_place(attitude, params):
    plant = QuadrotorPlant(attitude=attitude)
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    plant.SetParams(context, params)
    x0 = np.zeros(14)
    x0[:3], x0[5], x0[9] = [1.0, -2.0, 3.0], 0.7, params.m * params.gravity
    context.SetContinuousState(x0)
    plant.get_input_port().FixValue(context, np.zeros(4))
    simulator.AdvanceTo(1.0)
    np.testing.assert_allclose(context.get_continuous_state_vector().CopyToVector(), x0, atol=1e-9)


def test_constant_yaw_torque_spins_up_quadratically(attitude):
    plant = QuadrotorPlant(attitude=attitude, params=NON_UNIT)
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    plant.get_input_port().FixValue(context, [0.0, 0.0, 0.0, 0.3])
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    simulator.AdvanceTo(2.0)
    x = context.get_continuous_state_vector().CopyToVector()
    yaw_acceleration = 0.3 / NON_UNIT.Iz
    assert x[5] == pytest.approx(0.5 * yaw_acceleration * 2.0**2, rel=1e-8)
    assert x[13] == pytest.approx(yaw_acceleration * 2.0, rel=1e-10)
    np.testing.assert_allclose(x[:3], 0.0, atol=1e-9)  # Hover thrust, zero roll and pitch.


def test_rigid_body_conserves_rotational_energy_and_world_angular_momentum():
    plant = QuadrotorPlant(attitude="rigid-body", params=NON_UNIT)
    simulator = Simulator(plant)
    simulator.get_mutable_integrator().set_target_accuracy(1e-11)
    context = simulator.get_mutable_context()
    x0 = context.get_continuous_state_vector().CopyToVector()
    x0[3:6] = [0.2, -0.3, 0.5]
    x0[11:14] = [-0.2, 0.3, 0.5]  # (q, r, p) = (ω_y, ω_x, ω_z)
    context.SetContinuousState(x0)
    plant.get_input_port().FixValue(context, np.zeros(4))
    inertia = np.diag([NON_UNIT.Ix, NON_UNIT.Iy, NON_UNIT.Iz])

    def energy_and_momentum(x: np.ndarray) -> tuple[float, np.ndarray]:
        omega = x[[12, 11, 13]]
        momentum = _attitude_matrix(*x[3:6]) @ inertia @ omega
        return 0.5 * omega @ inertia @ omega, momentum

    energy0, momentum0 = energy_and_momentum(x0)
    for t in (0.5, 1.0, 1.5, 2.0):
        simulator.AdvanceTo(t)
        x = context.get_continuous_state_vector().CopyToVector()
        assert abs(x[3]) < 1.3  # Away from the pitch singularity.
        energy, momentum = energy_and_momentum(x)
        assert energy == pytest.approx(energy0, rel=1e-8)
        np.testing.assert_allclose(momentum, momentum0, rtol=1e-8, atol=1e-9)
    # The gyroscopic terms did act: the body rates moved.
    assert np.max(np.abs(x[11:14] - x0[11:14])) > 0.05


# ------------------------------------------------------------------------------ params


def test_params_scaled_scales_mass_and_inertias_and_keeps_gravity():
    scaled = NON_UNIT.scaled(0.33)
    assert (scaled.m, scaled.Ix, scaled.Iy, scaled.Iz) == pytest.approx(
        (1.3 * 0.33, 0.8 * 0.33, 1.1 * 0.33, 1.5 * 0.33)
    )
    assert scaled.gravity == NON_UNIT.gravity
    np.testing.assert_array_equal(QuadrotorParams().to_vector(), [1.0, 1.0, 1.0, 1.0, 9.81])


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("m", 0.0, "must be > 0"),
        ("m", -1.0, "must be > 0"),
        ("Ix", math.nan, "must be a finite number"),
        ("Iy", math.inf, "must be a finite number"),
        ("Iz", 0.0, "must be > 0"),
        ("gravity", -9.81, "must be >= 0"),
        ("gravity", "9.81", "must be a finite number"),
        ("m", True, "must be a finite number"),
    ],
)
def test_bad_params_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=rf"QuadrotorParams\.{field} {message}"):
        QuadrotorParams(**{field: value})


@pytest.mark.parametrize("scale", [0.0, -0.5, math.nan, math.inf, "0.6"])
def test_bad_scale_is_rejected(scale):
    with pytest.raises(ValueError, match="scale must be a finite number > 0"):
        QuadrotorParams().scaled(scale)


def test_set_params_rejects_what_is_not_params():
    plant = QuadrotorPlant()
    with pytest.raises(ValueError, match="QuadrotorParams"):
        plant.SetParams(plant.CreateDefaultContext(), [1.0, 1.0, 1.0, 1.0, 9.81])
