"""The arm simulated as a discrete MultibodyPlant (``arm.time_step``) and as the continuous
one (``arm.time_step=0``): the setting, the sampled lag, and how far the two forms are apart."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LinearSystem, ZeroOrderHold

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_factory
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plants import ArmEffects, ArmFactory, ArmParams, ArmPlant
from fbl_drake.systems.sampled_first_order_lag import SampledFirstOrderLag

#: How far a one-step transition (0.05 s) of the discrete arm (2 ms) may be from the
#: continuous one's: docs/arm.md (over 200 states from X, the largest were 1.4e-3 rad and
#: 1.0e-2 rad/s, the mean losses 0.2 % (nominal) and 1.6 % (ideal) apart; 0.2 % and 1.0 %
#: on the 16 states here).
TOLERANCE_Q, TOLERANCE_V, TOLERANCE_LOSS = 3e-3, 3e-2, 0.03


@pytest.mark.parametrize(
    "value, message",
    [
        (-0.001, "arm.time_step must be finite and >= 0"),
        (float("nan"), "arm.time_step must be finite and >= 0"),
        (float("inf"), "arm.time_step must be finite and >= 0"),
    ],
)
def test_bad_time_steps_get_clear_errors(value, message):
    with pytest.raises(ValueError, match=message):
        ArmEffects(time_step=value).validate()


def test_the_time_step_must_divide_the_hold_period():
    with pytest.raises(ValueError, match="arm.time_step 0.003 s must divide the hold period dt"):
        load_config(overrides=["system=arm", "arm.time_step=0.003"])
    with pytest.raises(ValueError, match="arm.time_step 0.1 s must divide the hold period dt"):
        load_config(overrides=["system=arm", "arm.time_step=0.1"])
    for value in ("0.001", "0.0025", "0.05", "0"):
        load_config(overrides=["system=arm", f"arm.time_step={value}"])


def test_a_step_too_long_for_the_explicit_terms_is_refused():
    params = ArmEffects().to_params()
    with pytest.raises(ValueError, match="too long for the Coulomb ramp of right_"):
        ArmPlant(params, 0.05)
    stiff = ArmParams(stiffness=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e5))
    with pytest.raises(ValueError, match="too long for the spring of right_w2"):
        ArmPlant(stiff, 0.002)
    with pytest.raises(ValueError, match="time_step must be finite and >= 0"):
        ArmPlant(params, -1.0)


def test_time_step_zero_builds_the_continuous_plant_and_the_default_the_discrete_one():
    assert load_config(overrides=["system=arm"]).arm.time_step == 0.002
    for value, discrete in (("0", False), ("0.002", True)):
        config = load_config(overrides=["system=arm", f"arm.time_step={value}"])
        factory = build_factory(config)
        plant = factory.make_plant(factory.true_params())
        context = plant.CreateDefaultContext()
        assert plant.multibody_plant.time_step() == float(value)
        # Continuous: (q, q') and the lag's 7 torques; discrete: none.
        assert context.num_continuous_states() == (0 if discrete else 21)
        assert (context.num_discrete_state_groups() > 0) == discrete


def _forms(controller, num=16):
    """x_1 and the losses of one-step rollouts of both forms from the same requests."""
    batches = []
    for time_step in (0.002, 0.0):
        problem = LinearizationProblem(
            ArmFactory(ArmEffects(time_step=time_step), joint_range=0.5),
            1.0,
            0.05,
            1,
            parameterization=None,
            integrator_accuracy=1e-3,
        )
        requests = RolloutRequests.sample(
            np.random.default_rng(5), problem.state_box, num, 1, 7, v_radius=3.0
        )
        batches.append(problem.make_worker(controller).collect(None, requests))
    return batches


@pytest.mark.parametrize("controller", ["nominal", "ideal"])
def test_discrete_and_continuous_transitions_agree(controller):
    discrete, continuous = _forms(controller)
    assert not discrete.diverged.any() and not continuous.diverged.any()
    delta = np.abs(discrete.x[:, 1] - continuous.x[:, 1])
    assert delta[:, :7].max() < TOLERANCE_Q
    assert delta[:, 7:].max() < TOLERANCE_V
    assert delta.max() > 0  # two different simulations, not one
    assert discrete.loss.mean() == pytest.approx(continuous.loss.mean(), rel=TOLERANCE_LOSS)


def _impulse(time_constant, start, command, times, hold=0.01, time_step=0.002):
    """The torque impulse the lag delivers to a discrete consumer of its step by ``times``,
    behind a hold of ``command``."""
    builder = DiagramBuilder()
    lag = builder.AddSystem(SampledFirstOrderLag(time_constant, time_step, len(command)))
    source = builder.AddSystem(ConstantVectorSource(command))
    zoh = builder.AddSystem(ZeroOrderHold(hold, len(command)))
    m = len(command)
    total = builder.AddSystem(
        LinearSystem(np.eye(m), time_step * np.eye(m), np.eye(m), np.zeros((m, m)), time_step)
    )
    builder.Connect(source.get_output_port(), zoh.get_input_port())
    builder.Connect(zoh.get_output_port(), lag.get_input_port())
    builder.Connect(lag.get_output_port(), total.get_input_port())
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    lag.SetOutput(lag.GetMyMutableContextFromRoot(context), start)
    out = []
    for t in times:
        simulator.AdvanceTo(t)
        out.append(total.GetMyContextFromRoot(context).get_discrete_state_vector().CopyToVector())
    return np.array(out)


def test_the_sampled_lag_delivers_the_exact_impulse_at_the_ends_of_holds():
    command, start, times = np.array([1.0, -2.0]), np.array([0.5, 0.5]), (0.01, 0.02, 0.04)
    for time_constant in (0.008, 0.0):
        impulse = _impulse(time_constant, start, command, times)
        for t, got in zip(times, impulse, strict=True):
            decay = time_constant * (1 - math.exp(-t / time_constant)) if time_constant else 0
            np.testing.assert_allclose(got, command * t - (command - start) * decay, rtol=1e-12)
    # Within a hold it lags the exact impulse by at most one step's worth.
    (mid,) = _impulse(0.008, start, command, (0.005,))
    exact = command * 0.005 - (command - start) * 0.008 * (1 - math.exp(-0.005 / 0.008))
    assert np.all(np.abs(mid - exact) < 0.002 * np.abs(command - start))


def test_the_discrete_arm_starts_its_actuators_at_the_hold_torque():
    plant = ArmPlant(ArmEffects(effects=["actuator_lag"]).to_params(), 0.002)
    context = plant.CreateDefaultContext()
    x = np.r_[ArmFactory.reference_centre, np.full(7, 0.1)]
    plant.SetPlantState(context, x)
    np.testing.assert_allclose(plant.GetOutputPort("x").Eval(context), x)
    # The first step's torque is the hold torque, whatever the command before it.
    plant.GetInputPort("u").FixValue(context, np.full(7, 3.0))
    np.testing.assert_allclose(plant.GetOutputPort("torque").Eval(context), plant.HoldTorque(x))
