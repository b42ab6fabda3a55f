"""Train from Python without the CLI: a config built in code, a callback, a learning curve.

What it shows: an ``ExperimentConfig`` assembled from its dataclasses (the least-squares
learner on the double pendulum, many small rounds of rollouts, a well-conditioned basis:
polynomials of degree 2 in sin q, cos q, q'), validated, and run by
``run_training``, the function behind ``python -m fbl_drake train``. The ``callback``
argument is called after every epoch with the learner and that epoch's metrics: here it
records the normalised batch loss (l-bar of the batch, collected with the previous
round's correction and exploration noise, over the nominal controller's) and the held-out
one (noise-free, the current correction), and stops training early, by returning False,
once the held-out loss is below a target. The recorded
curve is plotted with matplotlib; the run folder (config, checkpoint, metrics.jsonl,
evaluation, figures) is what the CLI writes, so ``python -m fbl_drake track RUN_DIR``
works on it.

Run: ``python examples/train_from_python.py [--quick] [--output DIR]`` (about 30 s on
2 cores; ``--quick`` or ``FBL_EXAMPLES_QUICK=1``: 2 rounds, a few seconds).
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fbl_drake.cli import example_parser  # noqa: E402
from fbl_drake.experiments.config import (  # noqa: E402
    EvaluationConfig,
    ExperimentConfig,
    PolynomialConfig,
    TrackingConfig,
)
from fbl_drake.experiments.train_job import format_figures, run_training  # noqa: E402
from fbl_drake.learning.least_squares import LeastSquaresConfig  # noqa: E402


class EarlyStop:
    """A training callback: records each epoch's normalised batch and held-out losses and
    returns False (stop) once the held-out loss is below ``target``."""

    def __init__(self, target: float):
        self.target = target
        self.epochs: list[int] = []
        self.losses: list[float] = []
        self.heldout: list[tuple[int, float]] = []

    def __call__(self, learner, metrics: dict[str, float]) -> bool:
        self.epochs.append(learner.epoch)
        self.losses.append(metrics["normalised_batch_loss"])
        if "heldout_normalised" in metrics:  # on the rounds the job evaluated
            self.heldout.append((learner.epoch, metrics["heldout_normalised"]))
        return not (self.heldout and self.heldout[-1][1] < self.target)


def main(argv=None) -> None:
    parser = example_parser(
        __doc__, "runs/examples/train_from_python", "two rounds (the smoke test budget)"
    )
    args = parser.parse_args(argv)

    epochs = 2 if args.quick else 30
    config = ExperimentConfig(
        system="double-pendulum",
        seed=0,
        nominal_scale=0.5,
        learner=LeastSquaresConfig(rounds=epochs, rollouts_per_round=10),
        basis=PolynomialConfig(degree=2),
        evaluation=EvaluationConfig(num_samples=200, every=1),  # held out every round
        tracking=TrackingConfig(duration=2.0 if args.quick else 10.0),
        checkpoint_every=25,
    ).validate()

    stopper = EarlyStop(target=1e-3)
    run_dir = args.output / "run"
    result = run_training(
        config, run_dir, resume=(run_dir / "checkpoint.pt").exists(), progress=False,
        render=False, callback=stopper,
    )  # fmt: skip

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(stopper.epochs, stopper.losses, lw=1.5, label="batch (with exploration)")
    ax.semilogy(*zip(*stopper.heldout, strict=True), "o-", ms=4, label="held out")
    ax.axhline(stopper.target, color="k", ls="--", lw=1, label="stop target")
    ax.set_xlabel("round")
    ax.set_ylabel("l-bar / nominal l-bar")
    ax.set_title(f"least squares, double pendulum ({len(stopper.epochs)} of {epochs} rounds)")
    ax.legend()
    fig.tight_layout()
    curve = args.output / "learning_curve.png"
    fig.savefig(curve, dpi=120)
    plt.close(fig)

    print(f"run folder: {result.run_dir}")
    print(f"figure: {curve}")
    print(f"rounds_run: {len(stopper.epochs)}")
    print(f"stopped_early: {len(stopper.epochs) < epochs}")
    print(format_figures(result.summary()))


if __name__ == "__main__":
    main()
