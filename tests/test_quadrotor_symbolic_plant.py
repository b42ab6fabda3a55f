"""The quadrotor as a SymbolicVectorSystem diagram against the Python LeafSystem form: the
same derivatives, conversions, parameters, trajectories and derived linearization."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from fbl_drake.plant_interface import ContextParameters, PlantInputPort, PlantStatePort
from fbl_drake.plants.quadrotor import QuadrotorFactory
from fbl_drake.plants.quadrotor_plant import (
    ATTITUDE_MODELS,
    QuadrotorParams,
    QuadrotorPlant,
    _time_derivatives,
)
from fbl_drake.plants.quadrotor_symbolic_plant import QuadrotorSymbolicPlant

NON_UNIT = QuadrotorParams(m=1.3, Ix=0.8, Iy=1.1, Iz=1.5, gravity=9.81)


def derivatives(system, x, u, context=None):
    context = context or system.CreateDefaultContext()
    context.SetContinuousState(x)
    PlantInputPort(system).FixValue(context, u)
    return system.EvalTimeDerivatives(context).CopyToVector()


def random_points(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (count, 14))
    x[:, 9] += 10.0  # thrust near hover
    return x, rng.uniform(-2.0, 2.0, (count, 4))


@pytest.mark.parametrize("attitude", ATTITUDE_MODELS)
def test_derivatives_equal_the_equations_and_the_leaf_system_at_random_states(attitude):
    plant = QuadrotorSymbolicPlant(attitude, NON_UNIT)
    leaf = QuadrotorPlant(attitude=attitude, params=NON_UNIT)
    for x, u in zip(*random_points(20), strict=True):
        expected = np.array(
            _time_derivatives(list(x), list(u), list(NON_UNIT.to_vector()), attitude)
        )
        got = derivatives(plant, x, u)
        np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(got, derivatives(leaf, x, u), rtol=1e-14, atol=1e-14)


def test_ports_parameters_and_names():
    plant = QuadrotorSymbolicPlant(params=NON_UNIT)
    assert plant.attitude == "paper"
    assert PlantInputPort(plant).get_name() == "u" and PlantInputPort(plant).size() == 4
    assert PlantStatePort(plant).get_name() == "x" and PlantStatePort(plant).size() == 14
    assert not plant.HasAnyDirectFeedthrough()
    np.testing.assert_array_equal(ContextParameters(plant), NON_UNIT.to_vector())
    context = plant.CreateDefaultContext()
    assert context.num_continuous_states() == 14
    assert plant.GetParams(context) == NON_UNIT
    scaled = NON_UNIT.scaled(0.6)
    plant.SetParams(context, scaled)
    assert plant.GetParams(context) == scaled
    x, u = random_points(1)
    leaf = QuadrotorPlant(params=scaled)
    np.testing.assert_allclose(
        derivatives(plant, x[0], u[0], context), derivatives(leaf, x[0], u[0]), rtol=1e-14
    )


def test_bad_attitude_and_params_are_rejected():
    with pytest.raises(ValueError, match="attitude must be one of"):
        QuadrotorSymbolicPlant("quaternion")
    with pytest.raises(ValueError, match="params must be a QuadrotorParams"):
        QuadrotorSymbolicPlant(params=[1.0, 1.0, 1.0, 1.0, 9.81])
    plant = QuadrotorSymbolicPlant()
    with pytest.raises(ValueError, match="params must be a QuadrotorParams"):
        plant.SetParams(plant.CreateDefaultContext(), [1.0, 1.0, 1.0, 1.0, 9.81])


@pytest.mark.parametrize("attitude", ATTITUDE_MODELS)
def test_autodiff_conversion_gives_the_leaf_systems_values_and_jacobians(attitude):
    plants = [
        system.ToAutoDiffXd()
        for system in (
            QuadrotorSymbolicPlant(attitude, NON_UNIT),
            QuadrotorPlant(attitude=attitude, params=NON_UNIT),
        )
    ]
    x, u = random_points(3, seed=1)
    for xi, ui in zip(x, u, strict=True):
        xu = InitializeAutoDiff(np.concatenate([xi, ui]))
        results = []
        for plant in plants:
            context = plant.CreateDefaultContext()
            context.SetContinuousState(xu[:14, 0])
            PlantInputPort(plant).FixValue(context, xu[14:, 0])
            results.append(plant.EvalTimeDerivatives(context).CopyToVector())
        for extract in (ExtractValue, ExtractGradient):
            np.testing.assert_allclose(
                extract(results[0]), extract(results[1]), rtol=1e-14, atol=1e-14
            )


def test_symbolic_conversion_with_symbolic_parameters_evaluates_to_the_float_derivatives():
    plant = QuadrotorSymbolicPlant("rigid-body", NON_UNIT).ToSymbolic()
    x, u, p = MakeVectorVariable(14, "x"), MakeVectorVariable(4, "u"), MakeVectorVariable(5, "p")
    context = plant.CreateDefaultContext()
    context.SetContinuousState(x)
    PlantInputPort(plant).FixValue(context, u)
    context.get_mutable_numeric_parameter(0).SetFromVector(p)
    xdot = plant.EvalTimeDerivatives(context).CopyToVector()
    assert all(isinstance(e, Expression) for e in xdot)
    xs, us = random_points(1, seed=2)
    env = dict(
        zip(list(x) + list(u) + list(p), [*xs[0], *us[0], *NON_UNIT.to_vector()], strict=True)
    )
    values = np.array([e.Evaluate(env) for e in xdot])
    expected = derivatives(QuadrotorPlant(attitude="rigid-body", params=NON_UNIT), xs[0], us[0])
    np.testing.assert_allclose(values, expected, rtol=1e-13, atol=1e-13)


def simulate(plant, x0, u, duration=0.25):
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), PlantInputPort(plant))
    logger = LogVectorOutput(PlantStatePort(plant), builder, 0.01)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
    simulator.get_mutable_integrator().set_target_accuracy(1e-4)
    simulator.AdvanceTo(duration)
    return logger.FindLog(context).data()


@pytest.mark.parametrize("attitude", ATTITUDE_MODELS)
def test_a_simulated_trajectory_repeats_the_leaf_systems_to_round_off(attitude):
    x, u = random_points(2, seed=3)
    for x0, u0 in zip(x, u, strict=True):
        a = simulate(QuadrotorSymbolicPlant(attitude, NON_UNIT), x0, u0)
        b = simulate(QuadrotorPlant(attitude=attitude, params=NON_UNIT), x0, u0)
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())


@pytest.mark.parametrize("attitude", ATTITUDE_MODELS)
def test_the_factorys_two_forms_derive_the_same_linearization(attitude):
    symbolic, leaf = QuadrotorFactory(attitude), QuadrotorFactory(attitude, plant="leaf")
    assert isinstance(symbolic.make_plant(symbolic.true_params()), QuadrotorSymbolicPlant)
    assert isinstance(leaf.make_plant(leaf.true_params()), QuadrotorPlant)
    states = symbolic.default_state_box().sample(np.random.default_rng(5), 40)
    for params in (symbolic.true_params(), symbolic.nominal_params(0.6)):
        a, b = symbolic.linearization(params), leaf.linearization(params)
        np.testing.assert_allclose(a.xi(states), b.xi(states), rtol=1e-14, atol=1e-14)
        for got, expected in zip(
            a.drift_and_decoupling(states), b.drift_and_decoupling(states), strict=True
        ):
            np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-14)


def test_an_unknown_plant_form_is_rejected():
    with pytest.raises(ValueError, match="plant form"):
        QuadrotorFactory(plant="python")
