"""Which basis should be the default? For each candidate basis of a plant family: the Gram
matrix's rank and conditioning under X x V, the normalised l-bar of theta* (the optimum of
P, the best the basis can do), the normalised l-bar the least-squares learner reaches at its
default budget, its tracking RMS, and the cost of one correction evaluation (one control
step). Prints one ``name: value`` per line, then the pick:

    python bench/basis_study.py [--quick] [--figure study.png] [-o KEY=VALUE ...]
    python bench/basis_study.py --system quadrotor --optimum-samples 5
    python bench/basis_study.py --system arm --workers 2 -o learner.rounds=1

The pick: the lowest least-squares l-bar among the bases whose tracking RMS is within 1.5 x
the ideal controller's; a basis within 10 % of that l-bar and cheaper per step wins the tie.
"""

# ruff: noqa: E402
import os

# One BLAS thread: on a 2-core machine shared with other jobs, OpenBLAS's threads spin
# against them and a 450 x 450 eigendecomposition takes 0.7 s instead of 0.05 s. Set
# OPENBLAS_NUM_THREADS yourself to measure otherwise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np
from reference_loop import ReferenceLoop

from fbl_drake.analysis import excitation_of_distribution
from fbl_drake.cli import add_config_options
from fbl_drake.experiments.analysis_job import optimum_comparison
from fbl_drake.experiments.config import load_config, process_worker_overrides
from fbl_drake.experiments.evaluation import track_all
from fbl_drake.experiments.train_job import (
    build_problem,
    format_figures,
    make_learner,
)
from fbl_drake.experiments.worker_backends import build_worker


def rbfs(widths: dict[int, tuple[float, ...]]) -> dict[str, list[str]]:
    """RBF bases: for each number of functions, each width scale (``rbf150_w0.5``)."""
    return {
        f"rbf{n}_w{w:g}": ["basis=rbf", f"basis.num_functions={n}", f"basis.width_scale={w}"]
        for n, scales in widths.items()
        for w in scales
    }


def polynomials(degrees: tuple[int, ...], cos_capped: tuple[int, ...]) -> dict[str, list[str]]:
    """Polynomial bases of each degree (``poly3``), then of each degree in ``cos_capped``
    with each cos q's power capped at 1 (``poly3_c1``: the same span without the
    monomials sin² + cos² = 1 makes dependent)."""
    full = {f"poly{d}": (d, "null") for d in degrees}
    capped = {f"poly{d}_c1": (d, 1) for d in cos_capped}
    return {
        label: ["basis=polynomial", f"basis.degree={d}", f"basis.cos_degree={cos}"]
        for label, (d, cos) in {**full, **capped}.items()
    }


#: system -> label -> basis overrides.
CANDIDATES = {
    "double-pendulum": {
        **rbfs({50: (0.5, 1.0), 150: (0.25, 0.5, 1.0, 2.0), 300: (0.5, 1.0)}),
        **polynomials((2, 3, 4), cos_capped=(3, 4)),
    },
    # Polynomials in (sin/cos of the angles, rates, thrust, thrust rate): degree 3 (the
    # quadrotor's default) against lower degrees, and RBFs over the same 13 features.
    "quadrotor": {
        **polynomials((1, 2, 3), cos_capped=(3,)),
        **rbfs({150: (1.0,), 300: (1.0,)}),
    },
    # 21 features (sin/cos of 7 angles, 7 rates): RBFs of several sizes and widths against
    # polynomials of degree 1 and 2.
    "arm": {
        **rbfs({150: (0.5, 1.0), 300: (1.0,)}),
        **polynomials((1, 2), cos_capped=(2,)),
    },
}
QUICK_CANDIDATES = {
    "double-pendulum": ("rbf50_w1", "poly2"),
    "quadrotor": ("poly1", "rbf150_w1"),
    "arm": ("poly1", "rbf150_w1"),
}
QUICK = [
    "learner.rounds=1",
    "learner.rollouts_per_round=60",
    "evaluation.num_samples=50",
    "tracking.duration=1.0",
]
#: Tracking must stay within this factor of the ideal controller's RMS.
TRACKING_LIMIT = 1.5
#: l-bar within this factor of the best counts as a tie, won by the cheaper basis.
TIE = 1.1


@dataclass
class Row:
    label: str
    dimension: int
    rank: int
    condition_range: float
    optimum: float
    least_squares: float
    tracking: float
    step_us: float
    transitions: int


def step_cost_us(parameterization, theta, x: np.ndarray, v: np.ndarray, rounds: int = 5) -> float:
    """Wall time of one correction evaluation at one (x, v) (what a control step pays), in
    microseconds: the mean over the states of the fastest of ``rounds`` passes (the
    fastest pass is the one least disturbed by other work on the machine)."""
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        for xi, vi in zip(x, v, strict=True):
            parameterization.correction(theta, xi, vi)
        best = min(best, time.perf_counter() - start)
    return best / len(x) * 1e6


def measure(
    label: str, overrides: list[str], quick: bool, seed: int, optimum_samples: float
) -> tuple[Row, dict]:
    config = load_config(overrides=overrides)
    problem = build_problem(config)
    p = problem.parameterization
    rng = np.random.default_rng(seed)
    report = excitation_of_distribution(
        p, problem.state_box, (5 if quick else 20) * p.num_design, rng
    )
    with build_worker(config, problem) as worker:  # config.workers: serial or processes
        learner = make_learner(config, problem, worker)
        learner.learn()
    comparison = optimum_comparison(
        problem,
        config,
        {"least_squares": learner.theta},
        num_samples=int((3 if quick else optimum_samples) * p.num_parameters),
        num_heldout=300 if quick else 5000,
        seed=seed,
    )
    tracking = track_all(problem, learner.theta, config.tracking, ("ideal", "learned"))
    states = problem.state_box.sample(rng, 50 if quick else 500)
    v = rng.uniform(-0.5, 0.5, (len(states), problem.num_inputs))
    row = Row(
        label=label,
        dimension=report.dimension,
        rank=report.rank,
        condition_range=report.range_condition_number,
        optimum=comparison.normalised("optimum"),
        least_squares=comparison.normalised("least_squares"),
        tracking=tracking["learned"].rms_error,
        step_us=step_cost_us(p, learner.theta, states, v),
        transitions=sum(int(h["transitions"]) for h in learner.history),
    )
    baselines = {
        "ideal_normalised_loss": comparison.normalised("ideal"),
        "tracking_rms_ideal": tracking["ideal"].rms_error,
    }
    return row, baselines


def pick(rows: list[Row], tracking_ideal: float) -> Row:
    """The study's rule (module docstring)."""
    eligible = [
        r
        for r in rows
        if math.isfinite(r.tracking) and r.tracking <= TRACKING_LIMIT * tracking_ideal
    ] or rows
    best = min(r.least_squares for r in eligible)
    ties = [r for r in eligible if r.least_squares <= TIE * best]
    return min(ties, key=lambda r: r.step_us)


def plot(rows: list[Row], baselines: dict, path: str, system: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    index = np.arange(len(rows))
    ax.bar(index - 0.2, [r.optimum for r in rows], 0.4, label="theta* of P (best of the basis)")
    ax.bar(index + 0.2, [r.least_squares for r in rows], 0.4, label="least squares, default budget")
    ax.axhline(
        baselines["ideal_normalised_loss"], color="k", ls="--", lw=1, label="ideal controller"
    )
    ax.set_yscale("log")
    ax.set_xticks(index, [r.label for r in rows], rotation=35, ha="right")
    ax.set_ylabel("one-step l-bar / nominal's")
    ax.set_title(f"basis study: {system}, held-out one-step loss")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_arguments() -> argparse.Namespace:
    """The command line; ``--only`` checked against the system's candidates."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", "--smoke", action="store_true", help="two bases, tiny budget")
    parser.add_argument(
        "--system", choices=sorted(CANDIDATES), default="double-pendulum", help="plant family"
    )
    parser.add_argument("--only", nargs="+", metavar="BASIS", help="these of the candidates")
    parser.add_argument(
        "--optimum-samples",
        type=float,
        default=20.0,
        metavar="K",
        help="samples of X x V for theta*, per parameter (default 20)",
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="least squares' rollout processes (default 1)"
    )
    parser.add_argument("--figure", metavar="PNG", help="write a bar chart of the losses")
    parser.add_argument("--seed", type=int, default=0, help="seed of the analysis's samples")
    add_config_options(parser)
    args = parser.parse_args()
    candidates = CANDIDATES[args.system]
    unknown = sorted(set(args.only or ()) - set(candidates))
    if unknown:
        parser.error(f"--only {unknown}: not candidates of {args.system}: {sorted(candidates)}")
    return args


def print_row(row: Row) -> None:
    """One candidate's figures, ``<label>_*``."""
    label = row.label
    print(
        format_figures(
            {
                f"{label}_dimension": row.dimension,
                f"{label}_gram_rank": row.rank,
                f"{label}_gram_condition_range": row.condition_range,
                f"{label}_optimum_normalised_loss": row.optimum,
                f"{label}_least_squares_normalised_loss": row.least_squares,
                f"{label}_tracking_rms": row.tracking,
                f"{label}_step_us": row.step_us,
                f"{label}_least_squares_transitions": row.transitions,
            }
        ),
        flush=True,
    )


def main() -> None:
    args = parse_arguments()
    reference_loop = ReferenceLoop().start()
    candidates = CANDIDATES[args.system]
    labels = args.only or (QUICK_CANDIDATES[args.system] if args.quick else tuple(candidates))
    # Least squares whatever the system's default learner (the arm's is PPO): its
    # system-learner defaults (the arm's RBFs, rounds and round size) apply, then QUICK's
    # budget and the user's overrides, then each candidate's basis.
    base = [f"system={args.system}", "learner=least-squares"]
    base += (QUICK if args.quick else []) + list(args.overrides)
    base += process_worker_overrides(args.workers)
    rows, baselines = [], {}
    for label in labels:
        row, baselines = measure(
            label, base + candidates[label], args.quick, args.seed, args.optimum_samples
        )
        rows.append(row)
        print_row(row)
    print(format_figures(baselines))
    chosen = pick(rows, baselines["tracking_rms_ideal"])
    print(f"default_basis: {chosen.label}")
    print(f"default_basis_least_squares_normalised_loss: {chosen.least_squares:.6g}")
    if args.figure:
        plot(rows, baselines, args.figure, args.system)
    reference_loop.finish()


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
