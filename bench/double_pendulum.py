"""Benchmark of the double pendulum: REINFORCE with the paper's budget and
least squares on the same basis (the paper's 150 RBFs at width 1, not the library's default
basis), in one process. Prints one ``name: value`` per line.

    python bench/double_pendulum.py              # the full benchmark (a few minutes)
    python bench/double_pendulum.py --workers 2  # rollouts on two worker processes (same numbers)
    python bench/double_pendulum.py --smoke      # a tiny budget, to check the script runs

``reinforce_wall_s`` is REINFORCE's training time (collection and updates over every epoch),
without starting the worker processes (``reinforce_worker_start_s``) and without the held-out
evaluation and tracking runs. ``reinforce_cpu_ms_per_transition`` is the CPU time of this
process and of its worker processes over that training, per simulated transition.
"""

# ruff: noqa: E402
import os

# One BLAS thread unless set: OpenBLAS's threads in the training process spin on the cores
# the rollout workers need (as in bench/arm.py).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


import argparse
import math
import time
from pathlib import Path

import numpy as np
from reference_loop import ReferenceLoop

from fbl_drake.cli import add_config_options
from fbl_drake.experiments.config import PAPER_RBF_BASIS, load_config, process_worker_overrides
from fbl_drake.experiments.evaluation import Evaluator, track_all
from fbl_drake.experiments.train_job import (
    build_problem,
    format_figures,
    make_learner,
)
from fbl_drake.experiments.worker_backends import build_worker

SMOKE = ["evaluation.num_samples=50", "tracking.duration=1.0", "basis.num_functions=20"]
#: Each learner's tiny budget.
SMOKE_LEARNER = {
    "reinforce": ["learner.epochs=3", "learner.rollouts_per_epoch=10"],
    "least-squares": ["learner.rounds=2", "learner.rollouts_per_round=60"],
}


def emit(name: str, value: float | int) -> None:
    print(format_figures({name: value}), flush=True)


def cpu_seconds(pids: list[int]) -> float:
    """CPU time (user and system) of this process and of the processes ``pids`` so far."""
    total = time.process_time()
    tick = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return total


def run_learner(
    learner_name: str, config_file: Path | None, overrides: list[str], smoke: bool
) -> tuple[dict[str, float], dict[str, float]]:
    budget = SMOKE_LEARNER[learner_name] if smoke else []
    config = load_config(config_file, [f"learner={learner_name}", *overrides, *budget])
    problem = build_problem(config)
    start = time.perf_counter()
    with build_worker(config, problem) as worker:
        started = time.perf_counter()
        pids = list(getattr(worker, "pids", []))
        learner = make_learner(config, problem, worker)
        cpu = cpu_seconds(pids)
        start_learning = time.perf_counter()
        learner.learn()
        wall = time.perf_counter() - start_learning
        cpu = cpu_seconds(pids) - cpu
    history = learner.history
    sim = sum(h["time_simulation_s"] for h in history)
    update = sum(h["time_update_s"] for h in history)
    rollouts = sum(h["rollouts"] for h in history)
    evaluator = Evaluator(problem, config.evaluation)
    losses = evaluator.evaluate(learner.theta)
    tracking = track_all(problem, learner.theta, config.tracking)
    transitions = sum(int(h["transitions"]) for h in history)
    figures = {
        "wall_s": wall,
        "worker_start_s": started - start,
        "rollouts_per_s": rollouts / wall,
        "simulation_s": sim,
        "update_s": update,
        "cpu_ms_per_transition": cpu / transitions * 1e3,
        "simulation_share": sim / (sim + update),
        "update_share": update / (sim + update),
        "transitions": transitions,
        "diverged_rollouts": sum(int(h["diverged"]) for h in history),
        "normalised_loss": losses.normalised,
        "gap_closed": losses.gap_closed,
    }
    baselines = {
        "loss_nominal": losses.nominal,
        "loss_ideal": losses.ideal,
        "ideal_normalised_loss": losses.ideal / losses.nominal,
        "tracking_rms_ideal": tracking["ideal"].rms_error,
        "tracking_rms_nominal": tracking["nominal"].rms_error,
        "tracking_rms_learned": tracking["learned"].rms_error,
        "rbf_width_scale": config.basis.width_scale,
    }
    return figures, baselines


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--smoke", action="store_true", help="tiny budget: only checks the script runs"
    )
    parser.add_argument("--workers", type=int, default=1, help="rollout worker processes")
    add_config_options(parser)  # applied to both learners
    args = parser.parse_args()
    reference_loop = ReferenceLoop(emit=emit).start()
    overrides = list(PAPER_RBF_BASIS) + (SMOKE if args.smoke else []) + args.overrides
    overrides += process_worker_overrides(args.workers)
    total = time.perf_counter()

    reinforce, base = run_learner("reinforce", args.config, overrides, args.smoke)
    for name, value in reinforce.items():
        emit(f"reinforce_{name}", value)
    least_squares, base_ls = run_learner("least-squares", args.config, overrides, args.smoke)
    for name, value in least_squares.items():
        emit(f"least_squares_{name}", value)

    emit("rbf_width_scale", base["rbf_width_scale"])
    emit("loss_nominal", base["loss_nominal"])
    emit("loss_ideal", base["loss_ideal"])
    emit("ideal_normalised_loss", base["ideal_normalised_loss"])
    emit("tracking_rms_ideal", base["tracking_rms_ideal"])
    emit("tracking_rms_nominal", base["tracking_rms_nominal"])
    emit("tracking_rms_reinforce", base["tracking_rms_learned"])
    emit("tracking_rms_least_squares", base_ls["tracking_rms_learned"])
    ideal = base["tracking_rms_ideal"]
    for name, rms in (
        ("nominal", base["tracking_rms_nominal"]),
        ("reinforce", base["tracking_rms_learned"]),
        ("least_squares", base_ls["tracking_rms_learned"]),
    ):
        emit(f"tracking_ratio_{name}_to_ideal", rms / ideal if math.isfinite(rms) else math.inf)
    emit("bench_wall_s", time.perf_counter() - total)
    reference_loop.finish()


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
