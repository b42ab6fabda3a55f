"""A plant family from a model file (MultibodyFamily) on Drake's Acrobot.urdf: the nominal
model differs from the file by the scale on masses and inertias, the derived linearization
is the plant's own dynamics, it equals Drake's AcrobotPlant's, bad input is named, and a
short least-squares run closes the gap."""

import math
import pickle
import re
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractValue, InitializeAutoDiff
from pydrake.common import FindResourceOrThrow
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from fbl_drake.experiments.config import EvaluationConfig, PolynomialConfig
from fbl_drake.experiments.evaluation import Evaluator
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.plant_interface import CheckContextParameters
from fbl_drake.plants import (
    AcrobotFactory,
    ContextParameterFactory,
    MakeMultibodyPlant,
    MultibodyFamily,
    MultibodyScale,
    SetMultibodyScale,
    StateBox,
)
from fbl_drake.plants.multibody_family import SCALE_KEYS

ACROBOT = FindResourceOrThrow("drake/examples/acrobot/Acrobot.urdf")
BOX = StateBox(low=(-1.5, -1.5, -3.0, -3.0), high=(1.5, 1.5, 3.0, 3.0))
STATES = BOX.sample(np.random.default_rng(7), 6)


def acrobot_family(**options) -> MultibodyFamily:
    return MultibodyFamily(ACROBOT, output=("elbow",), state_box=BOX, **options)


def mass_matrices(plant: MultibodyPlant, context, states: np.ndarray) -> list[np.ndarray]:
    matrices = []
    for x in states:
        plant.SetPositionsAndVelocities(context, x)
        matrices.append(plant.CalcMassMatrix(context))
    return matrices


def test_the_family_reads_the_file_elbow_out_shoulder_free():
    family = acrobot_family()
    assert family.relative_degree == (2,)  # derived
    assert family.state_names() == ("shoulder_q", "elbow_q", "shoulder_w", "elbow_w")
    assert family.internal_states == (0, 2)  # the shoulder: the zero dynamics
    assert family.angle_indices == (0, 1)
    assert family.output_labels == ("elbow [rad]",)
    assert (family.num_inputs, family.num_outputs) == (1, 1)  # the elbow's actuator
    assert family.true_params() == MultibodyScale(1.0, 1.0)
    assert family.nominal_params(0.5) == MultibodyScale(masses=0.5, inertias=0.5)
    assert acrobot_family(scaled=("masses",)).nominal_params(0.5) == MultibodyScale(0.5, 1.0)
    np.testing.assert_array_equal(family.xi_map().xi(STATES), STATES[:, [1, 3]])


@pytest.mark.parametrize("scale", [0.5, 1.7])
def test_scaling_every_mass_and_inertia_scales_the_mass_matrix(scale):
    family = acrobot_family()
    true_plant = family.make_plant(family.true_params())
    assert family.model_context(true_plant, family.true_params()) is None  # the file itself
    nominal = family.nominal_params(scale)
    plant = family.make_plant(nominal)
    scaled = mass_matrices(plant, family.model_context(plant, nominal), STATES)
    for M_true, M in zip(
        mass_matrices(true_plant, true_plant.CreateDefaultContext(), STATES), scaled, strict=True
    ):
        np.testing.assert_allclose(M, scale * M_true, rtol=1e-13, atol=1e-15)
    # The derivation reads the nominal model's Context: A = (M^-1)_22 is 1 / scale times.
    _, A_true = family.linearization(family.true_params()).drift_and_decoupling(STATES)
    _, A = family.linearization(nominal).drift_and_decoupling(STATES)
    np.testing.assert_allclose(A, A_true / scale, rtol=1e-12)


def test_scaling_the_masses_alone_is_rewriting_the_urdfs_masses():
    text = Path(ACROBOT).read_text(encoding="utf-8")
    rewritten = re.sub(r'<mass value="1"/>', '<mass value="0.5"/>', text)
    assert rewritten.count('value="0.5"') == 2  # both links' masses
    by_text = MultibodyPlant(time_step=0.0)
    Parser(by_text).AddModelsFromString(rewritten, "urdf")
    by_text.Finalize()
    plant = MakeMultibodyPlant(ACROBOT)
    context = plant.CreateDefaultContext()
    SetMultibodyScale(plant, context, MultibodyScale(masses=0.5))
    text_context = by_text.CreateDefaultContext()
    for x in STATES:
        plant.SetPositionsAndVelocities(context, x)
        by_text.SetPositionsAndVelocities(text_context, x)
        np.testing.assert_allclose(
            plant.CalcMassMatrix(context), by_text.CalcMassMatrix(text_context), rtol=1e-13
        )
        np.testing.assert_allclose(
            plant.CalcGravityGeneralizedForces(context),
            by_text.CalcGravityGeneralizedForces(text_context),
            rtol=1e-13,
        )


def test_the_derived_linearization_is_the_plants_own_dynamics():
    family = acrobot_family(scaled=("masses",))
    for params in (family.true_params(), family.nominal_params(0.5)):
        plant = family.make_plant(params)
        context = family.model_context(plant, params) or plant.CreateDefaultContext()
        linearization = family.linearization(params)
        for x, u in zip(STATES, (-2.0, -0.5, 0.0, 0.3, 1.0, 4.0), strict=True):
            plant.SetPositionsAndVelocities(context, x)
            plant.get_actuation_input_port().FixValue(context, [u])
            elbow_acceleration = plant.EvalTimeDerivatives(context).CopyToVector()[3]
            b, A = linearization.drift_and_decoupling(x)
            assert b[0] + A[0, 0] * u == pytest.approx(elbow_acceleration, rel=1e-10, abs=1e-10)
            np.testing.assert_allclose(linearization.xi(x), x[[1, 3]])


def test_the_urdf_family_is_drakes_acrobot_plant():
    # Acrobot.urdf holds AcrobotPlant's default parameters; its nominal masses x 0.5 are
    # AcrobotFactory's nominal model (m1, m2 x 0.5, inertias about the centres kept).
    family, drake = acrobot_family(scaled=("masses",)), AcrobotFactory()
    for ours, theirs in (
        (family.true_params(), drake.true_params()),
        (family.nominal_params(0.5), drake.nominal_params(0.5)),
    ):
        b, A = family.linearization(ours).drift_and_decoupling(STATES)
        b_drake, A_drake = drake.linearization(theirs).drift_and_decoupling(STATES)
        np.testing.assert_allclose(b, b_drake, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(A, A_drake, rtol=1e-9)


def test_an_output_function_gives_the_same_law():
    by_name = acrobot_family().linearization(MultibodyScale(0.5, 0.5))
    by_function = MultibodyFamily(ACROBOT, lambda x: [x[1]], BOX, internal_states=(0, 2))
    other = by_function.linearization(MultibodyScale(0.5, 0.5))
    for left, right in zip(
        by_name.drift_and_decoupling(STATES), other.drift_and_decoupling(STATES), strict=True
    ):
        np.testing.assert_allclose(left, right, rtol=1e-12)
    assert by_function.internal_states == (0, 2)


def test_the_family_pickles_and_derives_the_same_law_again():
    family = acrobot_family(internal_bounds=((-1.0, 1.0), (-5.0, 5.0)))
    nominal = family.nominal_params(0.5)
    before = family.linearization(nominal).drift_and_decoupling(STATES)
    copy = pickle.loads(pickle.dumps(family))
    assert copy.internal_bounds == ((-1.0, 1.0), (-5.0, 5.0))
    after = copy.linearization(nominal).drift_and_decoupling(STATES)
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])


def test_bad_scales_are_named():
    with pytest.raises(ValueError, match=r"'mass' is not one of them") as error:
        acrobot_family(scaled=("masses", "mass"))
    assert str(SCALE_KEYS) in str(error.value)
    with pytest.raises(ValueError, match=r"scaled must name some of"):
        acrobot_family(scaled=())
    for bad in (0.0, -0.5, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"^scale must be"):
            acrobot_family().nominal_params(bad)
    with pytest.raises(ValueError, match=r"MultibodyScale\.inertias must be"):
        MultibodyScale(inertias=-1.0)
    with pytest.raises(ValueError, match=r"MultibodyScale\.masses must be"):
        MultibodyScale(masses="half")


def test_bad_models_joints_and_boxes_are_named():
    with pytest.raises(ValueError, match=r"model_file '/no/such\.urdf' is not a file"):
        MultibodyFamily("/no/such.urdf", ("elbow",), BOX)
    with pytest.raises(ValueError, match=r"joint 'wrist'; .* \['elbow', 'shoulder'\]"):
        MultibodyFamily(ACROBOT, ("wrist",), BOX)
    with pytest.raises(ValueError, match=r"distinct joints"):
        MultibodyFamily(ACROBOT, ("elbow", "elbow"), BOX)
    with pytest.raises(ValueError, match=r"state_box has 2 states; .* has 4: \['shoulder_q'"):
        MultibodyFamily(ACROBOT, ("elbow",), StateBox(low=(-1.0, -1.0), high=(1.0, 1.0)))
    with pytest.raises(ValueError, match=r"'angles' is not a PlantFactory attribute"):
        acrobot_family(angles=(0,))
    # Declared wrong, the relative degree is caught where the law is derived.
    with pytest.raises(ValueError, match=r"derived relative degree \(2,\) differs from .* \(3,\)"):
        acrobot_family(relative_degree=(3,)).linearization(MultibodyScale())


def test_context_parameters_of_a_multibody_plant_point_to_the_family():
    plant = MakeMultibodyPlant(ACROBOT)
    with pytest.raises(ValueError, match=r"got 92\); use fbl_drake\.plants\.MultibodyFamily"):
        CheckContextParameters(plant, np.ones(92))  # its Context's 92 numeric values
    assert CheckContextParameters(plant, []).size == 0  # none: the file's own values
    with pytest.raises(
        ValueError, match=r"MultibodyPlant .* use fbl_drake\.plants\.MultibodyFamily"
    ):
        ContextParameterFactory(lambda: MakeMultibodyPlant(ACROBOT), (1,), BOX)


def test_a_short_least_squares_run_closes_the_gap():
    basis = PolynomialConfig(degree=3)
    problem = LinearizationProblem(
        acrobot_family(scaled=("masses",)), 0.5, dt=0.05, num_steps=5, parameterization=basis
    )
    learner = LeastSquares(problem, LeastSquaresConfig(rounds=1, rollouts_per_round=100), seed=0)
    learner.learn()
    evaluation = Evaluator(problem, EvaluationConfig(num_samples=200)).evaluate(learner.theta)
    # Measured on seeds 0-2: nominal 0.195, ideal 0.0064, normalised 0.0004-0.0007, gap
    # closed 1.033 (the learned law beats the continuous-time ideal on the sampled loss).
    assert evaluation.nominal > 0.1 > 0.01 > evaluation.ideal > evaluation.learned
    assert evaluation.gap_closed > 1.0
    assert evaluation.normalised < 5e-3


BAXTER = str(files("fbl_drake.models") / "baxter_right_arm.urdf")
ARM_JOINTS = ("right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2")
ARM_BOX = StateBox(low=(-0.5,) * 7 + (-1.0,) * 7, high=(0.5,) * 7 + (1.0,) * 7)


def test_y_equals_q_of_a_fully_actuated_arm_is_its_inverse_dynamics():
    family = MultibodyFamily(BAXTER, ARM_JOINTS, ARM_BOX)
    assert family.inverse_dynamics and family.relative_degree == (2,) * 7
    assert family.internal_states == ()
    x, v = ARM_BOX.sample(np.random.default_rng(1), 1)[0], np.linspace(-1.0, 1.0, 7)
    true_law = family.make_controller(family.true_params())
    nominal = family.make_controller(family.nominal_params(0.5))
    # u = M(q) v + (the rest): alpha = M(q), halved with every mass and inertia.
    np.testing.assert_allclose(
        nominal.CalcDecoupling(x)[1], 0.5 * true_law.CalcDecoupling(x)[1], rtol=1e-13
    )
    # The nominal model's q'' under its own law is v, from the model's scaled Context.
    plant = family.make_plant(family.nominal_params(0.5))
    context = family.model_context(plant, family.nominal_params(0.5))
    plant.SetPositionsAndVelocities(context, x)
    plant.get_actuation_input_port().FixValue(context, nominal.CalcControl(x, v))
    np.testing.assert_allclose(plant.EvalTimeDerivatives(context).CopyToVector()[7:], v, atol=1e-9)
    # ToAutoDiffXd keeps the nominal model's values (copied into its AutoDiffXd contexts).
    converted = nominal.ToAutoDiffXd()
    autodiff_context = converted.CreateDefaultContext()
    converted.GetInputPort("x").FixValue(autodiff_context, InitializeAutoDiff(x)[:, 0])
    converted.GetInputPort("v").FixValue(autodiff_context, v.astype(object) * AutoDiffXd(1.0))
    u = ExtractValue(converted.GetOutputPort("u").Eval(autodiff_context))[:, 0]
    np.testing.assert_allclose(u, nominal.CalcControl(x, v), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(
        family.xi_map().xi(x), x[[0, 7, 1, 8, 2, 9, 3, 10, 4, 11, 5, 12, 6, 13]]
    )


def test_outputs_other_than_q_on_a_large_model_are_refused_by_name():
    with pytest.raises(ValueError, match=r"with 7 velocities is too large.* every joint is an"):
        MultibodyFamily(BAXTER, ARM_JOINTS[:3], ARM_BOX)  # the error says what to do instead
    with pytest.raises(ValueError, match=r"y = q has relative degree \(2, 2, 2, 2, 2, 2, 2\)"):
        MultibodyFamily(BAXTER, ARM_JOINTS, ARM_BOX, relative_degree=(1,) * 7)


def test_process_workers_rebuild_the_family_from_its_file_and_give_the_serial_batch():
    from fbl_drake.learning.process_worker import ProcessRolloutWorker
    from fbl_drake.learning.rollout_requests import RolloutRequests

    basis = PolynomialConfig(degree=2)
    problem = LinearizationProblem(acrobot_family(), 0.5, 0.05, 3, parameterization=basis)
    rng = np.random.default_rng(0)
    v = rng.uniform(-1, 1, (4, 3, 1))
    requests = RolloutRequests(BOX.sample(rng, 4), v, np.zeros_like(v))
    serial = problem.make_worker().collect(None, requests)
    with ProcessRolloutWorker(problem, 2) as worker:
        parallel = worker.collect(None, requests)
    np.testing.assert_array_equal(parallel.x, serial.x)
    np.testing.assert_array_equal(parallel.u, serial.u)
