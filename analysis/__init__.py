"""Analysis tools: persistency of excitation, convexity probes and the optimum of P.

- :mod:`~fbl_drake.analysis.persistency_of_excitation`: Gram reports (rank with its
  tolerance, conditioning, verdict, named dependencies, bootstrap sampling error) of
  G = E[psi psi^T] from distributions or logged data, and of W = E[Psi^T A_p^T A_p Psi].
- :mod:`~fbl_drake.analysis.running_gram`: the Gram matrix of visited (x, v) kept as
  transitions arrive, its report, leverage, and D- and E-optimal scores of candidates.
- :mod:`~fbl_drake.analysis.continuous_problem`: samples of a model's A_p, b_p and the loss
  of P for any parameterization.
- :mod:`~fbl_drake.analysis.problem_optimum`: theta* of P in closed form, scored on P and
  on l-bar beside learners.
- :mod:`~fbl_drake.analysis.convexity_probe`: the loss along lines and on a 2-D slice.
- :mod:`~fbl_drake.analysis.near_dependencies`, :mod:`~fbl_drake.analysis.gram_bootstrap`:
  the named dependencies and the bootstrap sampling error of a report.
- :mod:`~fbl_drake.analysis.design_names`: names of features, basis functions, design
  entries and theta.
- :mod:`~fbl_drake.analysis.figures`: spectrum, lines and slice figures.
- :mod:`~fbl_drake.analysis.visited_transitions`: the (x, v) a run visited.
- :mod:`~fbl_drake.analysis.theorem_one`: Theorem 1 on the double pendulum (a script).
"""

from fbl_drake.analysis.continuous_problem import (
    LossQuadratic,
    PlantSamples,
    continuous_loss,
    loss_quadratic,
    plant_samples,
    sample_plant,
)
from fbl_drake.analysis.convexity_probe import (
    ConvexityProbe,
    LineProbe,
    SliceProbe,
    continuous_objective,
    discrete_objective,
    probe_convexity,
)
from fbl_drake.analysis.design_names import (
    basis_function_names,
    design_names,
    feature_names,
    parameter_names,
)
from fbl_drake.analysis.figures import plot_lines, plot_slice, plot_spectrum
from fbl_drake.analysis.persistency_of_excitation import (
    BootstrapSpread,
    ExcitationReport,
    NearDependency,
    design_gram,
    excitation_of_batch,
    excitation_of_distribution,
    excitation_report,
    weighted_excitation_report,
    weighted_gram,
)
from fbl_drake.analysis.problem_optimum import (
    OptimumComparison,
    ProblemOptimum,
    compare_with_optimum,
    discrete_loss,
    problem_optimum,
)
from fbl_drake.analysis.running_gram import GramFigures, RunningGram
from fbl_drake.analysis.visited_transitions import VisitedTransitions

__all__ = [
    "BootstrapSpread",
    "ConvexityProbe",
    "ExcitationReport",
    "GramFigures",
    "LineProbe",
    "LossQuadratic",
    "NearDependency",
    "OptimumComparison",
    "PlantSamples",
    "ProblemOptimum",
    "RunningGram",
    "SliceProbe",
    "VisitedTransitions",
    "basis_function_names",
    "compare_with_optimum",
    "continuous_loss",
    "continuous_objective",
    "design_gram",
    "design_names",
    "discrete_loss",
    "discrete_objective",
    "excitation_of_batch",
    "excitation_of_distribution",
    "excitation_report",
    "feature_names",
    "loss_quadratic",
    "parameter_names",
    "plant_samples",
    "plot_lines",
    "plot_slice",
    "plot_spectrum",
    "probe_convexity",
    "problem_optimum",
    "sample_plant",
    "weighted_excitation_report",
    "weighted_gram",
]
