"""A plant family of one Drake system and its Context parameters (ContextParameterFactory):
the values reach every diagram's contexts, the state port rule, bad input."""

import math

import numpy as np
import pytest
from pydrake.examples import AcrobotPlant, PendulumPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from fbl_drake.diagrams.linearizing_law import SetPlantParameters
from fbl_drake.diagrams.tracking_diagram import BuildTrackingDiagram
from fbl_drake.diagrams.training_diagram import BuildTrainingDiagram
from fbl_drake.experiments.config import PolynomialConfig, SinusoidConfig, TrackingConfig
from fbl_drake.experiments.evaluation import track
from fbl_drake.learning.problem import LinearizationProblem, make_correction
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plant_interface import (
    CheckContextParameters,
    ContextParameters,
    PlantStatePort,
    SetContextParameters,
)
from fbl_drake.plants import ContextParameterFactory, DoublePendulumFactory, StateBox

DRAKE_DEFAULTS = (1.0, 0.5, 0.1, 9.81)  # PendulumParams: mass, length, damping, gravity
BOX = StateBox(low=(-math.pi, -3.0), high=(math.pi, 3.0))


def pendulum_family(**options) -> ContextParameterFactory:
    options = {"relative_degree": (2,), "scaled": (0, 1), "angle_indices": (0,), **options}
    return ContextParameterFactory(PendulumPlant, (0,), BOX, **options)


def pendulum_problem(factory=None, nominal_scale=0.5) -> LinearizationProblem:
    factory = factory or pendulum_family()
    basis = PolynomialConfig(degree=2)
    return LinearizationProblem(factory, nominal_scale, 0.05, 3, parameterization=basis)


def plant_values(diagram_plant, root_context) -> np.ndarray:
    context = diagram_plant.GetMyContextFromRoot(root_context)
    return context.get_numeric_parameter(0).CopyToVector()


def test_the_family_holds_drakes_defaults_and_scales_the_named_parameters():
    factory = pendulum_family(parameter_names=("mass", "length", "damping", "gravity"))
    assert factory.true_params() == DRAKE_DEFAULTS
    assert factory.nominal_params(0.5) == (0.5, 0.25, 0.1, 9.81)
    by_name = pendulum_family(
        scaled=("mass",), parameter_names=("mass", "length", "damping", "gravity")
    )
    assert by_name.nominal_params(0.5) == (0.5, 0.5, 0.1, 9.81)
    # Values may be set by a function on a context, Drake's own way.
    heavy = pendulum_family(
        true_parameters=lambda plant, c: plant.get_mutable_parameters(c).set_mass(2.0)
    )
    assert heavy.true_params() == (2.0, 0.5, 0.1, 9.81)
    # The relative degree is derived when not declared.
    assert pendulum_family(relative_degree=None).relative_degree == (2,)


def test_the_derivation_binds_the_family_values_not_the_plants_defaults():
    factory = pendulum_family(true_parameters=(2.0, 0.8, 0.3, 9.81))
    x, u = np.array([0.4, -0.7]), 0.6
    for params in (factory.true_params(), factory.nominal_params(0.5)):
        b, A = factory.linearization(params).drift_and_decoupling(x)
        plant = PendulumPlant()
        context = plant.CreateDefaultContext()
        SetContextParameters(plant, context, params)
        context.SetContinuousState(x)
        plant.get_input_port().FixValue(context, [u])
        qdd = plant.EvalTimeDerivatives(context).CopyToVector()[1]
        assert b[0] + A[0, 0] * u == pytest.approx(qdd, rel=1e-12)


def test_the_true_values_reach_the_training_diagram_and_the_nominal_ones_the_controller():
    factory = pendulum_family(true_parameters=(2.0, 0.8, 0.3, 9.81))
    problem = pendulum_problem(factory)
    worker = problem.make_worker("learned")
    training = worker.training
    np.testing.assert_array_equal(training.plant_parameters, factory.true_params())
    # The plant's own default context keeps Drake's defaults; every rollout's does not.
    assert tuple(ContextParameters(training.plant)) == DRAKE_DEFAULTS
    requests = RolloutRequests(np.array([[0.3, 0.1]]), np.zeros((1, 3, 1)), np.zeros((1, 3, 1)))
    worker.collect(None, requests)
    np.testing.assert_array_equal(
        plant_values(training.plant, worker._simulator.get_context()), factory.true_params()
    )
    controller = training.law.controller
    nominal = factory.linearization(factory.nominal_params(0.5))
    np.testing.assert_array_equal(controller._linearization.parameters, (1.0, 0.4, 0.3, 9.81))
    assert controller._linearization.parameters.tolist() == nominal.parameters.tolist()
    # A rollout's first step is the plant's with the true values: compare a plant built
    # by hand, with the true values in its context, under the same input.
    v = np.full((1, 3, 1), 0.5)
    batch = worker.collect(None, RolloutRequests(requests.x0, v, np.zeros_like(v)))
    u0 = batch.u[0, 0]
    plant = PendulumPlant()
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    source = builder.AddSystem(ConstantVectorSource(u0))
    builder.Connect(source.get_output_port(), plant.get_input_port())
    diagram = builder.Build()
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    SetContextParameters(plant, context, factory.true_params())
    context.SetContinuousState(requests.x0[0])
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    simulator.AdvanceTo(0.05)
    np.testing.assert_allclose(
        batch.x[0, 1], context.get_continuous_state_vector().CopyToVector(), atol=1e-3
    )


def test_a_tracking_run_differs_when_the_true_parameters_change():
    config = TrackingConfig(reference=SinusoidConfig(amplitude=0.5), duration=2.0)
    # The same nominal model (the values given, at scale 1), two true plants.
    nominal = {"nominal_parameters": DRAKE_DEFAULTS}
    same = pendulum_problem(pendulum_family(**nominal), nominal_scale=1.0)
    heavy = pendulum_family(true_parameters=(3.0, 0.5, 0.1, 9.81), **nominal)
    other = pendulum_problem(heavy, nominal_scale=1.0)
    runs = {
        (name, c): track(problem, c, None, config)
        for name, problem in (("same", same), ("other", other))
        for c in ("nominal", "ideal")
    }
    # Where the nominal model is the true plant, nominal and ideal runs are one run.
    np.testing.assert_array_equal(runs["same", "nominal"].y, runs["same", "ideal"].y)
    # A three times heavier true plant: the nominal law falls short, the ideal one (of the
    # true values) tracks as well as on the default plant (the sampled-data floor).
    assert not np.allclose(runs["same", "nominal"].y, runs["other", "nominal"].y)
    assert runs["other", "nominal"].rms_error > 10 * runs["other", "ideal"].rms_error
    assert runs["other", "ideal"].rms_error < 1.2 * runs["same", "ideal"].rms_error


def test_the_tracking_diagram_and_the_gym_adapter_set_the_values():
    pytest.importorskip("gymnasium")
    from fbl_drake.envs import LinearizationEnv

    factory = pendulum_family(true_parameters=(2.0, 0.8, 0.3, 9.81))
    problem = pendulum_problem(factory)
    env = LinearizationEnv(problem)
    env.reset(seed=0)
    training = env._training
    np.testing.assert_array_equal(
        plant_values(training.plant, env._simulator.get_context()), factory.true_params()
    )
    args = problem.loop_arguments("ideal")
    np.testing.assert_array_equal(args["plant_parameters"], factory.true_params())


def test_the_state_port_rule():
    pendulum, acrobot = PendulumPlant(), AcrobotPlant()
    assert PlantStatePort(pendulum).get_name() == "state"  # get_state_output_port()
    assert PlantStatePort(acrobot).get_name() == "acrobot_state"  # its only output
    plant = DoublePendulumFactory().make_plant(DoublePendulumFactory().true_params())
    assert PlantStatePort(plant).get_index() == plant.get_state_output_port().get_index()
    builder = DiagramBuilder()
    builder.AddSystem(ConstantVectorSource([1.0]))
    builder.AddSystem(ConstantVectorSource([2.0]))
    two = builder.AddSystem(PendulumPlant())
    builder.ExportOutput(two.get_state_output_port(), "a")
    builder.ExportOutput(two.get_state_output_port(), "b")
    diagram = builder.Build()
    with pytest.raises(ValueError, match="needs an output port named 'x'"):
        PlantStatePort(diagram)


def test_bad_parameter_values_are_named():
    plant = PendulumPlant()
    with pytest.raises(ValueError, match="has 4 numeric parameters.*got 3 values"):
        CheckContextParameters(plant, [1.0, 0.5, 0.1])
    with pytest.raises(ValueError, match=r"PendulumPlant's parameters must be finite; p0\[1\] not"):
        CheckContextParameters(plant, [1.0, math.nan, 0.1, 9.81])
    with pytest.raises(ValueError, match="true_parameters: .*got 2 values"):
        pendulum_family(true_parameters=(1.0, 2.0))
    with pytest.raises(ValueError, match="nominal_parameters: .*finite; mass not"):
        pendulum_family(
            nominal_parameters=(math.inf, 0.5, 0.1, 9.81),
            parameter_names=("mass", "length", "damping", "gravity"),
        )
    with pytest.raises(ValueError, match="scaled names 'mas'"):
        pendulum_family(scaled=("mas",), parameter_names=("mass", "length", "damping", "g"))
    with pytest.raises(ValueError, match=r"scaled entry 4 must be .* in \[0, 4\)"):
        pendulum_family(scaled=(4,))
    with pytest.raises(ValueError, match="parameter_names has 2 names"):
        pendulum_family(parameter_names=("a", "b"))
    with pytest.raises(ValueError, match="'angles' is not a PlantFactory attribute"):
        pendulum_family(angles=(0,))
    with pytest.raises(ValueError, match="derived relative degree"):
        pendulum_family(relative_degree=(1,)).xi_map()
    problem = pendulum_problem()
    args = problem.loop_arguments("nominal")
    for build in (BuildTrainingDiagram, BuildTrackingDiagram):
        extra = {"num_steps": 3} if build is BuildTrainingDiagram else {}
        if build is BuildTrackingDiagram:
            extra = {"reference_source": SinusoidConfig().make_source((2,), np.zeros(1))}
        with pytest.raises(ValueError, match="got 5 values"):
            build(**{**args, "plant_parameters": np.ones(5)}, **extra)
    training = problem.build_training_diagram("nominal")
    context = training.diagram.CreateDefaultContext()
    with pytest.raises(ValueError, match="must be finite"):
        SetPlantParameters(
            training.plant,
            training.plant.GetMyMutableContextFromRoot(context),
            [1, 1, 1, -math.inf],
        )


def test_a_family_of_a_system_instance_explains_why_it_does_not_pickle():
    import pickle

    factory = ContextParameterFactory(PendulumPlant(), lambda x: x[:1], BOX, (2,))
    assert factory.make_plant(factory.true_params()) is not factory.make_plant(
        factory.true_params()
    )  # a fresh clone for each diagram
    with pytest.raises(TypeError, match="give ContextParameterFactory a function"):
        pickle.dumps(factory)
    copy = pickle.loads(pickle.dumps(pendulum_family(true_parameters=(2.0, 0.8, 0.3, 9.81))))
    assert copy.true_params() == (2.0, 0.8, 0.3, 9.81)
    assert copy.xi_map().relative_degree == (2,)


def test_make_correction_is_the_experiments_basis():
    factory = pendulum_family()
    a = make_correction(factory, PolynomialConfig(degree=2), seed=3)
    b = make_correction(factory, "polynomial", seed=3)
    x = np.array([[0.1, 0.2], [-1.0, 2.0]])
    assert a.num_parameters < b.num_parameters  # degree 2 against the default 4
    c = make_correction(factory, PolynomialConfig(degree=2), seed=3)
    theta = np.arange(a.num_parameters, dtype=float)
    np.testing.assert_array_equal(
        a.correction(theta, x, np.ones((2, 1))), c.correction(theta, x, np.ones((2, 1)))
    )


def test_process_workers_rebuild_the_family_and_give_the_serial_batch():
    from fbl_drake.learning.process_worker import ProcessRolloutWorker

    problem = pendulum_problem(pendulum_family(true_parameters=(2.0, 0.8, 0.3, 9.81)))
    rng = np.random.default_rng(0)
    x0 = problem.state_box.sample(rng, 4)
    v = rng.uniform(-1, 1, (4, 3, 1))
    requests = RolloutRequests(x0, v, np.zeros_like(v))
    serial = problem.make_worker().collect(None, requests)
    with ProcessRolloutWorker(problem, 2) as worker:
        parallel = worker.collect(None, requests)
    np.testing.assert_array_equal(parallel.x, serial.x)
    default = pendulum_problem().make_worker().collect(None, requests)
    assert not np.allclose(default.x[:, 1:], serial.x[:, 1:])  # the values made a difference


def test_an_output_map_of_state_indices_is_checked():
    assert pendulum_family().output_map(np.array([3.0, 4.0])).tolist() == [3.0]
    for bad in ((), (2,), (0.5,)):
        with pytest.raises(ValueError, match=r"output_map must be .* in \[0, 2\)"):
            ContextParameterFactory(PendulumPlant, bad, BOX)
