"""Ablations of the arm's task-space law (``arm-hand``, docs/task_space.md): what its metric,
its posture task, the posture task's hold inertia H and the posture stiffness k_p do.

Every run tracks the family's 0.15 m circle (period 5 s) from a start on it, LQR 30 : 1,
through :func:`fbl_drake.experiments.evaluation.track` (the tracking diagram: reference,
LQR, the law, a zero-order hold of period dt, the plant). Only the law changes, by the
controller's own options (``metric=``, ``posture=``: a :class:`PostureTask` or none,
``hold_inertia=``), through a subclass of the family's factory (:class:`LawVariant`).

- ``metric_*`` and ``posture_none_*``: the description's continuous plant (``-o
  arm.effects=[] arm.time_step=0``: the rigid-body model the laws are derived on, its
  effort limits kept), under the law of that same model, so only the hold (dt = 0.1 ms,
  1 ms, 50 ms) keeps y'' from v; the posture task at the family's k_p = 40, k_d = 2 sqrt 40
  and H = d dt / 2 for the run's hold dt. ``metric_euclidean_*``: G = I (least u^T u);
  ``metric_inertia_*``: G = B^T M^-1 B (the default); ``posture_none_*``: tau_0 = 0.
- ``hold_*``: the family's true arm (every unmodelled effect, discrete at 2 ms, the 50 ms
  hold), the ideal law (the true rigid body), 10 s, at k_p = 10 and 40: H = 0
  (``hold_none``), H in the posture task (``hold_posture``, the family's law) and H in the
  metric too, G = B^T (M + H)^-1 B (``hold_metric``, :class:`HeldMetricController`).
- ``kp10_3x5000_*``, ``kp40_3x5000_*``: least squares with the family's defaults (3 rounds
  of 5,000 one-step rollouts of the true arm, polynomials of degree 2, seeded) on the
  family with k_p = 10 (k_d = 2 sqrt 10) or its own k_p = 40, then 10 s of the learned and
  nominal laws on the true arm (``kp40_3x5000_learned_rms`` is ``bench/plants_hand.py``'s
  ``arm_hand_rms_learned``); ``kp10_2x3000_learned_*``, ``kp40_2x3000_learned_*``: the
  learned law of 2 rounds of 3,000 (the budget k_p = 40 was chosen on).

Per run: ``<run>_rms`` the hand's RMS error (m; ``inf`` if the run diverged),
``<run>_diverged`` (1 or 0; then also ``<run>_end_s``, the last sample's time, s, and
``<run>_rms_before_end``, the RMS over the samples logged until then, m),
``<run>_excursion`` the largest |q_i(t) - q_i(0)| over joints and time (rad) and
``<run>_excursion_joint`` that joint; ``hold_*`` runs also ``<run>_w2_excursion``, the wrist
roll's (right_w2); the learned and nominal runs also ``<run>_outside_x``, the farthest any
joint angle went outside X (rad; 0: it stayed inside), ``<run>_left_x_s``, when one first
did, ``<run>_lost_s``, when the hand was first farther from its desired position than the
circle's radius (s; ``inf``: never), and ``<run>_e0_min``, the elbow roll's least angle.

``--smoke``: every run 0.1 s, training 1 round of 100 rollouts (about 10 s). Seeded
(``--seed``): the same numbers on every run.

    python bench/task_space_variants.py [--smoke] [--seed N]
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import math
import time

import numpy as np

from fbl_drake.diagrams.tracking_diagram import TrackingResult
from fbl_drake.experiments.config import SYSTEMS, apply_overrides, defaults_for
from fbl_drake.experiments.evaluation import track
from fbl_drake.experiments.train_job import build_problem, format_figures, make_learner
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.plants.arm import ArmFactory
from fbl_drake.plants.arm_hand import ArmHandFactory, MakeHandLinearization
from fbl_drake.plants.arm_plant import JOINTS, ArmParams
from fbl_drake.systems.task_space_linearizing_controller import (
    TaskSpaceLinearizingController,
)

#: The description's continuous plant as the family's true plant (its effort limits kept).
DESCRIPTION = ("arm.effects=[]", "arm.time_step=0")
#: (run, metric, posture task on, hold dt (s), duration (s)) on the description.
DESCRIPTION_RUNS = (
    ("metric_euclidean_0.1ms", "euclidean", True, 1e-4, 1.0),
    ("metric_inertia_0.1ms", "inertia", True, 1e-4, 1.0),
    ("metric_euclidean_1ms", "euclidean", True, 1e-3, 10.0),
    ("metric_inertia_1ms", "inertia", True, 1e-3, 10.0),
    ("metric_euclidean_50ms", "euclidean", True, 0.05, 10.0),
    ("metric_inertia_50ms", "inertia", True, 0.05, 10.0),
    ("posture_none_1ms", "inertia", False, 1e-3, 10.0),
    ("posture_none_50ms", "inertia", False, 0.05, 10.0),
)
#: Where H enters the ideal law on the true arm: nowhere, the posture task, the metric too.
HOLD_RUNS = ("none", "posture", "metric")
#: The smoke budget's overrides of the family's training defaults.
SMOKE_TRAINING = ("learner.rounds=1", "learner.rollouts_per_round=100")
#: The learned runs' training budgets: (rounds, rollouts per round); the family's first.
LEARNED_BUDGETS = ((3, 5000), (2, 3000))
#: Every run's length in the smoke budget (s).
SMOKE_DURATION = 0.1
WRIST_ROLL = JOINTS.index("right_w2")
ELBOW_ROLL = JOINTS.index("right_e0")


class HeldMetricController(TaskSpaceLinearizingController):
    """The task-space law with H in its metric as well as in the posture task:
    G = B^T (M + H)^-1 B, the variant docs/task_space.md reports tracking worse."""

    def _metric_root(self, terms):
        B = self._actuation
        G = B.T @ np.linalg.solve(terms.mass_matrix + self._hold_inertia, B)
        return np.linalg.cholesky(np.linalg.inv(G))


class LawVariant(ArmHandFactory):
    """The ``arm-hand`` family with its law's options set: ``metric`` (``inertia``,
    ``euclidean``, or ``held``: :class:`HeldMetricController`), ``posture`` (False: no
    posture task) and ``hold_scale``, H as a multiple of the family's (d dt / 2 at the
    0.05 s hold). The other keyword arguments are :class:`ArmHandFactory`'s."""

    def __init__(self, metric="inertia", posture=True, hold_scale=1.0, **options):
        super().__init__(**options)
        self.metric = metric
        self.posture = self.posture if posture else None
        self.hold_inertia = tuple(hold_scale * h for h in self.hold_inertia)

    def make_controller(self, params: ArmParams) -> TaskSpaceLinearizingController:
        cls, metric = TaskSpaceLinearizingController, self.metric
        if metric == "held":
            cls, metric = HeldMetricController, "inertia"
        return cls(
            MakeHandLinearization(params.rigid_body()),
            self.posture,
            self.max_condition,
            metric=metric,
            hold_inertia=self.hold_inertia,
        )


def variant_problem(config, kp: float = 40.0, **law) -> LinearizationProblem:
    """``config``'s problem with the family's law changed by ``law`` (:class:`LawVariant`)
    and the posture stiffness ``kp`` (critically damped, k_d = 2 sqrt kp)."""
    problem = build_problem(config)
    options = SYSTEMS[config.system].factory_options(config)
    factory = LawVariant(
        **law, **options, posture_stiffness=kp, posture_damping=2.0 * math.sqrt(kp)
    )
    return LinearizationProblem(
        factory,
        problem.nominal_scale,
        problem.reference.dt,
        problem.num_steps,
        problem.parameterization,
        state_box=problem.state_box,
        divergence_penalty=problem.divergence_penalty,
        integrator_accuracy=problem.integrator_accuracy,
        virtual_input_radius=problem.virtual_input_radius,
    )


def run_figures(
    name: str, result: TrackingResult, box=None, radius: float = math.inf
) -> tuple[dict, np.ndarray]:
    """The figures of one tracking run (see the module docstring; with the state box X
    ``box``, how far and when the joints left it, and when the hand was ``radius`` off)
    and each joint's excursion (rad)."""
    q = result.x[:, : len(JOINTS)]
    finite = np.all(np.isfinite(result.y), axis=1)
    error = result.y[finite] - result.y_desired[finite]
    excursion = np.max(np.abs(q[finite] - q[0]), axis=0)
    figures = {f"{name}_rms": result.rms_error, f"{name}_diverged": int(result.diverged)}
    if result.diverged:
        figures[f"{name}_end_s"] = float(result.times[-1])
        figures[f"{name}_rms_before_end"] = float(np.sqrt(np.mean(error**2)))
    figures[f"{name}_excursion"] = float(excursion.max())
    figures[f"{name}_excursion_joint"] = JOINTS[int(np.argmax(excursion))].removeprefix("right_")
    if box is not None:
        figures.update(box_figures(name, result, box, radius))
    return figures, excursion


def first_time(times: np.ndarray, mask: np.ndarray) -> float:
    """The first of ``times`` where ``mask`` holds (inf: nowhere)."""
    return float(times[np.argmax(mask)]) if np.any(mask) else math.inf


def box_figures(name: str, result: TrackingResult, box, radius: float) -> dict[str, float]:
    """How far and when a run's joints left X, when its hand was ``radius`` (m) off, and
    the elbow roll's least angle."""
    finite = np.all(np.isfinite(result.y), axis=1)
    times, q = result.times[finite], result.x[finite, : len(JOINTS)]
    low, high = np.asarray(box.low)[: len(JOINTS)], np.asarray(box.high)[: len(JOINTS)]
    outside = np.maximum(np.maximum(low - q, q - high), 0.0).max(axis=1)
    return {
        f"{name}_outside_x": float(outside.max()),
        f"{name}_left_x_s": first_time(times, outside > 0),
        f"{name}_lost_s": first_time(times, result.error_norms()[finite] > radius),
        f"{name}_e0_min": float(q[:, ELBOW_ROLL].min()),
    }


def description_figures(base, smoke: bool) -> dict[str, float]:
    """The metric and no-posture runs on the description's continuous plant."""
    figures = {}
    for name, metric, posture, dt, duration in DESCRIPTION_RUNS:
        length = SMOKE_DURATION if smoke else duration
        config = apply_overrides(base, (*DESCRIPTION, f"dt={dt}", f"tracking.duration={length}"))
        hold_scale = dt / ArmFactory.INPUT_SCALE_HOLD  # H = d dt / 2 for this hold
        problem = variant_problem(config, metric=metric, posture=posture, hold_scale=hold_scale)
        figures.update(run_figures(name, track(problem, "ideal", None, config.tracking))[0])
    return figures


def hold_figures(base, smoke: bool) -> dict[str, float]:
    """The ideal law on the true arm with H nowhere, in the posture task, in the metric."""
    figures = {}
    config = apply_overrides(base, [f"tracking.duration={SMOKE_DURATION}"] if smoke else [])
    for kp in (10.0, 40.0):
        for where in HOLD_RUNS:
            law = {"hold_scale": 0.0} if where == "none" else {}
            if where == "metric":
                law["metric"] = "held"
            problem = variant_problem(config, kp, **law)
            name = f"hold_{where}_kp{kp:g}"
            run, excursion = run_figures(name, track(problem, "ideal", None, config.tracking))
            figures.update(run)
            figures[f"{name}_w2_excursion"] = float(excursion[WRIST_ROLL])
    return figures


def learned_figures(base, kp: float, rounds: int, rollouts: int, smoke: bool) -> dict:
    """Least squares (the family's defaults, ``rounds`` of ``rollouts``) at posture
    stiffness ``kp``, then the learned and nominal laws' tracking on the true arm."""
    budget = [f"learner.rounds={rounds}", f"learner.rollouts_per_round={rollouts}"]
    smoke_budget = [*SMOKE_TRAINING, f"tracking.duration={SMOKE_DURATION}"]
    config = apply_overrides(base, smoke_budget if smoke else budget)
    problem = variant_problem(config, kp)
    start = time.perf_counter()
    learner = make_learner(config, problem)
    learner.learn()
    run = f"kp{kp:g}_{rounds}x{rollouts}"
    figures = {f"{run}_train_wall_s": time.perf_counter() - start}
    radius = config.tracking.reference.radius
    # The nominal law does not depend on the training: one run of it, at the first budget.
    first = (rounds, rollouts) == LEARNED_BUDGETS[0]
    for controller in ("learned", "nominal") if first else ("learned",):
        theta = learner.theta if controller == "learned" else None
        result = track(problem, controller, theta, config.tracking)
        name = f"{run}_{controller}"
        figures.update(run_figures(name, result, problem.state_box, radius)[0])
    return figures


def measure(smoke: bool = False, seed: int = 0):
    """Every figure of the module docstring, seeded: one dict per part as it finishes."""
    base = apply_overrides(defaults_for("arm-hand"), [f"seed={seed}"])
    for part in (description_figures, hold_figures):
        began = time.perf_counter()
        figures = part(base, smoke)
        figures[f"{part.__name__.removesuffix('_figures')}_wall_s"] = time.perf_counter() - began
        yield figures
    for rounds, rollouts in LEARNED_BUDGETS:
        for kp in (10.0, 40.0):
            yield learned_figures(base, kp, rounds, rollouts, smoke)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny budget (about 10 s)")
    parser.add_argument("--seed", type=int, default=0, help="the experiment's seed (default 0)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    for figures in measure(args.smoke, args.seed):
        print(format_figures(figures), flush=True)
    print(format_figures({"task_space_variants_wall_s": time.perf_counter() - start}))


if __name__ == "__main__":
    main()
