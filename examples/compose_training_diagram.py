"""Compose the training diagram by hand from the blocks, simulate one rollout, print l-bar_k.

What it shows: the paper's Fig. 1 as a Drake Diagram, wired by ``BuildTrainingDiagram``
from the blocks a plant family provides: the true plant (a MultibodyPlant of the double
pendulum), the nominal linearizing controller of the rough model (masses and lengths
at half the true ones), xi(x) of the true plant, the sampled reference model (a chain of
integrators per output, discretised exactly at dt) and a learned correction (a
polynomial basis, theta = 0). One rollout: x_0 set in the plant's context, the virtual
inputs v_k written into the ``virtual_input`` table, ``AdvanceTo(N dt)``; the loss logger
then holds l-bar_k = |B v_k - (xi_{k+1} - A xi_k)|^2 for k = 0..N-1. The same rollout with
the true model's controller (the *ideal* one) scores l-bar near zero (what is left is
the integrator's error). The diagram is
rendered to SVG (Graphviz) or, without Graphviz, to DOT text.

Run: ``python examples/compose_training_diagram.py [--output DIR]``.
"""

import shutil

import numpy as np
from pydrake.systems.analysis import Simulator

from fbl_drake.bases import make_parameterization
from fbl_drake.cli import example_parser
from fbl_drake.diagrams.render import RenderDiagram
from fbl_drake.diagrams.training_diagram import BuildTrainingDiagram, TrainingDiagram
from fbl_drake.linearization import ReferenceModel
from fbl_drake.plants import DoublePendulumFactory


def rollout_losses(training: TrainingDiagram, x0: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Simulate one rollout of ``training`` from ``x0`` with the virtual inputs ``v``
    (one row per step) and no exploration noise; return l-bar_0..l-bar_{N-1}."""
    simulator = Simulator(training.diagram)
    context = simulator.get_mutable_context()
    training.plant.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
    training.virtual_input.SetTable(training.virtual_input.GetMyContextFromRoot(context), v)
    simulator.AdvanceTo(training.num_steps * training.reference.dt)
    # The logger samples at t_0..t_N; l-bar_k is emitted at t_{k+1} (t_0 holds no loss yet).
    return training.loggers["loss"].FindLog(context).data()[0, 1:]


def main(argv=None) -> None:
    # The smoke tests pass --quick (or FBL_EXAMPLES_QUICK=1); this example is quick anyway.
    parser = example_parser(__doc__, "runs/examples/compose", "no effect: already quick")
    args = parser.parse_args(argv)

    factory = DoublePendulumFactory()
    rng = np.random.default_rng(0)
    dt, num_steps = 0.05, 5
    samples = factory.default_state_box().sample(rng, 2048)
    correction = make_parameterization(
        "polynomial",
        samples,
        factory.angle_indices,
        factory.num_inputs,  # m, the size of Delta u
        rng,
        num_outputs=factory.num_outputs,  # q, the size of v (m >= q)
        degree=2,
        cos_degree=None,
    )
    x0 = np.array([0.3, -0.2, 0.0, 0.0])  # (q1, q2, q1', q2')
    v = np.full((num_steps, factory.num_outputs), 0.5)

    losses = {}
    for name, model in (
        ("nominal", factory.nominal_params(0.5)),
        ("ideal", factory.true_params()),
    ):
        training = BuildTrainingDiagram(
            plant=factory.make_plant(factory.true_params()),  # the real plant
            controller=factory.make_controller(model),  # from the rough (or true) model
            xi=factory.xi_map(),  # xi(x) of the real plant
            reference=ReferenceModel(factory.relative_degree, dt=dt),
            num_steps=num_steps,
            parameterization=correction,  # theta = 0: no correction yet
        )
        losses[name] = rollout_losses(training, x0, v)
        if name == "nominal":
            fmt = "svg" if shutil.which("dot") else "dot"
            path = RenderDiagram(training.diagram, args.output / f"training_diagram.{fmt}")
            print(f"diagram: {path}")
            print("subsystems:", ", ".join(s.get_name() for s in training.diagram.GetSystems()))

    for name, values in losses.items():
        print(f"{name} l-bar_k:", " ".join(f"{value:.4g}" for value in values))
    print(f"nominal_mean_loss: {losses['nominal'].mean():.6g}")
    print(f"ideal_mean_loss: {losses['ideal'].mean():.6g}")


if __name__ == "__main__":
    main()
