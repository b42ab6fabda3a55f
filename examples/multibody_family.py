"""A family from a model file: Drake's Acrobot.urdf, its elbow trained and tracked.

What it shows: any URDF or SDF as a plant family, with no subclass and no rewritten model
text. ``MultibodyFamily`` parses the file into a MultibodyPlant (the true plant); the
nominal model is the same plant with every body's mass times the problem's nominal scale,
0.5, written into a Context through Drake's ``RigidBody.SetSpatialInertiaInBodyFrame``
(``scaled=("masses",)`` keeps each body's rotational inertia about its centre of mass, as
rewriting the URDF's ``<mass>`` would). The output is the elbow, the acrobot's one actuated
joint: y = elbow angle, relative degree 2 (derived); the shoulder is the zero dynamics,
left free by the law and bounded during tracking (``internal_bounds``). The library derives
the linearization of both models from the plant's own dynamics, least squares fits a
polynomial correction from rollouts of the true plant, evaluation scores it on held-out
(x, v), and ideal, nominal and learned controllers track elbow_d = 0.5 sin t from hanging.

Run: ``python examples/multibody_family.py [--quick] [--output DIR]`` (about 3 s;
``--quick`` or ``FBL_EXAMPLES_QUICK=1``: one round of least squares, a 5 s tracking run).
"""

import math

from pydrake.common import FindResourceOrThrow

from fbl_drake.cli import example_parser
from fbl_drake.experiments.config import (
    EvaluationConfig,
    PolynomialConfig,
    SinusoidConfig,
    TrackingConfig,
)
from fbl_drake.experiments.evaluation import Evaluator, track_all
from fbl_drake.experiments.figures import plot_tracking
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.plants import MultibodyFamily, StateBox


def main(argv=None) -> None:
    parser = example_parser(__doc__, "runs/examples/multibody_family")
    args = parser.parse_args(argv)

    rounds, duration = (1, 5.0) if args.quick else (2, 10.0)  # the smoke test's budget

    # The user code: the family, training, evaluation and tracking (14 lines).
    factory = MultibodyFamily(
        FindResourceOrThrow("drake/examples/acrobot/Acrobot.urdf"),
        output=("elbow",),  # y = the elbow angle; the shoulder is the zero dynamics
        state_box=StateBox(low=(-1.5, -1.5, -3.0, -3.0), high=(1.5, 1.5, 3.0, 3.0)),
        scaled=("masses",),  # the nominal model: every mass times the nominal scale
        internal_bounds=((-math.pi / 2, math.pi / 2), (-2 * math.pi, 2 * math.pi)),
    )
    basis = PolynomialConfig(degree=3)
    problem = LinearizationProblem(factory, 0.5, dt=0.05, num_steps=5, parameterization=basis)
    learner = LeastSquares(problem, LeastSquaresConfig(rounds, rollouts_per_round=300), seed=0)
    learner.learn()
    evaluation = Evaluator(problem, EvaluationConfig(num_samples=300)).evaluate(learner.theta)
    tracking = TrackingConfig(SinusoidConfig(amplitude=0.5), duration)
    results = track_all(problem, learner.theta, tracking)
    # The end of the user code.

    print(f"derived relative degree: {factory.relative_degree}")
    for name, value in evaluation.figures().items():
        print(f"{name}: {value:.6g}")
    for name, result in results.items():
        print(f"tracking_rms_{name}: {result.rms_error:.6g}")
    shoulder = max(abs(v) for v in results["learned"].internal_ranges["shoulder_q"])
    print(f"max_abs_shoulder_learned: {shoulder:.6g}")
    title = "0.5 sin t on the elbow, Drake's Acrobot.urdf"
    figure = plot_tracking(results, args.output / "tracking.png", title, factory.output_labels)
    print(f"figure: {figure}")


if __name__ == "__main__":
    main()
