"""Benchmark of the analysis tools, on the double pendulum with the paper's basis
(150 RBFs, width 1) and with the default basis: the Gram matrix's rank, conditioning and
lambda_min under X x V; the normalised l-bar of theta*, the optimum of P; the normalised
l-bar that reinforce, natural-gradient and least-squares reach at the paper's budget (least
squares at its default one), and the transitions each needed to come within 2 x theta*'s
l-bar; the wall time of a Gram report of 150 RBFs on 100,000 samples. One figure per line:

    python bench/analysis.py           # the full benchmark (several minutes)
    python bench/analysis.py --quick   # a tiny budget, to check the script runs
"""

# ruff: noqa: E402
import os

# One BLAS thread: on a 2-core machine shared with other jobs, OpenBLAS's threads spin
# against them and a 450 x 450 eigendecomposition takes 0.7 s instead of 0.05 s. Set
# OPENBLAS_NUM_THREADS yourself to measure otherwise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np
from reference_loop import ReferenceLoop

from fbl_drake.analysis import excitation_of_distribution
from fbl_drake.cli import add_config_options
from fbl_drake.experiments.analysis_job import optimum_comparison
from fbl_drake.experiments.config import ExperimentConfig, load_config
from fbl_drake.experiments.evaluation import Evaluator
from fbl_drake.experiments.train_job import build_problem, format_figures, make_learner

PAPER_BASIS = ["basis=rbf", "basis.num_functions=150", "basis.width_scale=1.0"]
LEARNERS = ("reinforce", "natural-gradient", "least-squares")
QUICK = ["evaluation.num_samples=50"]
#: Each learner's tiny budget.
QUICK_LEARNER = {
    "reinforce": ["learner.epochs=3", "learner.rollouts_per_epoch=10"],
    "natural-gradient": ["learner.epochs=3", "learner.rollouts_per_epoch=10"],
    "least-squares": ["learner.rounds=2", "learner.rollouts_per_round=60"],
}
QUICK_PAPER_BASIS = ["basis=rbf", "basis.num_functions=20", "basis.width_scale=1.0"]


def emit(name: str, value) -> None:
    print(format_figures({name: value}), flush=True)


def basis_figures(config: ExperimentConfig, quick: bool, prefix: str) -> float:
    """Gram and optimum figures of one basis; returns theta*'s normalised l-bar."""
    problem = build_problem(config)
    p = problem.parameterization
    report = excitation_of_distribution(
        p, problem.state_box, (5 if quick else 20) * p.num_design, np.random.default_rng(7)
    )
    comparison = optimum_comparison(
        problem,
        config,
        num_samples=(3 if quick else 20) * p.num_parameters,
        num_heldout=300 if quick else 5000,
    )
    emit(f"{prefix}gram_rank", report.rank)
    emit(f"{prefix}gram_dimension", report.dimension)
    emit(f"{prefix}gram_condition", report.condition_number)
    emit(f"{prefix}gram_condition_range", report.range_condition_number)
    emit(f"{prefix}gram_lambda_min", report.min_eigenvalue)
    emit(f"{prefix}optimum_normalised_loss", comparison.normalised("optimum"))
    emit(f"{prefix}optimum_continuous_normalised_loss", comparison.optimum.normalised_loss)
    return comparison.normalised("optimum")


def learner_figures(
    config: ExperimentConfig, optimum: float, every: int
) -> tuple[float, int | str, float]:
    """Normalised held-out l-bar at the end, the transitions collected when it first came
    within 2 x ``optimum`` (checked every ``every`` epochs and at the last; ``not_reached``
    if never) and the wall time of learning."""
    problem = build_problem(config)
    learner = make_learner(config, problem)
    evaluator = Evaluator(problem, config.evaluation)
    nominal = evaluator.mean_loss("nominal")
    reached: list[int] = []
    epochs = learner.planned_epochs

    def callback(lr, metrics) -> None:
        if reached or not (lr.epoch % every == 0 or lr.epoch == epochs):
            return
        if evaluator.mean_loss("learned", lr.theta) / nominal <= 2 * optimum:
            reached.append(sum(int(h["transitions"]) for h in lr.history))

    start = time.perf_counter()
    learner.learn(callback=callback)
    wall = time.perf_counter() - start
    final = evaluator.mean_loss("learned", learner.theta) / nominal
    return final, (reached[0] if reached else "not_reached"), wall


def budget(name: str, quick: bool) -> list[str]:
    """The learner ``name`` and, with ``quick``, its tiny budget."""
    return [f"learner={name}", *(QUICK_LEARNER[name] if quick else [])]


def paper_basis_phase(args, base: list[str], paper: list[str]) -> ExperimentConfig:
    """The paper's basis: Gram, optimum, the three learners; returns its least-squares
    config."""
    paper_config = load_config(args.config, paper + base + budget("least-squares", args.quick))
    optimum = basis_figures(paper_config, args.quick, "")
    for name in LEARNERS:
        config = load_config(args.config, paper + base + budget(name, args.quick))
        final, transitions, wall = learner_figures(config, optimum, 1 if "least" in name else 25)
        key = name.replace("-", "_")
        emit(f"{key}_normalised_loss", final)
        emit(f"{key}_transitions_to_2x_optimum", transitions)
        emit(f"{key}_wall_s", wall)
    return paper_config


def gram_wall_phase(paper_config: ExperimentConfig, quick: bool) -> None:
    """The wall time of a Gram report (as ``analyse gram`` makes it: 20 bootstrap
    resamples)."""
    problem = build_problem(paper_config)
    samples = 5000 if quick else 100_000
    start = time.perf_counter()
    excitation_of_distribution(
        problem.parameterization,
        problem.state_box,
        samples,
        np.random.default_rng(0),
        num_bootstrap=20,
    )
    emit("gram_wall_s", time.perf_counter() - start)
    emit("gram_wall_samples", samples)


def default_basis_phase(args, base: list[str]) -> None:
    """The default basis (whatever the config's defaults are, after -o overrides; in quick
    mode cut down: an RBF default to 20 functions, a polynomial one to degree 2)."""
    default = load_config(args.config, base + budget("least-squares", args.quick))
    if args.quick:
        cut = {"rbf": "basis.num_functions=20", "polynomial": "basis.degree=2"}
        base = base + [cut[default.basis.kind]]
        default = load_config(args.config, base + budget("least-squares", args.quick))
    b = default.basis
    if b.kind == "rbf":
        label = f"rbf{b.num_functions}_w{b.width_scale:g}"
    else:  # the basis study's names: poly4_c1 caps cos q at the first power
        label = f"poly{b.degree}" + ("" if b.cos_degree is None else f"_c{b.cos_degree}")
    emit("default_basis", label)
    default_optimum = basis_figures(default, args.quick, "default_")
    final, transitions, _ = learner_figures(
        load_config(args.config, base + budget("least-squares", args.quick)), default_optimum, 1
    )
    emit("default_least_squares_normalised_loss", final)
    emit("default_least_squares_transitions_to_2x_optimum", transitions)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", "--smoke", action="store_true", help="tiny budget")
    add_config_options(parser)
    args = parser.parse_args()
    reference_loop = ReferenceLoop(emit=emit).start()
    base = (QUICK if args.quick else []) + list(args.overrides)
    paper = QUICK_PAPER_BASIS if args.quick else PAPER_BASIS
    total = time.perf_counter()
    paper_config = paper_basis_phase(args, base, paper)
    gram_wall_phase(paper_config, args.quick)
    default_basis_phase(args, base)
    emit("bench_wall_s", time.perf_counter() - total)
    reference_loop.finish()


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
