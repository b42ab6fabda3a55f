"""Drake's AcrobotPlant as a plant family, y = theta2: the state's order, the derived
gamma = 2 with A = (M^-1)_22 against Drake's own mass matrix, and a short least-squares
run whose tracking keeps the shoulder (the zero dynamics) within its bounds."""

import numpy as np
import pytest
from pydrake.examples import AcrobotPlant

from fbl_drake.experiments.config import SYSTEMS, load_config
from fbl_drake.experiments.evaluation import track_all
from fbl_drake.experiments.train_job import build_problem, make_learner
from fbl_drake.plant_interface import PlantStatePort, SetContextParameters
from fbl_drake.plants import PLANT_FACTORIES, AcrobotFactory
from fbl_drake.plants.acrobot import ACROBOT_PARAMETERS, ACROBOT_STATES


def test_the_state_is_theta1_theta2_and_their_rates_in_drakes_order():
    plant = AcrobotPlant()
    context = plant.CreateDefaultContext()
    context.SetContinuousState([1.0, 2.0, 3.0, 4.0])
    state = plant.get_state(context)  # AcrobotState's named accessors
    x = [state.theta1(), state.theta2(), state.theta1dot(), state.theta2dot()]
    assert x == [1.0, 2.0, 3.0, 4.0]
    assert PlantStatePort(plant).Eval(context).tolist() == x
    factory = AcrobotFactory()
    assert factory.state_names() == ACROBOT_STATES == ("theta1", "theta2", "theta1dot", "theta2dot")
    assert [factory.state_names()[i] for i in factory.internal_states] == ["theta1", "theta1dot"]
    assert PLANT_FACTORIES["acrobot"] is AcrobotFactory
    # AcrobotParams in its order: each named accessor reads the entry of its name (l2 has
    # no accessor in pydrake; it does not enter the dynamics).
    SetContextParameters(plant, context, np.arange(1.0, 12.0))
    params = plant.get_parameters(context)
    for index, name in enumerate(ACROBOT_PARAMETERS):
        if name != "l2":
            assert getattr(params, name)() == index + 1.0, name
    assert factory.true_params() == tuple(
        AcrobotPlant().CreateDefaultContext().get_numeric_parameter(0).CopyToVector()
    )


def test_gamma_is_two_and_a_is_the_inverse_mass_matrix_entry_of_the_elbow():
    factory = AcrobotFactory()
    nominal = factory.nominal_params(0.5)
    names = dict(zip(ACROBOT_PARAMETERS, nominal, strict=True))
    assert (names["m1"], names["m2"], names["l1"]) == (0.5, 0.5, 1.0)  # masses x 0.5
    states = factory.default_state_box().sample(np.random.default_rng(3), 20)
    plant = AcrobotPlant()
    context = plant.CreateDefaultContext()
    for params in (factory.true_params(), nominal):
        linearization = factory.linearization(params)
        assert linearization.relative_degree == (2,)
        SetContextParameters(plant, context, params)
        for x in states:
            context.SetContinuousState(x)
            M = plant.MassMatrix(context)
            _, A = linearization.drift_and_decoupling(x)
            assert A[0, 0] == pytest.approx(np.linalg.inv(M)[1, 1], rel=1e-10)
            assert A[0, 0] > 0  # M positive definite: never singular
            # b + A u is theta2's acceleration under Drake's own dynamics.
            plant.get_input_port().FixValue(context, [0.7])
            b, _ = linearization.drift_and_decoupling(x)
            qdd = plant.EvalTimeDerivatives(context).CopyToVector()[3]
            assert b[0] + 0.7 * A[0, 0] == pytest.approx(qdd, rel=1e-9, abs=1e-9)
    np.testing.assert_allclose(factory.xi_map().xi(states[0]), states[0][[1, 3]])


def test_a_short_least_squares_run_tracks_with_the_shoulder_bounded():
    config = load_config(overrides=["system=acrobot", "learner.rounds=1"])
    assert config.learner.rollouts_per_round == 300  # SYSTEMS["acrobot"]'s short budget
    problem = build_problem(config)
    learner = make_learner(config, problem)
    learner.learn()
    tracking = config.tracking.__class__(**{**vars(config.tracking), "duration": 6.0})
    results = track_all(problem, learner.theta, tracking)
    rms = {name: result.rms_error for name, result in results.items()}
    assert rms["learned"] <= 2 * rms["ideal"] < rms["nominal"]
    factory = problem.factory
    (q1_low, q1_high), (rate_low, rate_high) = factory.internal_bounds
    for name in ("ideal", "nominal", "learned"):
        x = results[name].x
        assert not results[name].diverged
        q1, q1dot = x[:, 0], x[:, 2]
        assert np.all((q1_low < q1) & (q1 < q1_high)), name
        assert np.all((rate_low < q1dot) & (q1dot < rate_high)), name
        assert np.ptp(q1) > 0.05, name  # the shoulder does move: it is not controlled
    assert SYSTEMS["acrobot"].defaults().system == "acrobot"
