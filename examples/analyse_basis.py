"""Analyse a basis: the Gram report, a convexity probe and the optimum of P, with figures.

What it shows: the questions ``fbl_drake.analysis`` answers before any training, for the
double pendulum and a polynomial basis of degree 2 in (sin q, cos q, q') with every
monomial kept (``basis.cos_degree=null``; the library's default caps each cos q at the
first power, which drops exactly the dependent functions this report names):

1. Persistency of excitation: the spectrum of G = E[psi psi^T] under X x V, its rank
   with the tolerance used, the conditioning on its range, the verdict on strong
   convexity and the basis functions that others reproduce (here sin^2 + cos^2 = 1 times
   each lower monomial), with a bootstrap of the sampling error (``gram_spectrum.png``).
2. A convexity probe: the loss of the continuous problem P along random lines and on a
   2-D slice through theta = 0, each with a quadratic fit (P is quadratic in theta for a
   linear basis, so the fits are exact up to round-off) (``probe_lines.png``,
   ``probe_slice.png``).
3. The optimum of P: theta* in closed form, L(theta*) / L(0) on held-out samples, and
   how close the fitted correction comes to the exact one u_p - u_m.

Run: ``python examples/analyse_basis.py [--quick] [--output DIR]`` (about 15 s;
``--quick`` or ``FBL_EXAMPLES_QUICK=1``: fewer samples and a coarser probe).
"""

import numpy as np

from fbl_drake.analysis import (
    continuous_objective,
    excitation_of_distribution,
    plot_lines,
    plot_slice,
    plot_spectrum,
    probe_convexity,
    problem_optimum,
    sample_plant,
)
from fbl_drake.cli import example_parser
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem


def main(argv=None) -> None:
    parser = example_parser(
        __doc__,
        "runs/examples/analyse_basis",
        "fewer samples, a coarser probe (the smoke test's budget)",
    )
    args = parser.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    num_samples = 1000 if args.quick else 4000

    overrides = ["basis=polynomial", "basis.degree=2", "basis.cos_degree=null"]
    problem = build_problem(load_config(overrides=overrides))
    rng = np.random.default_rng(0)

    # 1. The Gram matrix of the design under X x V.
    report = excitation_of_distribution(
        problem.parameterization,
        problem.state_box,
        num_samples,
        rng,
        num_bootstrap=5 if args.quick else 20,
        state_names=["q1", "q2", "q1dot", "q2dot"],
    )
    print(report.describe())
    spectrum = plot_spectrum({"G (X x V)": report}, args.output / "gram_spectrum.png")

    # 2. P along random lines and on a 2-D slice through theta = 0 (the nominal controller).
    samples = sample_plant(problem, rng, num_samples)  # the true plant's A_p, b_p at x, v
    probe = probe_convexity(
        problem.parameterization,
        continuous_objective(problem.parameterization, samples),
        problem.parameterization.initial_parameters(),
        samples.x,
        samples.v,
        rng,
        num_lines=2 if args.quick else 4,
        num_points=9 if args.quick else 21,
        slice_points=5 if args.quick else 11,
    )
    print(probe.describe())
    lines = plot_lines(probe, args.output / "probe_lines.png", "P along random lines")
    slice_ = plot_slice(probe, args.output / "probe_slice.png", "P on a 2-D slice")

    # 3. theta* of P, scored on independent samples.
    optimum = problem_optimum(
        problem.parameterization, samples, sample_plant(problem, rng, num_samples // 2)
    )

    print(f"gram_rank: {report.rank}")
    print(f"gram_dimension: {report.dimension}")
    print(f"gram_condition_number_range: {report.range_condition_number:.6g}")
    print(f"probe_max_line_residual: {max(line.relative_residual for line in probe.lines):.3g}")
    print(f"optimum_normalised_loss: {optimum.heldout_loss / optimum.heldout_nominal_loss:.6g}")
    print(f"optimum_rms_correction_error: {optimum.rms_correction_error:.6g}")
    for path in (spectrum, lines, slice_):
        print(f"figure: {path}")


if __name__ == "__main__":
    main()
