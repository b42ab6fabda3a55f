"""How the RBF width decides the fit: for each width scale c (width = c x the median
distance between centres), the least-squares learner's normalised held-out loss, the
design Gram matrix's rank and conditioning under X x V, and optionally the results of
REINFORCE and of the natural gradient (each at the paper's budget).

    python bench/rbf_width.py [--widths 0.25 0.5 1 2] [--reinforce] [--natural-gradient] [--smoke]
                              [--config FILE] [-o KEY=VALUE ...]
"""

import argparse

import numpy as np

from fbl_drake.analysis import excitation_of_distribution
from fbl_drake.cli import add_config_options
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import Evaluator
from fbl_drake.experiments.train_job import build_problem, format_figures, make_learner

SMOKE = [
    "least_squares.rounds=1",
    "least_squares.rollouts_per_round=60",
    "reinforce.epochs=2",
    "reinforce.rollouts_per_epoch=10",
    "natural_gradient.epochs=2",
    "natural_gradient.rollouts_per_epoch=10",
    "evaluation.num_samples=50",
    "basis.num_functions=20",
]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--widths", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0])
    parser.add_argument(
        "--reinforce", action="store_true", help="also run REINFORCE (paper budget) per width"
    )
    parser.add_argument(
        "--natural-gradient",
        action="store_true",
        help="also run the natural gradient (paper budget) per width",
    )
    parser.add_argument(
        "--smoke", action="store_true", help="tiny budget: only checks the script runs"
    )
    parser.add_argument("--gram-samples", type=int, default=20000)
    add_config_options(parser)  # applied to every width and learner
    args = parser.parse_args()
    base = (SMOKE if args.smoke else []) + list(args.overrides)
    learners = (
        ["least-squares"]
        + (["reinforce"] if args.reinforce else [])
        + (["natural-gradient"] if args.natural_gradient else [])
    )
    for c in args.widths:
        tag = f"width_{c:g}"
        config = load_config(args.config, base + ["basis.kind=rbf", f"basis.width_scale={c}"])
        problem = build_problem(config)
        report = excitation_of_distribution(
            problem.parameterization,
            problem.state_box,
            200 if args.smoke else args.gram_samples,
            np.random.default_rng(7),
        )
        figures = {
            f"{tag}_gram_rank": report.rank,
            f"{tag}_gram_dimension": report.dimension,
            f"{tag}_gram_condition_number": report.condition_number,
        }
        evaluator = Evaluator(problem, config.evaluation)
        for name in learners:
            cfg = load_config(
                args.config, base + ["basis.kind=rbf", f"basis.width_scale={c}", f"learner={name}"]
            )
            learner = make_learner(cfg, problem)
            learner.learn()
            key = name.replace("-", "_")
            figures[f"{tag}_{key}_normalised_loss"] = evaluator.evaluate(learner.theta).normalised
        print(format_figures(figures), flush=True)


if __name__ == "__main__":
    main()
