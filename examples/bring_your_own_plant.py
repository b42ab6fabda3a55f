"""Bring your own plant: a plant family written here, trained and tracked by the library.

What it shows: the extension story, with no change to fbl-drake. The plant is a forced
Van der Pol oscillator, a small control-affine ``TemplateSystem`` LeafSystem written in
this file (so it converts to AutoDiffXd and symbolic), with an input port ``u`` and its
state on an output port ``x``:

    x1' = x2,    m x2' = mu (1 - x1^2) x2 - k x1 + u,    y = x1  (relative degree 2).

A ``PlantFactory`` subclass says how to build the true plant and a rough model from a
parameter dataclass, the distribution X of initial states and the output map; the
library derives the rest from the plant's own dynamics (``derive_linearization``: the
relative degree, xi(x) = (y, y'), the linearizing controller u = A(x)^-1 (v - b(x))). The
nominal model has mu, k and m at 60 % of the true ones. The least-squares learner fits a
polynomial correction from rollouts of the true plant; evaluation scores nominal, ideal
(true model) and learned controllers on held-out (x, v), and each tracks y_d = sin t.
A Meshcat drawing registered for the family (one function) animates the learned run
beside the desired position.

Run: ``python examples/bring_your_own_plant.py [--quick] [--output DIR]`` (about 20 s;
``--quick`` or ``FBL_EXAMPLES_QUICK=1``: a smaller budget and a 3 s tracking run).
"""

import sys
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from fbl_drake.bases import make_parameterization
from fbl_drake.cli import example_parser
from fbl_drake.experiments.animation import (
    DESIRED_COLOR,
    PLANT_COLOR,
    register_drawing,
    write_tracking_animation,
)
from fbl_drake.experiments.config import EvaluationConfig, SinusoidConfig, TrackingConfig
from fbl_drake.experiments.evaluation import Evaluator, track_all
from fbl_drake.experiments.figures import plot_tracking
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.plants import PlantFactory, StateBox


@dataclass(frozen=True)
class VanDerPolParams:
    """Damping parameter mu, stiffness k and mass m of the oscillator (frozen: hashable,
    since the factory caches one derivation per parameters)."""

    mu: float = 1.0
    stiffness: float = 1.0
    mass: float = 1.0


# scope given: pydrake would otherwise find this module with inspect.stack() (slow).
@TemplateSystem.define("ForcedVanDerPol_", scope=sys.modules[__name__])
def ForcedVanDerPol_(T):
    class ForcedVanDerPolImpl(LeafSystem_[T]):
        """Forced Van der Pol oscillator; ports ``u`` (1) -> ``x`` (2)."""

        def _construct(self, params: VanDerPolParams | None = None, converter=None) -> None:
            LeafSystem_[T].__init__(self, converter=converter)
            self.params = params or VanDerPolParams()
            self.DeclareContinuousState(BasicVector_[T](np.zeros(2)), 1, 1, 0)
            self._u = self.DeclareVectorInputPort("u", 1)
            self.DeclareVectorOutputPort(
                "x", 2, self._calc_x, prerequisites_of_calc={self.xc_ticket()}
            )

        def _construct_copy(self, other, converter=None) -> None:
            ForcedVanDerPolImpl._construct(self, other.params, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives) -> None:
            x1, x2 = context.get_continuous_state_vector().CopyToVector()
            u = self._u.Eval(context)[0]
            p = self.params
            x2_dot = (p.mu * (1 - x1 * x1) * x2 - p.stiffness * x1 + u) / p.mass
            derivatives.get_mutable_vector().SetFromVector(np.array([x2, x2_dot]))

        def _calc_x(self, context, output) -> None:
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    return ForcedVanDerPolImpl


ForcedVanDerPol = ForcedVanDerPol_[None]  # the float (default) instantiation


class VanDerPolFactory(PlantFactory):
    """The plant family: true plant and rough models of the forced Van der Pol oscillator."""

    name = "van-der-pol"
    relative_degree = (2,)
    output_labels = ("x1 [m]",)

    def true_params(self) -> VanDerPolParams:
        return VanDerPolParams()

    def nominal_params(self, scale: float) -> VanDerPolParams:
        p = self.true_params()
        return VanDerPolParams(p.mu * scale, p.stiffness * scale, p.mass * scale)

    def make_plant(self, params: VanDerPolParams):
        return ForcedVanDerPol(params)

    def default_state_box(self) -> StateBox:
        return StateBox(low=(-2.0, -2.0), high=(2.0, 2.0))

    def output_map(self, x):
        return x[:1]  # y = x1


@register_drawing(VanDerPolFactory.name)
def draw_van_der_pol(meshcat, factory, result):
    """A block sliding along x at x1, a translucent green one at the desired x1."""
    meshcat.SetObject("plant/block", Box(0.3, 0.3, 0.3), PLANT_COLOR)
    meshcat.SetObject("desired/block", Sphere(0.12), DESIRED_COLOR)
    meshcat.SetObject("track", Box(5.0, 0.05, 0.02))
    meshcat.SetTransform("track", RigidTransform([0.0, 0.0, -0.16]))

    def pose(x, y_desired):
        return {
            "plant/block": RigidTransform([x[0], 0.0, 0.0]),
            "desired/block": RigidTransform([y_desired[0], 0.0, 0.35]),
        }

    return pose


def main(argv=None) -> None:
    parser = example_parser(__doc__, "runs/examples/own_plant")
    args = parser.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)

    factory = VanDerPolFactory()
    linearization = factory.linearization(factory.true_params())
    print(f"derived relative degree: {linearization.relative_degree}")

    rng = np.random.default_rng(0)
    samples = factory.default_state_box().sample(rng, 2000)
    correction = make_parameterization(
        "polynomial",
        samples,
        factory.angle_indices,
        factory.num_inputs,  # m, the size of Delta u
        rng,
        num_outputs=factory.num_outputs,  # q, the size of v (m >= q)
        degree=3,
        cos_degree=None,
    )
    problem = LinearizationProblem(factory, 0.6, dt=0.05, num_steps=5, parameterization=correction)
    settings = LeastSquaresConfig(rounds=1 if args.quick else 3, rollouts_per_round=200)
    learner = LeastSquares(problem, settings, seed=1)
    learner.learn()

    evaluation = Evaluator(problem, EvaluationConfig(num_samples=300)).evaluate(learner.theta)
    for name, value in evaluation.figures().items():
        print(f"{name}: {value:.6g}")

    tracking = TrackingConfig(
        reference=SinusoidConfig(amplitude=1.0), duration=3.0 if args.quick else 10.0
    )
    results = track_all(problem, learner.theta, tracking)
    for name, result in results.items():
        print(f"tracking_rms_{name}: {result.rms_error:.6g}")
    figure = plot_tracking(
        results, args.output / "tracking.png", "sin t, forced Van der Pol", factory.output_labels
    )
    html = write_tracking_animation(factory, results["learned"], args.output / "tracking.html")
    print(f"figure: {figure}")
    print(f"animation: {html}")


if __name__ == "__main__":
    main()
