"""What a training rollout costs against the plant's own simulation, in one run. Prints one
``name: value`` per line.

    python bench/floor.py            # every system, 9 interleaved repeats (a minute or two)
    python bench/floor.py --quick    # tiny sizes, to check the script runs

For each of the double pendulum (REINFORCE's epoch on the paper's 150 RBFs), the quadrotor
and the arm (least squares on their default bases) it draws a seeded batch of the
benchmark's rollouts and runs it once through the full training diagram, which records each
rollout's held inputs u_k. Then, ``--repeats`` times, the two are timed in turn on the same
rollouts (the same x_0, the same held u_k):

- ``<system>_rollout_ms``: CPU ms per rollout of the training diagram (``collect_shard`` of
  a serial worker: the context reset, the tables, the logs, ``Initialize`` and
  ``AdvanceTo``);
- ``<system>_plant_ms``: the floor, CPU ms per rollout of the plant alone fed the recorded
  u_k by Drake's C++ ``TrajectorySource`` through a ``ZeroOrderHold`` at the same dt (so the
  integrator stops at the same sample times), with the same integrator and accuracy, its
  context reset and x_0 set per rollout;
- ``<system>_rollout_over_plant``: the median over the repeats of their ratio (each repeat
  times both back to back, so a shared machine's load falls on both alike);
- ``<system>_floor_state_error``: the largest difference between the two runs' final
  states (the floor simulates the same motion: round-off);
- ``<system>_<form>_rollout_ms`` and ``<system>_<form>_rollout_over_plant`` for both forms
  of the training diagram's blocks (``workers.blocks``: ``python``, the readable
  reference, and ``drake``, Drake's C++ parts where they do the block's job), timed in
  turn with the plant in every repeat; the unprefixed figures are those of ``--blocks``
  (default: the configuration's);
- ``<system>_no_correction_rollout_ms`` and ``<system>_no_correction_rollout_over_plant``:
  the training diagram of ``--blocks`` without the learned correction (the nominal law
  alone), timed in the same turns: what the rest of the diagram costs, so a bound under
  the ratio whatever form the correction takes;
- ``<system>_python_calls_per_rollout`` and ``<system>_python_calls_between_holds``: the
  Python functions Drake enters in one batch of ``--blocks`` (counted by
  ``fbl_drake.learning.python_callbacks.PythonCallbacks``, untimed), per rollout, and how
  many of them came at no sample time t_k (between the holds).

"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import statistics
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from fbl_drake.diagrams.linearizing_law import SetPlantParameters, SetPlantState
from fbl_drake.diagrams.simulation import ConfigureSimulator
from fbl_drake.diagrams.training_diagram import BLOCK_FORMS
from fbl_drake.experiments.config import PAPER_RBF_BASIS, load_config
from fbl_drake.experiments.train_job import build_problem, format_figures
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.python_callbacks import PythonCallbacks
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plant_interface import PlantInputPort, PlantStatePort

#: (name, overrides, rollouts, noise std in units of the input scale): each benchmark's
#: system, learner and basis.
SYSTEMS = [
    ("double_pendulum", ["system=double-pendulum", "learner=reinforce", *PAPER_RBF_BASIS], 50, 3.0),
    ("quadrotor", ["system=quadrotor", "learner=least-squares"], 50, 0.5),
    ("arm", ["system=arm", "learner=least-squares"], 100, 0.5),
]


def HeldInputTrajectory(u: np.ndarray, dt: float) -> PiecewisePolynomial:
    """u_k on [(k - 1/2) dt, (k + 1/2) dt) (u_0 from t = 0), so that a ZeroOrderHold sampling
    it at t_k = k dt reads u_k whatever the round-off of the sample times.

    Args:
        u: (N, m) held inputs.
        dt: the hold period.
    """
    N = len(u)
    breaks = np.concatenate([[0.0], (np.arange(1, N) - 0.5) * dt, [N * dt]])
    return PiecewisePolynomial.ZeroOrderHold(breaks, np.vstack([u, u[-1:]]).T)


class PlantFloor:
    """The plant alone behind a ``TrajectorySource`` of the held inputs and a hold at dt,
    simulated with the training worker's integrator settings.

    Args:
        problem: the learning problem whose true plant is simulated.
    """

    def __init__(self, problem: LinearizationProblem):
        factory = problem.factory
        self.dt, self.num_steps = problem.reference.dt, problem.num_steps
        builder = DiagramBuilder()
        self.plant = builder.AddNamedSystem("plant", factory.make_plant(factory.true_params()))
        m = PlantInputPort(self.plant).size()
        zeros = np.zeros((self.num_steps, m))
        self.source = builder.AddNamedSystem(
            "u", TrajectorySource(HeldInputTrajectory(zeros, self.dt))
        )
        zoh = builder.AddNamedSystem("zoh", ZeroOrderHold(self.dt, m))
        builder.Connect(self.source.get_output_port(), zoh.get_input_port())
        builder.Connect(zoh.get_output_port(), PlantInputPort(self.plant))
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.accuracy = problem.integrator_accuracy
        self.context = self.simulator.get_mutable_context()
        self.default = self.diagram.CreateDefaultContext()
        parameters = factory.plant_parameters(factory.true_params())
        SetPlantParameters(
            self.plant, self.plant.GetMyMutableContextFromRoot(self.default), parameters
        )
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)

    def run(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Simulate one rollout from x0 under the held inputs u (N, m); the final state."""
        self.context.SetTimeStateAndParametersFrom(self.default)
        SetPlantState(self.plant, self.plant_context, x0)
        self.source.UpdateTrajectory(HeldInputTrajectory(u, self.dt))
        ConfigureSimulator(self.simulator, self.accuracy)
        self.simulator.Initialize()
        self.simulator.AdvanceTo(self.num_steps * self.dt)
        return PlantStatePort(self.plant).Eval(self.plant_context)


def _workers(overrides: list[str], blocks: str) -> tuple[LinearizationProblem, dict]:
    """The problem (of ``blocks``) and a serial worker of each block form, and of
    ``blocks`` without the learned correction (``no_correction``)."""
    workers = {}
    for form in BLOCK_FORMS:
        problem = build_problem(load_config(overrides=[*overrides, f"workers.blocks={form}"]))
        workers[form] = problem.make_worker()
        if form == blocks:
            workers["no_correction"], chosen = problem.make_worker("nominal"), problem
    return chosen, workers


def python_calls(worker, theta, requests: RolloutRequests, dt: float) -> dict[str, float]:
    """The Python functions Drake enters in a batch (``PythonCallbacks``): per rollout,
    and how many came between the holds (at no sample time)."""
    with PythonCallbacks(worker.context) as calls:
        worker.collect_shard(theta, requests)
    return {
        "python_calls_per_rollout": len(calls.records) / requests.num_rollouts,
        "python_calls_between_holds": calls.between_samples(dt),
    }


def measure(
    name: str,
    overrides: list[str],
    num_rollouts: int,
    noise_std: float,
    repeats: int,
    blocks: str,
) -> dict[str, float]:
    """The figures of one system (module docstring)."""
    problem, workers = _workers(overrides, blocks)
    rng = np.random.default_rng(0)
    requests = RolloutRequests.sample(
        rng, problem.state_box, num_rollouts, problem.num_steps, problem.num_inputs,
        noise_std * problem.input_scale, problem.virtual_input_radius,
        num_outputs=problem.num_outputs,
    )  # fmt: skip
    theta = problem.parameterization.initial_parameters()
    batch = workers[blocks].collect_shard(theta, requests)
    assert batch.valid.all(), f"{name}: a benchmark rollout diverged"
    floor = PlantFloor(problem)

    def run_floor() -> np.ndarray:
        return np.array([floor.run(x0, u) for x0, u in zip(requests.x0, batch.u, strict=True)])

    final = run_floor()
    n = batch.x.shape[2]
    error = float(np.max(np.abs(final[:, :n] - batch.x[:, -1])))
    times = {form: [] for form in (*workers, "plant")}
    for _ in range(repeats):
        for form in times:
            start = time.process_time()
            if form == "plant":
                run_floor()
            else:
                workers[form].collect_shard(None if form == "no_correction" else theta, requests)
            times[form].append((time.process_time() - start) / num_rollouts * 1e3)
    plant = np.array(times["plant"])

    def ratio(form: str) -> float:
        return float(np.median(np.array(times[form]) / plant))

    figures = {
        f"{name}_rollout_ms": statistics.median(times[blocks]),
        f"{name}_plant_ms": statistics.median(times["plant"]),
        f"{name}_rollout_over_plant": ratio(blocks),
        f"{name}_floor_state_error": error,
    }
    for form in (*BLOCK_FORMS, "no_correction"):
        figures[f"{name}_{form}_rollout_ms"] = statistics.median(times[form])
        figures[f"{name}_{form}_rollout_over_plant"] = ratio(form)
    calls = python_calls(workers[blocks], theta, requests, problem.reference.dt)
    return figures | {f"{name}_{key}": value for key, value in calls.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes: checks the script runs")
    parser.add_argument("--repeats", type=int, default=9, help="interleaved repeats")
    parser.add_argument(
        "--blocks",
        choices=BLOCK_FORMS,
        default=load_config().workers.blocks,
        help="the forms whose figures are *_rollout_ms (default: the configuration's)",
    )
    parser.add_argument("--only", action="append", choices=[s[0] for s in SYSTEMS])
    args = parser.parse_args()
    repeats = 2 if args.quick else args.repeats
    for name, overrides, rollouts, noise_std in SYSTEMS:
        if args.only and name not in args.only:
            continue
        rollouts = 4 if args.quick else rollouts
        figures = measure(name, overrides, rollouts, noise_std, repeats, args.blocks)
        print(format_figures(figures), flush=True)


if __name__ == "__main__":
    main()
