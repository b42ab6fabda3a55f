"""Tracking: the LQR law, the references, and the tracking diagram on the double pendulum."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.primitives import ConstantVectorSource
from scipy.linalg import solve_discrete_are

from fbl_drake.diagrams.tracking_diagram import (
    BuildTrackingDiagram,
    SimulateTracking,
    TrackingDiagram,
)
from fbl_drake.linearization import ReferenceModel
from fbl_drake.systems.lqr_tracking_law import LqrTrackingLaw
from fbl_drake.systems.sinusoid_reference import SinusoidReference
from fbl_drake.systems.square_wave_reference import SquareWaveReference

DT = 0.05


def _outputs(system, time: float = 0.0, inputs: dict[str, np.ndarray] | None = None):
    context = system.CreateDefaultContext()
    context.SetTime(time)
    for name, value in (inputs or {}).items():
        system.GetInputPort(name).FixValue(context, value)
    return {
        system.get_output_port(i).get_name(): system.get_output_port(i).Eval(context)
        for i in range(system.num_output_ports())
    }


# ---------------------------------------------------------------------------- LqrTrackingLaw


def test_lqr_gain_is_the_discrete_riccati_gain_of_the_double_integrator():
    reference = ReferenceModel((2, 2), DT)
    law = LqrTrackingLaw(reference)
    A, B = np.asarray(reference.Abar), np.asarray(reference.Bbar)
    Q, R = 10.0 * np.eye(4), np.eye(2)
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(law.K, K, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(law.GetK(law.CreateDefaultContext()), K, rtol=1e-8, atol=1e-10)
    # Decoupled chains give a block-diagonal gain with identical blocks.
    np.testing.assert_allclose(law.K[0, 2:], 0.0, atol=1e-10)
    np.testing.assert_allclose(law.K[0, :2], law.K[1, 2:], rtol=1e-10)
    assert max(abs(np.linalg.eigvals(A - B @ law.K))) < 1.0


def test_lqr_costs_change_the_gain():
    reference = ReferenceModel((2, 2), DT)
    default = LqrTrackingLaw(reference).K
    aggressive = LqrTrackingLaw(reference, state_cost=100.0, input_cost=1.0).K
    assert np.all(np.abs(aggressive[0, :2]) > np.abs(default[0, :2]))


def test_lqr_output_at_fixed_inputs():
    reference = ReferenceModel((3, 1), DT)
    law = LqrTrackingLaw(reference, state_cost=2.0, input_cost=0.5)
    xi = np.array([0.3, -0.2, 0.1, 0.7])
    xi_d = np.array([-0.1, 0.4, 0.0, 0.2])
    feedforward = np.array([1.5, -0.5])
    inputs = {"xi": xi, "xi_d": xi_d, "feedforward": feedforward}
    v = _outputs(law, inputs=inputs)["v"]
    np.testing.assert_allclose(v, feedforward - law.K @ (xi - xi_d), rtol=1e-12)
    assert max(abs(np.linalg.eigvals(reference.Abar - reference.Bbar @ law.K))) < 1.0


def test_lqr_gain_lives_in_the_context():
    law = LqrTrackingLaw(ReferenceModel((2, 2), DT))
    context = law.CreateDefaultContext()
    K = np.arange(8.0).reshape(2, 4)
    law.SetK(context, K)
    np.testing.assert_array_equal(law.GetK(context), K)
    xi = np.array([1.0, 0.0, 0.0, 1.0])
    law.GetInputPort("xi").FixValue(context, xi)
    law.GetInputPort("xi_d").FixValue(context, np.zeros(4))
    law.GetInputPort("feedforward").FixValue(context, np.zeros(2))
    np.testing.assert_allclose(law.GetOutputPort("v").Eval(context), -K @ xi)
    with pytest.raises(ValueError, match=r"K must have shape \(2, 4\)"):
        law.SetK(context, np.zeros((4, 2)))


def test_lqr_ports():
    law = LqrTrackingLaw(ReferenceModel((3, 1), DT))
    sizes = {law.get_input_port(i).get_name(): law.get_input_port(i).size() for i in range(3)}
    assert sizes == {"xi": 4, "xi_d": 4, "feedforward": 2}
    assert law.num_output_ports() == 1 and law.GetOutputPort("v").size() == 2
    assert law.HasDirectFeedthrough(0, 0)


@pytest.mark.parametrize("name", ["state_cost", "input_cost"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan, "10", True])
def test_lqr_rejects_bad_costs(name, value):
    with pytest.raises(ValueError, match=name):
        LqrTrackingLaw(ReferenceModel((2, 2), DT), **{name: value})


# ------------------------------------------------------------------------- SinusoidReference

# d^k/dt^k sin(s) for k mod 4.
_SIN_DERIVATIVES = (math.sin, math.cos, lambda s: -math.sin(s), lambda s: -math.cos(s))


def _closed_form(k: int, t: float, amplitude, frequency, phase, offset) -> float:
    value = amplitude * frequency**k * _SIN_DERIVATIVES[k % 4](frequency * t + phase)
    return value + (offset if k == 0 else 0.0)


@pytest.mark.parametrize("gamma", [(2, 2), (3, 1), (4, 4, 4, 2)])
@pytest.mark.parametrize("t", [0.0, 0.37, 2.9])
def test_sinusoid_outputs_and_derivatives(gamma, t):
    q = len(gamma)
    amplitude = np.linspace(0.5, 1.5, q)
    frequency = np.linspace(1.0, 3.0, q)
    phase = np.linspace(-0.4, 0.8, q)
    offset = np.linspace(0.1, -0.2, q)
    source = SinusoidReference(gamma, amplitude, frequency, phase, offset)
    out = _outputs(source, t)
    expected_xi_d = [
        _closed_form(k, t, amplitude[j], frequency[j], phase[j], offset[j])
        for j, g in enumerate(gamma)
        for k in range(g)
    ]
    expected_ff = [
        _closed_form(g, t, amplitude[j], frequency[j], phase[j], offset[j])
        for j, g in enumerate(gamma)
    ]
    np.testing.assert_allclose(out["xi_d"], expected_xi_d, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out["feedforward"], expected_ff, rtol=1e-12, atol=1e-12)


def test_sinusoid_scalar_arguments_broadcast_and_zero_frequency_is_constant():
    source = SinusoidReference((3, 1), amplitude=0.5, frequency=0.0, phase=math.pi / 2, offset=1.0)
    out = _outputs(source, 1.7)
    np.testing.assert_allclose(out["xi_d"], [1.5, 0.0, 0.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(out["feedforward"], [0.0, 0.0], atol=1e-12)


def test_sinusoid_ports_and_parameters_in_the_context():
    source = SinusoidReference((3, 1), amplitude=[1.0, 2.0], frequency=1.0)
    assert source.num_input_ports() == 0
    assert source.GetOutputPort("xi_d").size() == 4
    assert source.GetOutputPort("feedforward").size() == 2
    context = source.CreateDefaultContext()
    assert context.num_numeric_parameter_groups() == 4
    np.testing.assert_array_equal(source.GetSinusoid(context)["amplitude"], [1.0, 2.0])
    source.SetSinusoid(context, offset=[0.25, -0.5], frequency=2.0)
    fields = source.GetSinusoid(context)
    np.testing.assert_array_equal(fields["offset"], [0.25, -0.5])
    np.testing.assert_array_equal(fields["frequency"], [2.0, 2.0])
    np.testing.assert_array_equal(fields["amplitude"], [1.0, 2.0])
    context.SetTime(0.3)
    xi_d = source.GetOutputPort("xi_d").Eval(context)
    assert xi_d[0] == pytest.approx(0.25 + math.sin(0.6))
    assert xi_d[3] == pytest.approx(-0.5 + 2.0 * math.sin(0.6))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"amplitude": [1.0, 2.0, 3.0]}, "amplitude"),
        ({"amplitude": math.nan}, "amplitude"),
        ({"frequency": -1.0}, "frequency"),
        ({"frequency": [1.0, math.inf]}, "frequency"),
        ({"phase": "zero"}, "phase"),
        ({"offset": [[0.0, 0.0]]}, "offset"),
        ({"relative_degree": (2, 0)}, "relative degree"),
        ({"relative_degree": ()}, "relative degree"),
        ({"relative_degree": (2.5, 1)}, "relative degree"),
    ],
)
def test_sinusoid_rejects_bad_arguments(kwargs, name):
    arguments = {"relative_degree": (2, 2), "amplitude": 1.0, "frequency": 1.0, **kwargs}
    with pytest.raises(ValueError, match=name):
        SinusoidReference(**arguments)


def test_sinusoid_setter_validates():
    source = SinusoidReference((2, 2), 1.0, 1.0)
    with pytest.raises(ValueError, match="frequency"):
        source.SetSinusoid(source.CreateDefaultContext(), frequency=-2.0)


# ----------------------------------------------------------------------- SquareWaveReference


@pytest.mark.parametrize(
    "t, level",
    [(0.0, "high"), (0.9, "high"), (1.0, "low"), (1.99, "low"), (2.0, "high"), (5.3, "low")],
)
def test_square_wave_levels(t, level):
    low, high = np.array([-0.3, 0.1]), np.array([0.4, 0.8])
    source = SquareWaveReference((3, 1), low=low, high=high, period=2.0)
    out = _outputs(source, t)
    y = high if level == "high" else low
    np.testing.assert_array_equal(out["xi_d"], [y[0], 0.0, 0.0, y[1]])
    np.testing.assert_array_equal(out["feedforward"], [0.0, 0.0])


def test_square_wave_switches_at_sample_times_despite_rounding():
    source = SquareWaveReference((2,), low=0.0, high=1.0, period=0.1)
    # 2 * (43 * 0.05) / 0.1 = 42.99999999999999: t = 2.15 still starts the 44th half-period.
    assert 2 * (43 * DT) / 0.1 < 43
    assert _outputs(source, 43 * DT)["xi_d"][0] == 0.0
    assert _outputs(source, 44 * DT)["xi_d"][0] == 1.0


def test_square_wave_parameters_in_the_context():
    source = SquareWaveReference((2, 2), low=0.0, high=1.0, period=4.0)
    context = source.CreateDefaultContext()
    assert context.num_numeric_parameter_groups() == 3
    source.SetSquareWave(context, high=[2.0, 3.0], period=1.0)
    fields = source.GetSquareWave(context)
    assert fields["period"] == 1.0
    np.testing.assert_array_equal(fields["high"], [2.0, 3.0])
    context.SetTime(0.75)  # second half of the new period
    np.testing.assert_array_equal(source.GetOutputPort("xi_d").Eval(context), np.zeros(4))
    context.SetTime(0.25)
    np.testing.assert_array_equal(source.GetOutputPort("xi_d").Eval(context), [2.0, 0, 3.0, 0])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"period": 0.0}, "period"),
        ({"period": -1.0}, "period"),
        ({"period": math.inf}, "period"),
        ({"period": "1"}, "period"),
        ({"low": [0.0, 0.0, 0.0]}, "low"),
        ({"high": math.nan}, "high"),
        ({"relative_degree": (0,)}, "relative degree"),
    ],
)
def test_square_wave_rejects_bad_arguments(kwargs, name):
    arguments = {"relative_degree": (2, 2), "low": 0.0, "high": 1.0, "period": 2.0, **kwargs}
    with pytest.raises(ValueError, match=name):
        SquareWaveReference(**arguments)


# ------------------------------------------------------------------------ tracking diagram


def _tracking(factory, reference, scale: float = 1.0, source=None, **kwargs) -> TrackingDiagram:
    model_params = factory.true_params() if scale == 1.0 else factory.nominal_params(scale)
    return BuildTrackingDiagram(
        factory.make_plant(factory.true_params()),
        factory.make_plant(model_params),
        factory.xi_selector(),
        reference,
        source if source is not None else SinusoidReference((2, 2), 0.5, 1.0),
        **kwargs,
    )


@pytest.fixture(scope="module")
def ideal_run(factory, reference):
    return SimulateTracking(_tracking(factory, reference), np.zeros(4), 5.0)


def test_tracking_diagram_ports(factory, reference):
    tracking = _tracking(factory, reference)
    diagram = tracking.diagram
    sizes = {
        diagram.get_output_port(i).get_name(): diagram.get_output_port(i).size()
        for i in range(diagram.num_output_ports())
    }
    assert sizes == {"x": 4, "xi": 4, "xi_d": 4, "v": 2, "u": 2}
    assert diagram.num_input_ports() == 0
    assert set(tracking.loggers) == {"x", "xi_d", "u"}
    names = {system.get_name() for system in diagram.GetSystems()}
    assert {"plant", "xi", "reference", "tracking_law", "zoh"} <= names


def test_tracking_diagram_signals_at_time_zero(factory, reference):
    tracking = _tracking(factory, reference)
    diagram, plant = tracking.diagram, tracking.plant
    context = diagram.CreateDefaultContext()
    x0 = np.array([0.1, -0.2, 0.3, 0.05])
    plant.SetPositionsAndVelocities(plant.GetMyContextFromRoot(context), x0)
    xi = diagram.GetOutputPort("xi").Eval(context)
    xi_d = diagram.GetOutputPort("xi_d").Eval(context)
    v = diagram.GetOutputPort("v").Eval(context)
    np.testing.assert_allclose(xi, factory.xi_selector() @ x0)
    np.testing.assert_allclose(xi_d, [0.0, 0.5, 0.0, 0.5], atol=1e-15)
    np.testing.assert_allclose(v, -tracking.tracking_law.K @ (xi - xi_d), atol=1e-12)
    u_hat = tracking.law.controller.CalcControl(x0, v)
    zoh = diagram.GetSubsystemByName("zoh")
    zoh_input = zoh.get_input_port().Eval(zoh.GetMyContextFromRoot(context))
    np.testing.assert_allclose(zoh_input, u_hat, rtol=1e-10)


def test_ideal_controller_tracks_the_sinusoid(ideal_run):
    # Measured: RMS 0.0508 over 5 s, most of it the transient from x0 = 0 (the reference
    # starts at rate 0.5 rad/s); 0.021 from t = 2 s on, the held-input error of dt = 0.05.
    assert not ideal_run.diverged
    assert ideal_run.times.shape == (101,)
    assert ideal_run.y.shape == ideal_run.y_desired.shape == (101, 2)
    np.testing.assert_allclose(ideal_run.y_desired[:, 0], 0.5 * np.sin(ideal_run.times))
    assert ideal_run.rms_error < 0.065
    late = ideal_run.times >= 2.0
    error = ideal_run.y[late] - ideal_run.y_desired[late]
    assert np.sqrt(np.mean(error**2)) < 0.03


def test_wrong_nominal_model_tracks_worse(factory, reference, ideal_run):
    # Measured: RMS 0.332 with the half-scale model, 6.5x the ideal controller's.
    result = SimulateTracking(_tracking(factory, reference, 0.5), np.zeros(4), 5.0)
    assert result.diverged or result.rms_error > 3.0 * ideal_run.rms_error


def test_badly_wrong_model_is_reported_as_diverged(factory, reference):
    # A 3x model spins the pendulum up within 0.2 s; the run stops instead of crawling.
    result = SimulateTracking(_tracking(factory, reference, 3.0), np.zeros(4), 5.0)
    assert result.diverged
    assert result.rms_error == math.inf
    assert result.times[-1] < 5.0


def test_ideal_controller_approaches_square_wave_set_point(factory, reference):
    source = SquareWaveReference((2, 2), low=-0.3, high=0.3, period=8.0)
    result = SimulateTracking(_tracking(factory, reference, source=source), np.zeros(4), 6.0)
    assert not result.diverged
    at = {t: int(round(t / DT)) for t in (1.0, 3.95, 6.0)}
    y1 = result.y[:, 0]
    assert 0.0 < y1[at[1.0]] < y1[at[3.95]] <= 0.31
    assert abs(y1[at[3.95]] - 0.3) < 0.03
    assert y1[at[6.0]] < y1[at[3.95]] - 0.2  # heading for the low level after t = 4
    np.testing.assert_array_equal(result.y_desired[at[6.0]], [-0.3, -0.3])


def test_tracking_with_learned_correction_at_zero_is_the_nominal_law(factory, reference):
    from fbl_drake.bases import AngleFeatures, GaussianRbfBasis, LinearCorrection

    rng = np.random.default_rng(0)
    samples = factory.default_state_box().sample(rng, 64)
    features = AngleFeatures(4, (0, 1), samples)
    basis = GaussianRbfBasis.from_samples(features(samples), 8, 1.0, rng)
    parameterization = LinearCorrection(features, basis, 2)
    corrected = _tracking(factory, reference, 0.5, parameterization=parameterization)
    assert corrected.law.correction is not None
    result = SimulateTracking(corrected, np.zeros(4), 1.0)
    nominal = SimulateTracking(_tracking(factory, reference, 0.5), np.zeros(4), 1.0)
    np.testing.assert_allclose(result.y, nominal.y, atol=1e-12)


@pytest.mark.parametrize("x0", [np.zeros(3), [0.0, 0.0, math.nan, 0.0], np.zeros((2, 2))])
def test_simulate_rejects_bad_initial_state(factory, reference, x0):
    with pytest.raises(ValueError, match="x0"):
        SimulateTracking(_tracking(factory, reference), x0, 1.0)


@pytest.mark.parametrize("duration", [0.0, -1.0, math.inf])
def test_simulate_rejects_bad_duration(factory, reference, duration):
    with pytest.raises(ValueError, match="duration"):
        SimulateTracking(_tracking(factory, reference), np.zeros(4), duration)


def test_build_rejects_bad_sizes(factory, reference):
    with pytest.raises(ValueError, match="xi map must be of shape"):
        BuildTrackingDiagram(
            factory.make_plant(factory.true_params()),
            factory.make_plant(factory.true_params()),
            np.eye(4)[:3],
            reference,
            SinusoidReference((2, 2), 0.5, 1.0),
        )
    with pytest.raises(ValueError, match="reference model has 3 inputs"):
        _tracking(factory, ReferenceModel((2, 1, 1), DT))
    with pytest.raises(ValueError, match="'xi_d' has size 3"):
        _tracking(factory, reference, source=SinusoidReference((2, 1), 0.5, 1.0))
    with pytest.raises(ValueError, match="needs an output port 'xi_d'"):
        _tracking(factory, reference, source=ConstantVectorSource(np.zeros(4)))
    with pytest.raises(ValueError, match="state_cost"):
        _tracking(factory, reference, state_cost=0.0)


# ------------------------------------------------------------- the desired linear system


@pytest.fixture(scope="module")
def dp_problem():
    from fbl_drake.experiments.config import load_config
    from fbl_drake.experiments.train_job import build_problem

    config = load_config(overrides=["tracking.duration=4"])
    return build_problem(config), config.tracking


def test_the_linear_reference_run_is_the_lqr_closed_loop_of_the_chain(dp_problem):
    """A constant set point and an initial error: y_k is the y slots of
    (Abar - Bbar K)^k xi_0 plus the set point, computed here by matrix powers."""
    import dataclasses

    from fbl_drake.experiments.config import SquareWaveConfig
    from fbl_drake.experiments.evaluation import track_linear_reference

    problem, tracking = dp_problem
    config = dataclasses.replace(
        tracking, reference=SquareWaveConfig(amplitude=0.0, offset=0.3), initial_error=0.2
    )
    result = track_linear_reference(problem, config)
    reference = problem.reference
    K = LqrTrackingLaw(reference, config.state_cost, config.input_cost).K
    closed = reference.Abar - reference.Bbar @ K
    error = np.zeros(reference.num_xi)
    error[[0, 2]] = 0.2
    expected = np.array(
        [(np.linalg.matrix_power(closed, k) @ error)[[0, 2]] for k in range(len(result.times))]
    )
    np.testing.assert_allclose(result.y - result.y_desired, expected, atol=1e-12)
    np.testing.assert_allclose(result.y_desired, 0.3 + np.zeros_like(result.y_desired))
    assert result.times[-1] == pytest.approx(config.duration)
    assert result.u is None and not result.diverged


def test_the_linear_reference_is_the_floor_under_the_ideal_controller(dp_problem):
    from fbl_drake.experiments.evaluation import track_all, tracking_figures

    problem, tracking = dp_problem
    results = track_all(problem, None, tracking, ("ideal", "linear"))
    linear, ideal = results["linear"], results["ideal"]
    np.testing.assert_array_equal(linear.times, ideal.times)
    np.testing.assert_allclose(linear.y_desired, ideal.y_desired, atol=1e-12)
    # The ideal law linearizes up to the hold's residual: close to, and above, the floor.
    assert linear.total_l2_error() < ideal.total_l2_error() < 20 * linear.total_l2_error()
    figures = tracking_figures(results, effort_limits=np.ones(2))
    assert "tracking_l2_linear" in figures and "effort_limit_share_linear" not in figures
