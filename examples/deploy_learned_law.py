"""A run's learned law taken out of the library and placed in a diagram written by hand.

What it shows: ``LoadLearnedLaw(run_dir)`` returns a run's linearizing law, the nominal
controller and its learned correction, as one Drake System with ports ``x`` and ``v`` and
output ``u``. The script trains a short least-squares run on the double pendulum (or takes
the run given with ``--run``), then builds its own diagram from Drake parts: the true
double pendulum (``MakeDoublePendulumPlant`` from ``fbl_drake.plants``), a
``ZeroOrderHold`` at the run's dt, the loaded law, and an outer loop of its own, a PD law
on the output with the reference's acceleration fed forward (v = y_d'' + Kd (y_d' - q') +
Kp (y_d - q), from Drake's ``Sine``, ``MatrixGain`` and ``Adder``). It simulates the
diagram with the learned law and with the nominal one (``LoadLearnedLaw(run_dir,
"nominal")``), prints both RMS tracking errors, plots the joint angles against the
reference and renders the diagram.

Run: ``python examples/deploy_learned_law.py [--run RUN_DIR] [--quick] [--output DIR]``
(about 30 s on 2 cores; ``--quick`` or ``FBL_EXAMPLES_QUICK=1``: a few seconds).
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import (  # noqa: E402
    Adder,
    LogVectorOutput,
    MatrixGain,
    Sine,
    ZeroOrderHold,
)

from fbl_drake.cli import example_parser  # noqa: E402
from fbl_drake.diagrams.render import RenderDiagram  # noqa: E402
from fbl_drake.experiments import LoadLearnedLaw  # noqa: E402
from fbl_drake.experiments.config import (  # noqa: E402
    EvaluationConfig,
    ExperimentConfig,
    PolynomialConfig,
    TrackingConfig,
)
from fbl_drake.experiments.train_job import load_run, run_training  # noqa: E402
from fbl_drake.learning.least_squares import LeastSquaresConfig  # noqa: E402
from fbl_drake.plants import DoublePendulumParams, MakeDoublePendulumPlant  # noqa: E402

AMPLITUDE, FREQUENCY = 0.5, 1.0  # the reference y_d = A sin(w t) on both joints (rad, rad/s)
KP, KD = 16.0, 8.0  # the outer loop's gains: a double pole at s = -4


def train(run_dir: Path, quick: bool) -> Path:
    """A short least-squares run on the double pendulum (the nominal model's masses and
    lengths are half the true ones)."""
    config = ExperimentConfig(
        system="double-pendulum",
        learner=LeastSquaresConfig(rounds=2, rollouts_per_round=100 if quick else 1000),
        basis=PolynomialConfig(degree=2),
        evaluation=EvaluationConfig(num_samples=100 if quick else 1000),
        tracking=TrackingConfig(duration=2.0 if quick else 10.0),
    ).validate()
    resume = (run_dir / "checkpoint.pt").exists()
    run_training(config, run_dir, resume=resume, progress=False, render=False)
    return run_dir


def build_diagram(law, dt: float):
    """The user's diagram: plant <- hold <- law <- PD outer loop on the plant's output."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", MakeDoublePendulumPlant(DoublePendulumParams()))
    law = builder.AddNamedSystem("learned_law", law)
    hold = builder.AddNamedSystem("zoh", ZeroOrderHold(dt, 2))
    reference = builder.AddNamedSystem(
        "reference", Sine(np.full(2, AMPLITUDE), np.full(2, FREQUENCY), np.zeros(2))
    )
    # v = y_d'' + Kp y_d + Kd y_d' - [Kp I, Kd I] x
    feedback = builder.AddNamedSystem(
        "pd", MatrixGain(-np.hstack([KP * np.eye(2), KD * np.eye(2)]))
    )
    kp = builder.AddNamedSystem("kp_y_d", MatrixGain(KP * np.eye(2)))
    kd = builder.AddNamedSystem("kd_y_d_rate", MatrixGain(KD * np.eye(2)))
    v = builder.AddNamedSystem("v", Adder(4, 2))
    state = plant.get_state_output_port()
    builder.Connect(state, feedback.get_input_port())
    builder.Connect(reference.get_output_port(0), kp.get_input_port())
    builder.Connect(reference.get_output_port(1), kd.get_input_port())
    for i, port in enumerate(
        (feedback.get_output_port(), kp.get_output_port(), kd.get_output_port(),
         reference.get_output_port(2))
    ):  # fmt: skip
        builder.Connect(port, v.get_input_port(i))
    builder.Connect(state, law.GetInputPort("x"))
    builder.Connect(v.get_output_port(), law.GetInputPort("v"))
    builder.Connect(law.GetOutputPort("u"), hold.get_input_port())
    builder.Connect(hold.get_output_port(), plant.get_actuation_input_port())
    x_log = LogVectorOutput(state, builder, dt)
    y_d_log = LogVectorOutput(reference.get_output_port(0), builder, dt)
    return builder.Build(), x_log, y_d_log


def simulate(law, dt: float, duration: float):
    """Times, joint angles and reference of the user's diagram from rest on the reference."""
    diagram, x_log, y_d_log = build_diagram(law, dt)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant = diagram.GetSubsystemByName("plant")
    # Start on the reference: q = y_d(0) = 0, q' = y_d'(0) = A w.
    rate = AMPLITUDE * FREQUENCY
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context), [0, 0, rate, rate])
    simulator.AdvanceTo(duration)
    x, y_d = x_log.FindLog(context), y_d_log.FindLog(context)
    return diagram, x.sample_times(), x.data()[:2].T, y_d.data().T


def main(argv=None) -> None:
    parser = example_parser(
        __doc__,
        "runs/examples/deploy_learned_law",
        "a short run and a 4 s simulation (the smoke test budget)",
    )
    parser.add_argument(
        "--run", type=Path, help="a double-pendulum run folder (default: train one)"
    )
    args = parser.parse_args(argv)
    run_dir = args.run or train(args.output / "run", args.quick)
    config = load_run(run_dir)[0]
    duration = 4.0 if args.quick else 10.0

    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for controller, style in (("nominal", "--"), ("learned", "-")):
        law = LoadLearnedLaw(run_dir, controller)
        diagram, times, q, y_d = simulate(law, config.dt, duration)
        rms = float(np.sqrt(np.mean((q - y_d) ** 2)))
        print(f"tracking_rms_{controller}: {rms:.6g}")
        for j, ax in enumerate(axes):
            ax.plot(times, q[:, j], style, lw=1.5, label=f"{controller} (RMS {rms:.3g} rad)")
    for j, ax in enumerate(axes):
        ax.plot(times, y_d[:, j], "k:", lw=1, label="reference")
        ax.set_ylabel(f"q{j + 1} [rad]")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title("the run's law in a hand-written diagram (PD outer loop, ZOH at dt)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    args.output.mkdir(parents=True, exist_ok=True)
    figure = args.output / "deployed_tracking.png"
    fig.savefig(figure, dpi=120)
    plt.close(fig)
    diagram_path = RenderDiagram(diagram, args.output / "deployed_diagram.svg", max_depth=1)
    print(f"run folder: {run_dir}")
    print(f"figure: {figure}")
    print(f"diagram: {diagram_path}")


if __name__ == "__main__":
    main()
