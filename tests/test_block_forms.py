"""The training diagram's blocks in Drake's C++ parts (``blocks="drake"``) against their
Python forms: the same outputs to round-off, block by block and rollout by rollout, and no
Python call between holds."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from pydrake.systems.framework import Diagram

from fbl_drake.experiments.config import PAPER_RBF_BASIS, load_config
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.python_callbacks import PythonCallbacks
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plants import ArmFactory, DoublePendulumFactory
from fbl_drake.systems.held_table_source import HeldTableSource
from fbl_drake.systems.inverse_dynamics_linearizing_controller import (
    InverseDynamicsLinearizingController,
)
from fbl_drake.systems.sample_sequence_source import SampleSequenceSource

#: Each benchmark's system, learner and basis.
SYSTEMS = {
    "double_pendulum": ["system=double-pendulum", "learner=reinforce", *PAPER_RBF_BASIS],
    "quadrotor": ["system=quadrotor", "learner=least-squares", "basis.degree=2"],
    "arm": ["system=arm", "learner=least-squares"],
}


def _problem(system: str, blocks: str):
    return build_problem(load_config(overrides=[*SYSTEMS[system], f"workers.blocks={blocks}"]))


def _requests(problem, num_rollouts: int = 4, seed: int = 0) -> RolloutRequests:
    return RolloutRequests.sample(
        np.random.default_rng(seed), problem.state_box, num_rollouts, problem.num_steps,
        problem.num_inputs, 0.5 * problem.input_scale, problem.virtual_input_radius,
        num_outputs=problem.num_outputs,
    )  # fmt: skip


def _leaves(diagram: Diagram) -> list:
    leaves = []
    for system in diagram.GetSystems():
        leaves += _leaves(system) if isinstance(system, Diagram) else [system]
    return leaves


def _is_python(system) -> bool:
    """True for a LeafSystem whose Calcs are Python: its nearest pydrake class is
    LeafSystem itself (a subclass of a C++ system, HeldTableSource's TrajectorySource,
    keeps its C++ Calcs)."""
    cpp = next(c for c in type(system).__mro__ if c.__module__.startswith("pydrake"))
    return cpp.__name__.startswith("LeafSystem")


def test_held_table_source_plays_the_python_table_at_and_between_the_samples():
    dt, table = 0.05, np.random.default_rng(0).standard_normal((5, 3))
    python, drake = SampleSequenceSource(3, 5, dt), HeldTableSource(3, 5, dt)
    contexts = [python.CreateDefaultContext(), drake.CreateDefaultContext()]
    python.SetTable(contexts[0], table)
    drake.SetTable(contexts[1], table)
    k = np.arange(7)
    for t in np.concatenate([k * dt, k * dt + 0.4 * dt, k * dt - 1e-12]).clip(0):
        values = []
        for system, context in zip((python, drake), contexts, strict=True):
            context.SetTime(t)
            values.append(system.get_output_port().Eval(context))
        np.testing.assert_array_equal(values[0], values[1], err_msg=f"t = {t}")
    with pytest.raises(ValueError, match="shape"):
        drake.SetTable(contexts[1], table[:4])
    with pytest.raises(ValueError, match="non-finite"):
        drake.SetTable(contexts[1], np.full((5, 3), np.nan))


@pytest.mark.parametrize("factory", [DoublePendulumFactory(), ArmFactory()], ids=["dp", "arm"])
def test_inverse_dynamics_form_gives_the_multibody_controllers_u(factory):
    """The arm's ideal controller has tau_e (joint friction): its C++ form has it too."""
    rng = np.random.default_rng(1)
    for params in (factory.nominal_params(0.8), factory.true_params()):
        controller = factory.make_controller(params)
        form = controller.MakeDrakeForm()
        assert isinstance(form, InverseDynamicsLinearizingController)
        context = form.CreateDefaultContext()
        for x in factory.default_state_box().sample(rng, 5):
            v = rng.standard_normal(controller.num_outputs)
            form.GetInputPort("x").FixValue(context, x)
            form.GetInputPort("v").FixValue(context, v)
            u = form.GetOutputPort("u").Eval(context)
            np.testing.assert_allclose(u, controller.CalcControl(x, v), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("system", list(SYSTEMS))
def test_drake_blocks_give_the_python_blocks_rollouts(system):
    batches = {}
    for blocks in ("python", "drake"):
        problem = _problem(system, blocks)
        theta = 1e-3 * np.random.default_rng(2).standard_normal(
            problem.parameterization.num_parameters
        )
        batches[blocks] = problem.make_worker().collect(theta, _requests(problem))
    python, drake = batches["python"], batches["drake"]
    assert python.valid.all()
    np.testing.assert_array_equal(python.valid, drake.valid)
    for field in ("x", "u_hat", "u", "loss"):
        np.testing.assert_allclose(
            getattr(drake, field), getattr(python, field), rtol=1e-12, atol=1e-14,
            err_msg=field,
        )  # fmt: skip


def test_drake_blocks_leave_python_only_in_the_correction_and_only_at_the_holds():
    problem = _problem("double_pendulum", "drake")
    worker = problem.make_worker()
    diagram = worker.training.diagram
    python = [leaf.get_name() for leaf in _leaves(diagram) if _is_python(leaf)]
    assert python == ["linearizing_law/correction"]
    reference = _problem("double_pendulum", "python").make_worker().training.diagram
    assert len([leaf for leaf in _leaves(reference) if _is_python(leaf)]) == 5

    times = []
    correction = worker.training.law.correction
    calc = correction.parameterization.correction

    def counted(theta, x, v):
        times.append(float(correction_context.get_time()))
        return calc(theta, x, v)

    correction_context = correction.GetMyContextFromRoot(worker._context)
    correction.parameterization.correction = counted
    requests = _requests(problem, num_rollouts=3)
    worker.collect(None, requests)
    dt, N = problem.reference.dt, problem.num_steps
    # One call per hold, at t_0 .. t_{N-1} (u_hat is logged through a hold): none
    # between the holds, none in Initialize, none at t_N.
    holds = np.round(np.array(times) / dt)
    np.testing.assert_allclose(np.array(times), holds * dt, atol=1e-12)
    assert len(times) == 3 * N
    assert sorted(holds) == sorted(list(range(N)) * 3)


#: The Python Calcs of each system's C++ form: the correction, and the quadrotor's derived
#: controller and xi(x) (Drake's SymbolicVectorSystem of them costs more, docs).
PYTHON_CALCS = {
    "double_pendulum": {"LearnedCorrection._calc_delta_u"},
    "quadrotor": {
        "LearnedCorrection._calc_delta_u",
        "LinearizingController_.<locals>.LinearizingControllerImpl._calc_u",
        "OutputDerivatives._calc_xi",
    },
    "arm": {"LearnedCorrection._calc_delta_u"},
}


@pytest.mark.parametrize("system", list(SYSTEMS))
def test_drake_blocks_run_python_only_at_the_samples_once_each(system):
    """Every Python function Drake enters during the rollouts, counted: each block's Calc
    at most once per sample time, none between them; the correction once per hold."""
    problem = _problem(system, "drake")
    worker = problem.make_worker()
    R, N = 3, problem.num_steps
    with PythonCallbacks(worker.context) as calls:
        worker.collect(None, _requests(problem, num_rollouts=R))
    counts = calls.counts()
    assert set(counts) == PYTHON_CALCS[system]
    assert calls.between_samples(problem.reference.dt) == 0
    assert counts["LearnedCorrection._calc_delta_u"] == R * N
    dt = problem.reference.dt
    for name in counts:  # once per sample time t_0..t_N of each rollout, at most
        samples = Counter(round(t / dt) for calc, t in calls.records if calc == name)
        assert set(samples) <= set(range(N + 1)) and max(samples.values()) <= R, name


@pytest.mark.parametrize("cause", ["state_bound", "min_step_size"])
def test_diverged_rollouts_are_the_same_in_both_forms(cause):
    """A rollout stopped by the state bound (its step logged) or by the integrator (its
    step's u_hat not logged in the C++ form: evaluated from the law's numpy methods)."""
    # The bound stops three of the eight mid-rollout; the floor on the step stops every
    # one in its first step, after the hold at t_0.
    options = {"state_bound": 4.0} if cause == "state_bound" else {"min_step_size": 1.1e-4}
    batches = {}
    for blocks in ("python", "drake"):
        problem = _problem("double_pendulum", blocks)
        theta = 5.0 * np.random.default_rng(4).standard_normal(
            problem.parameterization.num_parameters
        )
        requests = _requests(problem, num_rollouts=8, seed=5)
        batches[blocks] = problem.make_worker(**options).collect(theta, requests)
    python, drake = batches["python"], batches["drake"]
    assert python.diverged.sum() == (3 if cause == "state_bound" else 8)
    failed = np.argmin(python.valid, axis=1)[python.diverged]
    assert np.all(python.u_hat[python.diverged, failed] != 0)  # the failed step's action
    for field in ("valid", "scored", "diverged"):
        np.testing.assert_array_equal(getattr(drake, field), getattr(python, field))
    for field in ("x", "u_hat", "u", "loss"):
        np.testing.assert_allclose(
            getattr(drake, field), getattr(python, field), rtol=1e-12, atol=1e-14,
            err_msg=field,
        )  # fmt: skip
