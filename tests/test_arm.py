"""The 7-DOF arm (Baxter's right arm, simulated): model, effects, controllers, limits."""

import math

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.models import model_text
from fbl_drake.plants import ArmEffects, ArmFactory, ArmParams, ArmPlant, MakeArmModel
from fbl_drake.plants.arm_plant import JOINTS, LINKS, ArmModelText, MakeArmController
from fbl_drake.systems.joint_friction import JointFriction
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController

#: The facts sheet's link masses (kg), summed.
FACTS_TOTAL_MASS = 5.70044 + 3.22698 + 4.31272 + 2.07206 + 2.24665 + 1.60979 + 0.35093 + 0.19125


def _random_states(n, seed=0):
    return ArmFactory().default_state_box().sample(np.random.default_rng(seed), n)


def test_model_loads_from_the_installed_package_with_limits():
    assert "baxter_right_arm" in model_text("baxter_right_arm.urdf")
    plant = MakeArmModel()
    assert (plant.num_positions(), plant.num_velocities(), plant.num_actuators()) == (7, 7, 7)
    assert [plant.get_joint(plant.GetJointByName(j).index()).name() for j in JOINTS] == list(JOINTS)
    np.testing.assert_array_equal(ArmFactory().effort_limits, [60, 60, 60, 60, 20, 20, 20])
    np.testing.assert_allclose(plant.GetPositionLowerLimits()[[1, 3]], [-2.147, -0.05])
    np.testing.assert_allclose(plant.GetPositionUpperLimits()[[1, 3]], [1.047, 2.618])


def test_total_mass_matches_the_facts_sheet():
    plant = MakeArmModel()
    total = sum(plant.GetBodyByName(link).default_mass() for link in LINKS)
    assert total == pytest.approx(FACTS_TOTAL_MASS, abs=1e-9)


def test_mass_matrix_is_symmetric_positive_definite_at_random_states():
    plant = MakeArmModel()
    context = plant.CreateDefaultContext()
    for x in _random_states(20):
        plant.SetPositionsAndVelocities(context, x)
        M = plant.CalcMassMatrix(context)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 1e-5


def test_holding_the_arm_straight_out_needs_about_53_nm_at_s1():
    plant = MakeArmModel()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.zeros(7))
    hold = -plant.CalcGravityGeneralizedForces(context)
    assert abs(hold[1]) == pytest.approx(52.9, abs=0.1)
    assert abs(hold[1]) < 60  # inside the s1 effort limit


def test_nominal_controller_is_inverse_dynamics_of_the_description():
    controller = ArmFactory().make_controller(ArmFactory().nominal_params(1.0))
    plant = MakeArmModel()
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(3)
    for x in _random_states(10, seed=1):
        v = rng.standard_normal(7)
        plant.SetPositionsAndVelocities(context, x)
        expected = (
            plant.CalcMassMatrix(context) @ v
            + plant.CalcBiasTerm(context)
            - plant.CalcGravityGeneralizedForces(context)
            + 0.7 * x[7:]  # the description's joint damping
        )
        np.testing.assert_allclose(controller.CalcControl(x, v), expected, atol=1e-10)


def test_ideal_controller_compensates_springs_and_friction():
    params = ArmEffects(effects=["springs", "friction"]).to_params()
    ideal = MakeArmController(params)
    bare = MultibodyLinearizingController(MakeArmModel(ArmParams()))
    friction = JointFriction(params.viscous, params.coulomb, params.friction_smoothing, 7)
    for x in _random_states(5, seed=2):
        v = np.full(7, 0.3)
        springs = -np.asarray(params.stiffness) * (x[:7] - np.asarray(params.rest_angles))
        expected = bare.CalcControl(x, v) - springs - friction.CalcFriction(x)
        np.testing.assert_allclose(ideal.CalcControl(x, v), expected, atol=1e-9)


def test_the_arm_controller_with_friction_converts_to_autodiff():
    """Springs and friction (JointFriction.CalcFriction on AutoDiffXd states) carry their
    derivatives: the converted controller's du/dx matches central differences."""
    from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

    params = ArmEffects(effects=["springs", "friction"]).to_params()
    ideal = MakeArmController(params)
    converted = ideal.ToAutoDiffXd()
    context = converted.CreateDefaultContext()
    x = _random_states(1, seed=4)[0]
    x[7:] = np.linspace(-1.5, 1.5, 7) + 0.01  # off the Coulomb ramp's kinks at ±0.2 rad/s
    v = np.full(7, 0.3)
    z = InitializeAutoDiff(x)[:, 0]
    converted.GetInputPort("x").FixValue(context, z)
    converted.GetInputPort("v").FixValue(context, v)
    jacobian = ExtractGradient(converted.GetOutputPort("u").Eval(context))
    step, columns = 1e-6, []
    for i in range(14):
        dx = np.zeros(14)
        dx[i] = step
        columns.append((ideal.CalcControl(x + dx, v) - ideal.CalcControl(x - dx, v)) / (2 * step))
    np.testing.assert_allclose(jacobian, np.array(columns).T, rtol=1e-5, atol=1e-5)


def test_joint_friction_block_matches_its_numpy_form():
    friction = JointFriction([0.5, 0.1], [1.0, 0.2], 0.2, 2)
    context = friction.CreateDefaultContext()
    for x in ([0, 0, 0.05, -0.05], [0, 0, 1.0, -3.0], [0, 0, 0.0, 0.0]):
        friction.GetInputPort("x").FixValue(context, x)
        out = friction.GetOutputPort("tau").Eval(context)
        np.testing.assert_allclose(out, friction.CalcFriction(np.array(x, float)))
    # Coulomb ramps linearly below the smoothing velocity, saturates above it.
    np.testing.assert_allclose(
        friction.CalcFriction(np.array([0, 0, 0.1, 1.0])), [-0.05 - 0.5, -0.1 - 0.2]
    )


def _applied_torque(plant: ArmPlant, command: np.ndarray, duration: float) -> np.ndarray:
    from pydrake.systems.analysis import Simulator

    builder = DiagramBuilder()
    builder.AddSystem(plant)
    source = builder.AddSystem(ConstantVectorSource(command))
    builder.Connect(source.get_output_port(), plant.GetInputPort("u"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant.SetPlantState(plant.GetMyMutableContextFromRoot(context), np.zeros(14))
    simulator.AdvanceTo(duration)
    return plant.GetOutputPort("torque").Eval(plant.GetMyContextFromRoot(context))


def test_effort_limits_clip_the_command():
    plant = ArmPlant(ArmParams())
    command = np.array([100.0, -100.0, 5.0, 70.0, 30.0, -30.0, 1.0])
    torque = _applied_torque(plant, command, 1e-3)
    np.testing.assert_allclose(torque, [60, -60, 5, 60, 20, -20, 1])


def test_actuator_lag_starts_at_the_hold_torque_and_follows_the_command():
    plant = ArmPlant(ArmEffects(effects=["actuator_lag"], actuator_bandwidth=20.0).to_params())
    hold = plant.HoldTorque(np.zeros(14))
    command = hold + 2.0
    tau = 1.0 / (2 * math.pi * 20.0)
    torque = _applied_torque(plant, command, tau)
    # First order: one time constant covers 1 - 1/e of the step.
    np.testing.assert_allclose(torque - hold, 2.0 * (1 - math.exp(-1.0)), rtol=2e-3)
    assert abs(hold[1]) == pytest.approx(52.9, abs=0.1)


def test_every_effect_off_gives_the_nominal_model_and_the_loss_floor():
    factory = ArmFactory(ArmEffects(effects=[]))
    assert factory.true_params() == factory.nominal_params(1.0)
    nominal, ideal = _losses(factory, ("nominal", "ideal"))
    assert nominal == pytest.approx(ideal, rel=1e-12)
    assert nominal < 1e-2  # the hold's floor, not a model error


def _losses(factory, controllers, num=24):
    problem = LinearizationProblem(
        factory, 1.0, 0.05, 1, parameterization=None, integrator_accuracy=1e-3
    )
    requests = RolloutRequests.sample(
        np.random.default_rng(7), problem.state_box, num, 1, 7, v_radius=3.0
    )
    return [float(problem.make_worker(c).collect(None, requests).loss.mean()) for c in controllers]


@pytest.mark.parametrize("effect", ArmEffects.SIMULATED_EFFECTS)
def test_each_effect_alone_raises_the_nominal_loss(effect):
    (floor,) = _losses(ArmFactory(ArmEffects(effects=[])), ("nominal",))
    (with_effect,) = _losses(ArmFactory(ArmEffects(effects=[effect])), ("nominal",))
    assert with_effect > floor * 1.01, (effect, with_effect, floor)


def test_the_lag_raises_the_ideal_controller_above_the_floor_by_little():
    all_on = ArmFactory()
    lag_off = ArmFactory(ArmEffects(effects=["springs", "friction", "inertial_errors"]))
    (ideal_lag,) = _losses(all_on, ("ideal",))
    (ideal_no_lag,) = _losses(lag_off, ("ideal",))
    # The actuators start at the torque that holds the motion, and the ideal command
    # differs from it by M v only: the lag costs it a few per cent (7 % on these samples).
    assert 1.02 * ideal_no_lag < ideal_lag < 1.5 * ideal_no_lag


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"stiffness": [0, -1.0, 0, 0, 0, 0, 0]}, "stiffness must be >= 0"),
        ({"actuator_bandwidth": 0.0}, "actuator_bandwidth must be finite and > 0"),
        ({"actuator_bandwidth": -5.0}, "actuator_bandwidth must be finite and > 0"),
        ({"mass_error": 1.0}, "mass_error must be in"),
        ({"effects": ["springs", "backlash"]}, "arm.effects"),
        ({"coulomb": [1.0] * 6}, "coulomb must be 7"),
        ({"friction_smoothing": 0.0}, "friction_smoothing must be finite and > 0"),
        ({"joint_range": 0.0}, "joint_range must be > 0"),
        ({"joint_range": float("nan")}, "joint_range must be > 0"),
    ],
)
def test_bad_arm_settings_get_clear_errors(settings, message):
    with pytest.raises(ValueError, match=message):
        ArmEffects(**settings).validate()


def test_a_non_positive_link_mass_is_an_error_naming_the_link():
    factors = [1.0] * len(LINKS)
    factors[2] = -0.1
    with pytest.raises(ValueError, match="right_upper_elbow"):
        ArmParams(mass_factors=tuple(factors))
    with pytest.raises(ValueError, match="actuator_bandwidth"):
        ArmParams(actuator_bandwidth=0.0)


def test_inertial_errors_are_seeded():
    a = ArmEffects(seed=4).to_params()
    assert a == ArmEffects(seed=4).to_params()
    assert a != ArmEffects(seed=5).to_params()
    assert max(abs(f - 1) for f in a.mass_factors) <= 0.15
    text = ArmModelText(a)
    assert text == ArmModelText(ArmEffects(seed=4).to_params())


def test_arm_rollouts_are_deterministic():
    first = _losses(ArmFactory(), ("nominal",), num=6)
    second = _losses(ArmFactory(), ("nominal",), num=6)
    assert first == second


def test_input_scale_is_positive_per_joint():
    scale = np.asarray(ArmFactory().input_scale)
    assert scale.shape == (7,) and np.all(scale > 0)
    assert scale[0] > 10 * scale[6]  # the shoulder is far heavier than the wrist


def test_joint_range_puts_x_around_the_reference_centre_inside_the_limits():
    whole, near = ArmFactory().default_state_box(), ArmFactory(joint_range=0.5).default_state_box()
    centre = np.asarray(ArmFactory.reference_centre)
    low, high = np.asarray(near.low[:7]), np.asarray(near.high[:7])
    np.testing.assert_allclose(low, np.maximum(centre - 0.5, whole.low[:7]))
    np.testing.assert_allclose(high, np.minimum(centre + 0.5, whole.high[:7]))
    assert np.all(low >= np.asarray(whole.low[:7])) and np.all(high <= whole.high[:7])
    assert near.low[7:] == whole.low[7:] and near.high[7:] == whole.high[7:]  # rates as before
    # The setting reaches the factory through the config, and .inf round-trips.
    from fbl_drake.experiments.config import load_config
    from fbl_drake.experiments.train_job import build_factory

    config = load_config(overrides=["system=arm", "arm.joint_range=0.5"])
    assert build_factory(config).default_state_box() == near
    assert load_config(overrides=["system=arm"]).arm.joint_range == 0.5  # SYSTEMS["arm"]
    everywhere = load_config(overrides=["system=arm", "arm.joint_range=.inf"])
    assert build_factory(everywhere).default_state_box() == whole


def test_joint_range_survives_the_run_folders_config_file(tmp_path):
    from fbl_drake.experiments.config import dump_config, load_config

    for value in ("0.5", ".inf"):
        config = load_config(overrides=["system=arm", f"arm.joint_range={value}"])
        path = tmp_path / "config.yaml"
        path.write_text(dump_config(config))
        assert load_config(path).arm.joint_range == float(value.replace(".inf", "inf"))
