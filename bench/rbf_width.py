"""How the RBF width decides the fit: for each width scale c (width = c x the median
distance between centres), the least-squares learner's normalised held-out loss, the
design Gram matrix's rank and conditioning under X x V, and optionally the results of
REINFORCE and of the natural gradient (each at the paper's budget).

    python bench/rbf_width.py [--widths 0.25 0.5 1 2] [--reinforce] [--natural-gradient] [--smoke]
                              [--config FILE] [-o KEY=VALUE ...]
"""

import argparse

import numpy as np
from reference_loop import ReferenceLoop

from fbl_drake.analysis import excitation_of_distribution
from fbl_drake.cli import add_config_options
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import Evaluator
from fbl_drake.experiments.train_job import build_problem, format_figures, make_learner

SMOKE = ["evaluation.num_samples=50", "basis.num_functions=20"]
#: Each learner's tiny budget.
SMOKE_LEARNER = {
    "least-squares": ["learner.rounds=1", "learner.rollouts_per_round=60"],
    "reinforce": ["learner.epochs=2", "learner.rollouts_per_epoch=10"],
    "natural-gradient": ["learner.epochs=2", "learner.rollouts_per_epoch=10"],
}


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
    reference_loop = ReferenceLoop().start()
    # The RBFs first: the smoke budget and the user's overrides set their settings.
    base = ["basis=rbf"] + (SMOKE if args.smoke else []) + list(args.overrides)
    learners = (
        ["least-squares"]
        + (["reinforce"] if args.reinforce else [])
        + (["natural-gradient"] if args.natural_gradient else [])
    )
    for c in args.widths:
        tag = f"width_{c:g}"
        config = load_config(args.config, base + [f"basis.width_scale={c}"])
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
            budget = SMOKE_LEARNER[name] if args.smoke else []
            cfg = load_config(
                args.config, [f"learner={name}", *base, f"basis.width_scale={c}", *budget]
            )
            learner = make_learner(cfg, problem)
            learner.learn()
            key = name.replace("-", "_")
            figures[f"{tag}_{key}_normalised_loss"] = evaluator.evaluate(learner.theta).normalised
        print(format_figures(figures), flush=True)
    reference_loop.finish()


if __name__ == "__main__":
    main()
