"""The arm's hand on a circle: task-space feedback linearization of a 7-joint arm, learned.

What it shows: the plant family ``arm-hand``, Baxter's right arm (the true plant with every
unmodelled effect: actuator lag, joint springs, friction, inertial errors) with y = the
hand's position, three outputs for seven joints. Its linearization is derived numerically
from the MultibodyPlant itself (``TaskSpaceLinearization``: b = J'q' + J M^-1 (tau_e -
C q' + tau_g + ...), A = J M^-1 B, from Drake's exact multibody terms), checked here
against the plant's own time derivatives. The law is the least-norm u = A^+ (v - b) plus
a posture task in A's null space (``TaskSpaceLinearizingController``). Least squares
learns the correction from one-step rollouts; ideal (the true rigid body), nominal (the
description) and learned laws then track a circle of 0.15 m around the hand's position
at the elbow-bent pose. Writes the 3-D figure of the hand's paths and a Meshcat animation
of the learned run (the arm, the desired circle, a marker on the desired position).

Run: ``python examples/arm_hand_circle.py [--quick] [--output DIR]`` (about 2 minutes on
2 cores; ``--quick`` or ``FBL_EXAMPLES_QUICK=1``: 600 rollouts and a 2 s tracking run,
about 30 s).
"""

import numpy as np

from fbl_drake.cli import example_parser
from fbl_drake.experiments.animation import write_tracking_animation
from fbl_drake.experiments.config import apply_overrides, defaults_for
from fbl_drake.experiments.evaluation import track_all
from fbl_drake.experiments.figures import plot_tracking_3d
from fbl_drake.experiments.train_job import build_problem, make_learner
from fbl_drake.linearization.task_space_linearization import check_task_space_derivatives
from fbl_drake.plants.arm_hand import MakeHandLinearization
from fbl_drake.plants.arm_plant import ArmFrictionForces, MakeArmModel


def main(argv=None) -> None:
    parser = example_parser(__doc__, "runs/examples/arm_hand_circle")
    args = parser.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)

    config = defaults_for("arm-hand")  # SYSTEMS["arm-hand"]: the arm's settings, y = hand
    if args.quick:
        quick = ("learner.rounds=1", "learner.rollouts_per_round=4000", "tracking.duration=3.0")
        config = apply_overrides(config, quick)
    problem = build_problem(config)
    factory = problem.factory

    # b and A of the true rigid body against the plant's own motion (central differences).
    params = factory.true_params().rigid_body()
    rng = np.random.default_rng(0)
    errors = check_task_space_derivatives(
        MakeHandLinearization(params),
        MakeArmModel(params),
        factory.default_state_box().sample(rng, 3),
        rng.uniform(-10.0, 10.0, size=(2, 7)),
        generalized_forces=ArmFrictionForces(params),
    )
    print(f"derivative_check_error: {errors['max']:.3g}")

    learner = make_learner(config, problem)
    learner.learn()
    results = track_all(problem, learner.theta, config.tracking)
    for name, result in results.items():
        print(f"tracking_rms_{name}: {result.rms_error:.6g}")
    figure = plot_tracking_3d(
        results,
        args.output / "hand_circle_3d.png",
        "the hand on a 0.15 m circle",
        min_span=factory.path_min_span,
    )
    html = write_tracking_animation(factory, results["learned"], args.output / "hand_circle.html")
    print(f"figure: {figure}")
    print(f"animation: {html}")


if __name__ == "__main__":
    main()
