"""Drake's own pendulum: a C++ plant whose parameters live in its Context, trained and tracked.

What it shows: a plant family built from one Drake system and the values of its Context
parameters, with no wrapper system and no plant code. ``pydrake.examples.PendulumPlant``
keeps (mass, length, damping, gravity) as numeric parameters of its Context, and its
default Context always holds Drake's defaults (m = 1 kg, l = 0.5 m), so it cannot be built
with other values. ``ContextParameterFactory`` makes the family from the system and the
values: the true plant has Drake's defaults, the nominal model the mass and the length at
0.5 x the true ones (``scaled``, times the problem's nominal scale), and every diagram that
holds the plant (the training diagram's rollouts, each tracking run) sets the values in its
Context. The library derives the linearization from the plant's own dynamics (y = theta;
the relative degree, 2, is derived too), the least-squares learner fits a polynomial correction from rollouts
of the true plant, and ideal, nominal and learned controllers track theta_d = sin t.

Run: ``python examples/drake_pendulum.py [--quick] [--output DIR]`` (about 15 s;
``--quick`` or ``FBL_EXAMPLES_QUICK=1``: one round of least squares, a 4 s tracking run).
"""

import math

from pydrake.examples import PendulumPlant

from fbl_drake.cli import example_parser
from fbl_drake.experiments.config import PolynomialConfig, TrackingConfig
from fbl_drake.experiments.evaluation import track_all
from fbl_drake.experiments.figures import plot_tracking
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.plants import ContextParameterFactory, StateBox


def main(argv=None) -> None:
    parser = example_parser(__doc__, "runs/examples/drake_pendulum")
    args = parser.parse_args(argv)

    factory = ContextParameterFactory(
        PendulumPlant,  # (mass, length, damping, gravity) in its Context
        output_map=(0,),  # y = theta
        state_box=StateBox(low=(-math.pi, -3.0), high=(math.pi, 3.0)),
        scaled=(0, 1),  # the nominal model: mass and length times the nominal scale
        angle_indices=(0,),
    )
    basis = PolynomialConfig(degree=3)
    problem = LinearizationProblem(factory, 0.5, dt=0.05, num_steps=5, parameterization=basis)
    settings = LeastSquaresConfig(rounds=1 if args.quick else 3, rollouts_per_round=200)
    learner = LeastSquares(problem, settings, seed=1)
    learner.learn()

    tracking = TrackingConfig(duration=4.0 if args.quick else 10.0)
    results = track_all(problem, learner.theta, tracking)
    for name in ("ideal", "nominal", "learned"):
        print(f"tracking_rms_{name}: {results[name].rms_error:.6g}")
    title = "sin t, Drake's PendulumPlant"
    figure = plot_tracking(results, args.output / "tracking.png", title, ("theta [rad]",))
    print(f"figure: {figure}")


if __name__ == "__main__":
    main()
