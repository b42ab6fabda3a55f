"""Benchmark of the 14-state quadrotor: least squares and PPO for each nominal
scaling, tracking of the figure-eight and the corkscrew, the paper's Fig. 3. Prints one
``name: value`` per line (``inf`` for a diverged tracking run).

    python bench/quadrotor.py                    # PPO's paper budget: long (see docs/quadrotor.md)
    python bench/quadrotor.py --ppo-epochs 300   # a reduced PPO budget
    python bench/quadrotor.py --quick            # a tiny budget, to check the script runs
    python bench/quadrotor.py --workers 2        # PPO's rollouts in two processes (same numbers)
    python bench/quadrotor.py --scales 0.33 --output A   # one scaling per process, then
    python bench/quadrotor.py --curves A B C --output D  # Fig. 3b of the curves they saved

Figures (``--output``, default ``bench_output/quadrotor``): ``fig3a_<reference>.png``, the
3-D paths of desired, ideal, nominal, least squares, PPO and the desired linear system
(``rms_linear``: the reference chain under the same LQR law, every controller's floor) at
scale 0.6 (or the middle scale given), and ``fig3b_learning_curves.png``, PPO's held-out
normalised loss per epoch for every scaling on one plot: the raw held-out loss l (the same
held-out set for every scaling), so that a better nominal model starts lower, with each
scaling's nominal loss dashed. Each scaling's curve is also saved as ``curve_scale_<S>.json`` (epochs, held-out
losses, the nominal's), so that runs of one scaling each can be drawn on one plot
afterwards (``--curves``).
"""

# ruff: noqa: E402
import os

# One BLAS thread unless set: numpy's OpenBLAS threads in the training process spin on the
# cores the rollout workers need (the quadrotor's PPO: 0.307 s per epoch on two workers
# with one thread, 0.373 s with OpenBLAS's default; docs/quadrotor.md).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from reference_loop import ReferenceLoop
from scale import process_cpu_s

from fbl_drake.cli import add_config_options
from fbl_drake.experiments.config import load_config, process_worker_overrides
from fbl_drake.experiments.evaluation import Evaluator, track, track_linear_reference
from fbl_drake.experiments.figures import plot_tracking_3d
from fbl_drake.experiments.train_job import (
    build_problem,
    format_figures,
    make_learner,
)
from fbl_drake.experiments.worker_backends import build_worker
from fbl_drake.learning.rollout_worker import RolloutWorker

SCALES = (0.33, 0.6, 0.8)
REFERENCES = ("figure_eight", "corkscrew")
QUICK = ["evaluation.num_samples=40", "tracking.duration=0.5"]
#: Each learner's tiny budget (least squares on the polynomials, PPO on its MLP).
QUICK_LS = ["learner.rounds=2", "learner.rollouts_per_round=40", "basis.degree=1"]
QUICK_PPO = ["learner.rollouts_per_epoch=8", "learner.minibatch_size=50"]
QUICK_PPO += ["learner.optimisation_epochs=2"]


def emit(name: str, value: float | int) -> None:
    print(format_figures({name: value}), flush=True)


def linearization_us_per_step(config_overrides: list[str], repeats: int = 2000) -> float:
    """Median cost of one derived controller step u = A(x)^-1 (v - b(x)) (µs)."""
    problem = build_problem(load_config(overrides=config_overrides))
    controller = problem.make_controller("nominal")
    rng = np.random.default_rng(0)
    states = problem.state_box.sample(rng, 64)
    v = rng.uniform(-1, 1, size=(64, problem.num_inputs))
    times = []
    for _ in range(5):
        start = time.perf_counter()
        for k in range(repeats):
            controller.CalcControl(states[k % 64], v[k % 64])
        times.append((time.perf_counter() - start) / repeats * 1e6)
    return float(np.median(times))


class MeteredWorker(RolloutWorker):
    """A rollout worker that adds up the CPU seconds its collections cost: this process's
    and its worker processes' (``/proc``, in ticks of 10 ms; summed over many epochs)."""

    def __init__(self, worker: RolloutWorker):
        self.worker = worker
        self.pids = list(getattr(worker, "pids", []))
        self.cpu_s = 0.0

    def _cpu(self) -> float:
        return time.process_time() + sum(process_cpu_s(pid) for pid in self.pids)

    def collect(self, theta, requests):
        before = self._cpu()
        batch = self.worker.collect(theta, requests)
        self.cpu_s += self._cpu() - before
        return batch

    def close(self) -> None:
        self.worker.close()


def train(config, every: int):
    """Train ``config``'s learner; returns (problem, learner, evaluator, wall s, curve,
    simulation CPU s), the curve as [(epoch, held-out mean loss)] every ``every`` epochs."""
    problem = build_problem(config)
    evaluator = Evaluator(problem, config.evaluation)
    evaluated = 0.0

    def callback(lr, metrics):
        nonlocal evaluated
        if lr.epoch % every == 0 or lr.epoch == lr.planned_epochs:
            start = time.perf_counter()
            curve.append((lr.epoch, evaluator.mean_loss("learned", lr.theta)))
            evaluated += time.perf_counter() - start

    with MeteredWorker(build_worker(config, problem)) as worker:  # serial or processes
        learner = make_learner(config, problem, worker)
        curve = [(0, evaluator.mean_loss("learned", learner.theta))]
        start = time.perf_counter()  # worker start-up excluded: paid once per run
        learner.learn(callback=callback)
        wall = time.perf_counter() - start - evaluated  # training alone
    return problem, learner, evaluator, wall, curve, worker.cpu_s


def parse_arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", "--smoke", action="store_true", help="a tiny budget (smoke test)"
    )
    parser.add_argument(
        "--scales", type=float, nargs="*", default=list(SCALES), help="none: only the cost per step"
    )
    parser.add_argument("--ppo-epochs", type=int, help="PPO epochs (default: the paper's 2,500)")
    parser.add_argument("--no-ppo", action="store_true", help="least squares only")
    parser.add_argument(
        "--workers", type=int, default=1, help="PPO's rollout worker processes (default 1: serial)"
    )
    parser.add_argument("--output", type=Path, default=Path("bench_output/quadrotor"))
    parser.add_argument(
        "--curves",
        type=Path,
        nargs="+",
        metavar="DIR",
        help="only draw fig3b_learning_curves.png from the curves earlier runs saved in DIRs",
    )
    add_config_options(parser)
    return parser.parse_args()


def main() -> None:
    args = parse_arguments()
    reference_loop = ReferenceLoop(emit=emit).start()
    if args.curves:
        args.output.mkdir(parents=True, exist_ok=True)
        plot_learning_curves(load_curves(args.curves), args.output / "fig3b_learning_curves.png")
        print(f"figures: {args.output}")
        return
    quick_ls, quick_ppo = (QUICK_LS, QUICK_PPO) if args.quick else ([], [])
    # The default learner is least squares: its budget is part of every config but PPO's.
    base = ["system=quadrotor"] + (QUICK if args.quick else []) + list(args.overrides)
    ls_base = base + quick_ls
    if args.quick:
        args.ppo_epochs = args.ppo_epochs or 2
    args.output.mkdir(parents=True, exist_ok=True)

    repeats = 200 if args.quick else 2000
    emit("linearization_us_per_step", linearization_us_per_step(ls_base, repeats))
    curves, paths = {}, {}
    middle = sorted(args.scales)[len(args.scales) // 2] if args.scales else None
    for scale in args.scales:
        overrides = base + [f"nominal_scale={scale}"]
        results = scale_phase(args, scale, overrides, quick_ls, quick_ppo, curves)
        if scale == middle:
            paths = results
    for reference, results in paths.items():
        title = f"{reference.replace('_', '-')} at nominal scale {middle:g}"
        plot_tracking_3d(results, args.output / f"fig3a_{reference}.png", title)
    if curves:
        plot_learning_curves(curves, args.output / "fig3b_learning_curves.png")
    print(f"figures: {args.output}")
    reference_loop.finish()


def scale_phase(
    args, scale: float, overrides: list[str], quick_ls: list[str], quick_ppo: list[str], curves
) -> dict[str, dict]:
    """One nominal scaling: least squares, PPO (its curve into ``curves``) and both
    references' tracking; returns each reference's tracking results."""
    tag = f"scale_{scale:g}"
    ls_overrides = ["learner=least-squares", *overrides, *quick_ls]
    ls_config = load_config(args.config, ls_overrides)
    problem, ls, evaluator, wall, _, _ = train(ls_config, every=10**9)
    losses = evaluator.evaluate(ls.theta)
    emit(f"{tag}.ls_wall_s", wall)
    emit(f"{tag}.ls_normalised_loss", losses.normalised)
    emit(f"{tag}.ls_gap_closed", losses.gap_closed)
    emit(f"{tag}.ls_transitions", sum(int(h["transitions"]) for h in ls.history))
    emit(f"{tag}.ideal_normalised_loss", losses.ideal / losses.nominal)
    ppo_problem, ppo = None, None
    if not args.no_ppo:
        ppo_problem, ppo = ppo_phase(args, scale, overrides + quick_ppo, curves)
    return {
        reference: tracking_phase(
            args, tag, reference, ls_overrides, (problem, ls.theta), (ppo_problem, ppo)
        )
        for reference in REFERENCES
    }


def ppo_phase(args, scale: float, overrides: list[str], curves) -> tuple:
    """PPO at one scaling: its costs, losses and curve (saved, and into ``curves``);
    returns its problem and learner."""
    tag = f"scale_{scale:g}"
    # The MLP: the system's basis for PPO.
    ppo_overrides = ["learner=ppo", *overrides]
    ppo_overrides += process_worker_overrides(args.workers)
    if args.ppo_epochs:
        ppo_overrides.append(f"learner.epochs={args.ppo_epochs}")
    ppo_config = load_config(args.config, ppo_overrides)
    every = max(1, ppo_config.learner.epochs // 50)
    ppo_problem, ppo, ppo_eval, ppo_wall, curve, sim_cpu = train(ppo_config, every)
    ppo_losses = ppo_eval.evaluate(ppo.theta)
    emit_ppo_costs(tag, ppo, ppo_wall, sim_cpu)
    emit(f"{tag}.ppo_normalised_loss", ppo_losses.normalised)
    emit(f"{tag}.ppo_gap_closed", ppo_losses.gap_closed)
    emit(f"{tag}.ppo_diverged_rollouts", sum(int(h["diverged"]) for h in ppo.history))
    curves[scale] = (curve, ppo_losses.nominal)
    save_curve(args.output / f"curve_scale_{scale:g}.json", curve, ppo_losses.nominal)
    return ppo_problem, ppo


def tracking_phase(args, tag: str, reference: str, ls_overrides, ls, ppo) -> dict:
    """One reference tracked by ideal, nominal, least squares (``ls``: its problem and
    theta), PPO (``ppo``: its problem and learner, or None) and the desired linear system;
    their RMS errors; returns the results."""
    (problem, ls_theta), (ppo_problem, ppo_learner) = ls, ppo
    choice = f"tracking.reference={reference.replace('_', '-')}"
    tracking = load_config(args.config, ls_overrides + [choice]).tracking
    results = {
        "ideal": track(problem, "ideal", None, tracking),
        "nominal": track(problem, "nominal", None, tracking),
        "least squares": track(problem, "learned", ls_theta, tracking),
    }
    if ppo_problem is not None:
        results["ppo"] = track(ppo_problem, "learned", ppo_learner.theta, tracking)
    results["linear"] = track_linear_reference(problem, tracking)  # the floor
    named = (("ideal", "ideal"), ("nominal", "nominal"), ("least squares", "ls"))
    for name, key in (*named, ("linear", "linear")):
        emit(f"{tag}.{reference}.rms_{key}", results[name].rms_error)
    if "ppo" in results:
        emit(f"{tag}.{reference}.rms_ppo", results["ppo"].rms_error)
    return results


def emit_ppo_costs(tag: str, ppo, wall: float, simulation_cpu_s: float) -> None:
    """PPO's wall time, per epoch, its split between simulation (rollout collection) and
    update, and the simulation's CPU per transition (every process's, so on two workers
    about twice the wall per transition)."""
    epochs = max(ppo.epoch, 1)
    sim = sum(h["time_simulation_s"] for h in ppo.history)
    update = sum(h["time_update_s"] for h in ppo.history)
    transitions = sum(int(h["transitions"]) for h in ppo.history)
    emit(f"{tag}.ppo_epochs", ppo.epoch)
    emit(f"{tag}.ppo_wall_s", wall)
    emit(f"{tag}.ppo_simulation_share", sim / max(wall, 1e-9))
    emit(f"{tag}.ppo_update_share", update / max(wall, 1e-9))
    emit(f"{tag}.ppo_s_per_epoch", wall / epochs)
    emit(f"{tag}.ppo_simulation_s_per_epoch", sim / epochs)
    emit(f"{tag}.ppo_update_s_per_epoch", update / epochs)
    emit(f"{tag}.ppo_cpu_ms_per_transition", 1e3 * simulation_cpu_s / max(transitions, 1))


def save_curve(path: Path, curve: list[tuple[int, float]], nominal: float) -> None:
    epochs, losses = zip(*curve, strict=True)
    document = {"epochs": list(epochs), "losses": list(losses), "nominal_loss": nominal}
    path.write_text(json.dumps(document, indent=1), encoding="utf-8")


def load_curves(folders: list[Path]) -> dict[float, tuple[list, float]]:
    """The curves saved by earlier runs in ``folders``, by scaling."""
    curves = {}
    for folder in folders:
        files = sorted(folder.glob("curve_scale_*.json"))
        if not files:
            raise SystemExit(f"error: no curve_scale_*.json in {folder}")
        for path in files:
            document = json.loads(path.read_text(encoding="utf-8"))
            scale = float(path.stem.removeprefix("curve_scale_"))
            pairs = list(zip(document["epochs"], document["losses"], strict=True))
            curves[scale] = (pairs, float(document["nominal_loss"]))
    return curves


def plot_learning_curves(curves: dict[float, tuple[list, float]], path: Path) -> None:
    """Fig. 3b: each scaling's held-out loss per epoch, its nominal's loss dashed."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for scale, (curve, nominal) in sorted(curves.items()):
        epochs, values = zip(*curve, strict=True)
        (line,) = ax.semilogy(epochs, values, "o-", ms=3, label=f"nominal x {scale:g}")
        ax.axhline(nominal, color=line.get_color(), ls="--", lw=0.8)
    ax.set_xlabel("epoch")
    ax.set_ylabel("held-out mean loss  l")
    ax.set_title("PPO learning curves, quadrotor")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    main()
