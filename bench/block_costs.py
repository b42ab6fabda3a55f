"""What each block of the training diagram costs a rollout, in its Python and its C++ form.
Prints one ``name: value`` per line.

    python bench/block_costs.py            # the three systems, 15 paired repeats
    python bench/block_costs.py --quick    # tiny sizes, to check the script runs

A block's cost is measured without touching the dynamics: the training diagram with a
duplicate of the block, fed the same inputs and read at the same times (through an extra
``ZeroOrderHold`` at dt, as the hold reads the law; through an extra logger for the loss),
against the same diagram with that extra hold or logger on the original block's output (a
cached read: no extra Calc). Both are timed in turn in every repeat on the rollouts of
``bench/floor.py``; ``<system>_<form>_<block>_ms`` is the median of the paired differences,
CPU ms per rollout. ``<system>_leaf_ms`` is what one C++ leaf costs a rollout for being in
the diagram: ten ``MatrixGain``\\ s on the plant's state added to the floor (the plant
alone, ``bench/floor.py``), over ten. ``<system>_structure_ms`` and
``<system>_structure_over_plant``: the floor with the rest of the C++ form's diagram beside
it (the tables, the nominal law's C++ form, the adders, the second hold, xi, the loss and
the one logger of a ``Multiplexer``), every Python block (the correction; a derived law or
xi) a ``ConstantVectorSource`` of its size: what Drake charges for the diagram's structure
alone, a bound under the ratio whatever runs in Python.
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    LogVectorOutput,
    MatrixGain,
    Multiplexer,
    ZeroOrderHold,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))

from floor import SYSTEMS, PlantFloor

from fbl_drake.diagrams.training_diagram import BLOCK_FORMS
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem, format_figures
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plant_interface import PlantStatePort
from fbl_drake.systems.held_table_source import HeldTableSource
from fbl_drake.systems.learned_correction import LearnedCorrection
from fbl_drake.systems.loss_logger import LossLogger
from fbl_drake.systems.loss_residual import LossResidual
from fbl_drake.systems.sample_sequence_source import SampleSequenceSource

BLOCKS = ("v_table", "w_table", "nominal_law", "correction", "loss")
#: The output a hold reads of the blocks with more than one.
OUTPUTS = {"nominal_law": "u", "correction": "delta_u"}


def _duplicate(builder, block: str, form: str, problem: LinearizationProblem):
    """The duplicate of ``block`` in ``form``, its inputs connected: its output port."""
    systems = {system.get_name(): system for system in builder.GetSystems()}
    x = PlantStatePort(systems["plant"])
    v = systems["virtual_input"].get_output_port()
    dt, steps = problem.reference.dt, problem.num_steps
    if block in ("v_table", "w_table"):
        size = (problem.num_outputs if block == "v_table" else problem.num_inputs,)
        table = HeldTableSource if form == "drake" else SampleSequenceSource
        return builder.AddSystem(table(*size, steps, dt)).get_output_port()
    if block == "loss":
        loss = LossResidual if form == "drake" else LossLogger
        duplicate = builder.AddSystem(loss(problem.reference))
        builder.Connect(systems["xi"].get_output_port(0), duplicate.GetInputPort("xi"))
        builder.Connect(v, duplicate.GetInputPort("v"))
        return duplicate.get_output_port()
    if block == "nominal_law":
        controller = problem.make_controller("nominal")
        duplicate = (controller.MakeDrakeForm() if form == "drake" else None) or controller
    else:
        duplicate = LearnedCorrection(problem.parameterization)
    builder.AddSystem(duplicate)
    builder.Connect(x, duplicate.GetInputPort("x"))
    builder.Connect(v, duplicate.GetInputPort("v"))
    return duplicate.GetOutputPort(OUTPUTS[block])


def _original(builder, block: str):
    systems = {system.get_name(): system for system in builder.GetSystems()}
    name = {
        "v_table": "virtual_input",
        "w_table": "exploration_noise",
        "nominal_law": "linearizing_law/nominal",
        "correction": "linearizing_law/correction",
        "loss": "loss",
    }[block]
    output = OUTPUTS.get(block)
    return systems[name].GetOutputPort(output) if output else systems[name].get_output_port()


def _with_build_hook(hook: Callable, make: Callable):
    """``make()`` with ``hook(builder)`` run before the top-level diagram's Build."""
    build = DiagramBuilder.Build

    def hooked(builder):
        if any(system.get_name() == "plant" for system in builder.GetSystems()):
            hook(builder)
        return build(builder)

    DiagramBuilder.Build = hooked
    try:
        return make()
    finally:
        DiagramBuilder.Build = build


def _worker(problem: LinearizationProblem, block: str, form: str, duplicate: bool):
    def hook(builder):
        port = (_duplicate if duplicate else lambda b, k, *_: _original(b, k))(
            builder, block, form, problem
        )
        if block == "loss":
            LogVectorOutput(port, builder, problem.reference.dt)
        else:
            hold = builder.AddSystem(ZeroOrderHold(problem.reference.dt, port.size()))
            builder.Connect(port, hold.get_input_port())

    return _with_build_hook(hook, problem.make_worker)


def _timed(run: Callable, count: int) -> float:
    start = time.process_time()
    run()
    return (time.process_time() - start) / count * 1e3


def measure(name, overrides, noise_std, num_rollouts, repeats) -> dict[str, float]:
    """The figures of one system (module docstring)."""
    problems = {
        form: build_problem(load_config(overrides=[*overrides, f"workers.blocks={form}"]))
        for form in BLOCK_FORMS
    }
    problem = problems["python"]
    requests = RolloutRequests.sample(
        np.random.default_rng(0), problem.state_box, num_rollouts, problem.num_steps,
        problem.num_inputs, noise_std * problem.input_scale, problem.virtual_input_radius,
        num_outputs=problem.num_outputs,
    )  # fmt: skip
    theta = problem.parameterization.initial_parameters()
    runs = {}
    for form in BLOCK_FORMS:
        for block in BLOCKS:
            if block == "correction" and form == "drake":
                continue  # the same Python block in both forms
            for duplicate in (False, True):
                worker = _worker(problems[form], block, form, duplicate)
                runs[form, block, duplicate] = lambda w=worker: w.collect_shard(theta, requests)
    held = runs["python", "loss", False]().u
    floor = PlantFloor(problem)
    gains = _with_build_hook(
        lambda b: [
            b.Connect(
                PlantStatePort(floor_plant(b)),
                b.AddSystem(MatrixGain(np.eye(requests.x0.shape[1]))).get_input_port(),
            )
            for _ in range(10)
        ],
        lambda: PlantFloor(problem),
    )

    def floor_run(f):
        return lambda: [f.run(x0, u) for x0, u in zip(requests.x0, held, strict=True)]

    structure = _with_build_hook(
        lambda b: _add_structure(b, problems["drake"]), lambda: PlantFloor(problem)
    )
    runs["floor"], runs["floor_with_gains"] = floor_run(floor), floor_run(gains)
    runs["floor_with_structure"] = floor_run(structure)
    times = {key: [] for key in runs}
    for _ in range(repeats):
        for key, run in runs.items():
            times[key].append(_timed(run, num_rollouts))
    figures = {}
    for (form, block, duplicate), samples in ((k, v) for k, v in times.items() if len(k) == 3):
        if duplicate:
            base = np.array(times[form, block, False])
            figures[f"{name}_{form}_{block}_ms"] = float(np.median(np.array(samples) - base))
    extra = np.array(times["floor_with_gains"]) - np.array(times["floor"])
    figures[f"{name}_leaf_ms"] = float(np.median(extra)) / 10
    with_structure = np.array(times["floor_with_structure"])
    figures[f"{name}_structure_ms"] = float(np.median(with_structure))
    figures[f"{name}_structure_over_plant"] = float(np.median(with_structure / times["floor"]))
    return figures


def _add_structure(builder, problem: LinearizationProblem) -> None:
    """The C++ form's blocks beside the floor's plant (module docstring): fed by its state,
    feeding nothing the plant reads."""
    systems = {system.get_name(): system for system in builder.GetSystems()}
    x = PlantStatePort(systems["plant"])
    dt, steps, m, q = (
        problem.reference.dt,
        problem.num_steps,
        problem.num_inputs,
        problem.num_outputs,
    )
    v = builder.AddSystem(HeldTableSource(q, steps, dt)).get_output_port()
    w = builder.AddSystem(HeldTableSource(m, steps, dt)).get_output_port()
    nominal = problem.make_controller("nominal").MakeDrakeForm()
    if nominal is None:
        u_m = builder.AddSystem(ConstantVectorSource(np.zeros(m))).get_output_port()
    else:
        builder.AddSystem(nominal)
        builder.Connect(x, nominal.GetInputPort("x"))
        builder.Connect(v, nominal.GetInputPort("v"))
        u_m = nominal.GetOutputPort("u")
    ports = [u_m, builder.AddSystem(ConstantVectorSource(np.zeros(m))).get_output_port(), w]
    u_hat, u = builder.AddSystem(Adder(2, m)), builder.AddSystem(Adder(2, m))
    for i in range(2):
        builder.Connect(ports[i], u_hat.get_input_port(i))
    builder.Connect(u_hat.get_output_port(), u.get_input_port(0))
    builder.Connect(w, u.get_input_port(1))
    held = builder.AddSystem(ZeroOrderHold(dt, m))
    builder.Connect(u_hat.get_output_port(), held.get_input_port())
    matrix = problem.xi_map.xi_matrix
    if matrix is None:
        xi = builder.AddSystem(ConstantVectorSource(np.zeros(problem.reference.num_xi)))
    else:
        xi = builder.AddSystem(MatrixGain(np.asarray(matrix)))
        builder.Connect(x, xi.get_input_port())
    loss = builder.AddSystem(LossResidual(problem.reference))
    builder.Connect(xi.get_output_port(), loss.GetInputPort("xi"))
    builder.Connect(v, loss.GetInputPort("v"))
    logged = [x, held.get_output_port(), u.get_output_port(), loss.get_output_port()]
    stack = builder.AddSystem(Multiplexer([port.size() for port in logged]))
    for i, port in enumerate(logged):
        builder.Connect(port, stack.get_input_port(i))
    LogVectorOutput(stack.get_output_port(), builder, dt)


def floor_plant(builder):
    return next(system for system in builder.GetSystems() if system.get_name() == "plant")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes: checks the script runs")
    parser.add_argument("--repeats", type=int, default=15, help="paired repeats")
    parser.add_argument("--only", action="append", choices=[s[0] for s in SYSTEMS])
    args = parser.parse_args()
    for name, overrides, rollouts, noise_std in SYSTEMS:
        if args.only and name not in args.only:
            continue
        figures = measure(
            name, overrides, noise_std, 4 if args.quick else 40, 2 if args.quick else args.repeats
        )
        print(format_figures(figures), flush=True)
        del rollouts


if __name__ == "__main__":
    main()
