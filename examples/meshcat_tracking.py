"""The quadrotor tracking its figure-eight, as a Meshcat animation (any drawn family).

What it shows: a plant family trained from a config built in code (least squares on the
quadrotor's degree-3 polynomial basis, nominal mass and inertias at 60 %), then the
tracking diagram (reference -> LQR tracking law on the reference model -> linearizing law
-> hold -> plant) run with the ideal, nominal and learned controllers on the family's
default reference (the quadrotor: a figure-eight for 20 s). The learned controller's run
is replayed into Drake's Meshcat (served on loopback only), recorded, and saved with
``Meshcat.StaticHtml()`` as one self-contained HTML file: open it in a browser, no server
needed. The desired path is drawn beside the plant, a green marker on the desired
position. The tracking plots and the 3-D path are written beside it.

``--system`` picks any plant family with a Meshcat drawing
(``fbl_drake.experiments.animation.DRAWINGS``): ``double-pendulum`` tracks its sinusoid,
``arm`` (Baxter's right arm, least squares on 150 RBFs from 6,000 one-step rollouts, a few
minutes) its square-wave set points.

Run: ``python examples/meshcat_tracking.py [--system quadrotor] [--quick] [--output DIR]``
(about a minute for the quadrotor; ``--quick`` or ``FBL_EXAMPLES_QUICK=1``: a tiny training
budget and a 2 s run).
"""

from fbl_drake.cli import example_parser
from fbl_drake.experiments.animation import DRAWINGS, write_tracking_animation
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import track_all
from fbl_drake.experiments.train_job import build_problem, make_learner, write_tracking_figures
from fbl_drake.plants import PLANT_FACTORIES


def main(argv=None) -> None:
    parser = example_parser(
        __doc__,
        "runs/examples/meshcat_tracking",
        "a tiny training budget and a 2 s run (the smoke test's)",
    )
    drawn = sorted(set(DRAWINGS) & set(PLANT_FACTORIES))
    parser.add_argument("--system", choices=drawn, default="quadrotor")
    args = parser.parse_args(argv)
    output = args.output / args.system
    output.mkdir(parents=True, exist_ok=True)

    overrides = [f"system={args.system}", "learner=least-squares"]
    if args.system == "arm":
        # 3 x 2,000 one-step rollouts rather than the arm's 125,000 transitions.
        overrides += ["learner.rollouts_per_round=2000"]
    if args.quick:
        overrides += [
            "learner.rounds=1",
            "learner.rollouts_per_round=20",
            "basis.degree=1",  # least squares' basis is polynomial on every system
            "basis.num_state_samples=200",
            "evaluation.num_samples=20",
            "tracking.duration=2.0",
        ]
    config = load_config(overrides=overrides)
    problem = build_problem(config)
    print(f"training {config.learner_name} on {args.system}: {config.learner}")
    learner = make_learner(config, problem)
    learner.learn()

    results = track_all(problem, learner.theta, config.tracking)
    for name, result in results.items():
        print(f"tracking_rms_{name}: {result.rms_error:.6g}")
    stem = output / f"tracking_{config.tracking.reference.name}"
    for path in write_tracking_figures(problem, config, results, stem):
        print(f"figure: {path}")
    html = write_tracking_animation(problem.factory, results["learned"], stem.with_suffix(".html"))
    print(f"animation: {html}")


if __name__ == "__main__":
    main()
