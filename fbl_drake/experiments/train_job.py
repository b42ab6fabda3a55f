"""The main job: train a correction, evaluate it, and write a run folder."""

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from fbl_drake.analysis.persistency_of_excitation import (
    ExcitationReport,
    excitation_of_distribution,
)
from fbl_drake.analysis.visited_transitions import VisitedTransitions
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.make_parameterization import make_parameterization
from fbl_drake.diagrams.tracking_diagram import TrackingResult
from fbl_drake.experiments.config import LEARNERS, ExperimentConfig, dump_config, load_config
from fbl_drake.experiments.evaluation import (
    Evaluator,
    LossEvaluation,
    build_tracking,
    track_all,
    tracking_figures,
)
from fbl_drake.experiments.figures import (
    plot_learning_curve,
    plot_tracking,
    plot_tracking_3d,
    plot_tracking_error,
)
from fbl_drake.experiments.json_files import dumps_strict
from fbl_drake.learning.learner import Callback, Learner
from fbl_drake.learning.make_rollout_worker import make_rollout_worker
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_worker import RolloutWorker
from fbl_drake.plants import PLANT_FACTORIES, PlantFactory

CONFIG_FILE, CHECKPOINT_FILE, METRICS_FILE, EVALUATION_FILE, VISITED_FILE = (
    "config.yaml",
    "checkpoint.pt",
    "metrics.jsonl",
    "evaluation.json",
    "visited.npz",
)
#: Epochs between saves of the visited (x, v), and after the last; a run resumed after an
#: interruption lacks the transitions of the epochs since the last save.
VISITED_SAVE_EVERY = 50


def build_factory(config: ExperimentConfig) -> PlantFactory:
    """The plant family of ``config`` with its settings."""
    options: dict[str, Any] = {"rate_limit": config.rate_limit}
    if config.system == "quadrotor":
        options["attitude"] = config.attitude
    if config.system == "arm":
        options["effects"] = config.arm
        options["joint_range"] = config.arm.joint_range
    return PLANT_FACTORIES[config.system](**options)


def build_problem(config: ExperimentConfig) -> LinearizationProblem:
    """The plant family, nominal model and seeded basis of ``config``."""
    config.validate()
    factory = build_factory(config)
    rng = np.random.default_rng([config.seed, 1])  # the basis's own stream of the seed
    box = factory.default_state_box()
    samples = box.sample(rng, config.basis.num_state_samples)
    parameterization = make_parameterization(
        config.basis.kind,
        samples,
        factory.angle_indices,
        factory.num_outputs,
        rng,
        num_functions=config.basis.num_functions,
        width_scale=config.basis.width_scale,
        degree=config.basis.degree,
        feature_indices=factory.feature_indices,
        hidden_sizes=config.basis.hidden_sizes,
        input_scale=factory.input_scale,
        mlp_structure=config.basis.mlp_structure,
        cos_degree=config.basis.cos_degree,
    )
    return LinearizationProblem(
        factory,
        config.nominal_scale,
        config.dt,
        config.num_steps,
        parameterization,
        state_box=box,
        divergence_penalty=config.divergence_penalty,
        integrator_accuracy=config.integrator_accuracy,
        virtual_input_radius=config.virtual_input_radius,
    )


def build_worker(config: ExperimentConfig, problem: LinearizationProblem) -> RolloutWorker:
    """The training rollout worker of ``config.workers`` (serial, processes or Ray actors);
    close it when done (it is a context manager)."""
    w = config.workers
    return make_rollout_worker(
        problem, w.backend, w.num_workers, "learned", ray_address=w.ray_address
    )


def make_learner(
    config: ExperimentConfig, problem: LinearizationProblem, worker: RolloutWorker | None = None
) -> Learner:
    """The learner ``config.learner`` of the registry, with its settings and seed
    (``worker``: its rollout worker; None: a serial one)."""
    seed = int(np.random.SeedSequence([config.seed, 2]).generate_state(1)[0])
    entry = LEARNERS[config.learner]
    return entry.learner_class(
        problem, getattr(config, entry.config_attribute), worker=worker, seed=seed
    )


@dataclass
class RunResult:
    """What the main job measured."""

    run_dir: Path
    losses: LossEvaluation
    tracking: dict[str, TrackingResult]
    wall_time_s: float
    transitions: int
    divergences: int
    excitation: ExcitationReport | None = None
    #: The outputs the tracking figures score (None: all).
    tracking_outputs: tuple[int, ...] | None = None
    #: The plant's effort limits (None: it has none).
    effort_limits: np.ndarray | None = None
    #: Training steps whose applied input was at an effort limit.
    steps_at_effort_limit: int = 0

    def summary(self) -> dict[str, float]:
        figures = self.losses.figures()
        figures.update(tracking_figures(self.tracking, self.tracking_outputs, self.effort_limits))
        if self.effort_limits is not None:
            figures["effort_limit_share_training"] = self.steps_at_effort_limit / max(
                self.transitions, 1
            )
        if self.excitation is not None:
            figures["gram_rank"] = self.excitation.rank
            figures["gram_dimension"] = self.excitation.dimension
            # inf when rank-deficient (null in evaluation.json); the one on the numerical
            # range is finite whenever the Gram matrix is not zero.
            figures["gram_condition_number"] = self.excitation.condition_number
            figures["gram_condition_number_range"] = self.excitation.range_condition_number
        figures["transitions"] = self.transitions
        figures["diverged_rollouts"] = self.divergences
        figures["wall_time_s"] = self.wall_time_s
        return figures


def run_training(
    config: ExperimentConfig,
    run_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    render: bool = True,
    log: Callable[[str], None] = print,
    callback: Callback | None = None,
) -> RunResult:
    """Train ``config.learner``, evaluate, and write the run folder ``run_dir``.

    The folder gets ``config.yaml`` (resolved), ``checkpoint.pt`` (atomic, every
    ``config.checkpoint_every`` epochs), ``metrics.jsonl`` (one line per epoch),
    ``visited.npz`` (the (x, v) of the training transitions, thinned to at most 100,000,
    for ``analyse gram RUN_DIR``), ``evaluation.json`` and ``figures/`` (learning curve,
    tracking, rendered diagrams).

    Args:
        resume: continue from ``run_dir/checkpoint.pt``; the run folder's config must be
            the same as ``config`` (except the epoch count, which may grow).
        callback: called as ``callback(learner, metrics)`` after each epoch, once the job
            has added its own metrics (``normalised_batch_loss``, and
            ``heldout_normalised`` on evaluated epochs) and written the epoch's line of
            ``metrics.jsonl``; returning False stops training there (the checkpoint
            holds that epoch, and evaluation follows as after the last one).

    Rollouts run on ``config.workers``' backend; its processes or actors are stopped when
    the job ends, however it ends (the checkpoint then holds the last completed epoch, and
    ``resume`` may continue on any backend).

    Raises:
        FileExistsError: if ``run_dir`` holds a checkpoint and ``resume`` is False.
    """
    start = time.perf_counter()
    run_dir = Path(run_dir)
    checkpoint = run_dir / CHECKPOINT_FILE
    if checkpoint.exists() and not resume:
        raise FileExistsError(
            f"{run_dir} already holds a run; pass --resume or choose another --output"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "figures").mkdir(exist_ok=True)
    (run_dir / CONFIG_FILE).write_text(dump_config(config), encoding="utf-8")

    problem = build_problem(config)
    with build_worker(config, problem) as worker:
        return _train_and_evaluate(
            config, problem, worker, run_dir, start, resume, progress, render, log, callback
        )


def _train_and_evaluate(
    config: ExperimentConfig,
    problem: LinearizationProblem,
    worker: RolloutWorker,
    run_dir: Path,
    start: float,
    resume: bool,
    progress: bool,
    render: bool,
    log: Callable[[str], None],
    user_callback: Callback | None = None,
) -> RunResult:
    """The body of :func:`run_training`, once the run folder and the worker exist."""
    checkpoint = run_dir / CHECKPOINT_FILE
    learner = make_learner(config, problem, worker)
    if resume and checkpoint.exists():
        learner.load(checkpoint)
        log(f"resumed {config.learner} from {checkpoint} at epoch {learner.epoch}")
    evaluator = Evaluator(problem, config.evaluation, learned_worker=learner.worker)
    nominal_loss = evaluator.mean_loss("nominal")
    epochs = learner.planned_epochs
    visited_path = run_dir / VISITED_FILE
    visited = VisitedTransitions()
    if resume and visited_path.exists():
        visited = VisitedTransitions.load(visited_path)
        visited.truncate(min(learner.epoch, visited.num_epochs))

    every = config.evaluation.every  # short runs are evaluated after every epoch
    metrics_path = run_dir / METRICS_FILE
    with metrics_path.open("w", encoding="utf-8") as f:  # rewritten from the checkpoint's history
        for row in learner.history:
            f.write(dumps_strict(row) + "\n")
    bar = tqdm(
        total=epochs,
        initial=learner.epoch,
        desc=f"{config.learner}",
        disable=not progress,
        unit="epoch",
        dynamic_ncols=True,
    )

    def callback(lr: Learner, metrics: dict[str, float]) -> bool | None:
        metrics["normalised_batch_loss"] = metrics["batch_loss"] / nominal_loss
        if lr.epoch % every == 0 or lr.epoch in (1, epochs) or epochs <= every:
            metrics["heldout_normalised"] = evaluator.mean_loss("learned", lr.theta) / nominal_loss
        with metrics_path.open("a", encoding="utf-8") as f:
            f.write(dumps_strict(metrics) + "\n")
        stop = user_callback is not None and user_callback(lr, metrics) is False
        visited.add(lr.last_batch)
        if lr.epoch % VISITED_SAVE_EVERY == 0 or lr.epoch == epochs or stop:
            visited.save(visited_path)  # ~50 ms for 100,000 rows: not every epoch
        bar.update(1)
        bar.set_postfix(loss=f"{metrics['normalised_batch_loss']:.3g}")
        return False if stop else None

    learner.learn(
        epochs,
        callback=callback,
        checkpoint_path=checkpoint,
        checkpoint_every=config.checkpoint_every,
    )
    bar.close()

    losses = evaluator.evaluate(learner.theta)
    tracking = track_all(problem, learner.theta, config.tracking)
    excitation = None
    if isinstance(problem.parameterization, LinearCorrection):
        # Persistency of excitation of the basis under X x V (one block of the Hessian of P).
        excitation = excitation_of_distribution(
            problem.parameterization,
            problem.state_box,
            20 * problem.parameterization.num_design,
            np.random.default_rng(config.evaluation.seed),
            v_radius=problem.virtual_input_radius,
        )
    result = RunResult(
        run_dir,
        losses,
        tracking,
        time.perf_counter() - start,
        transitions=sum(int(h["transitions"]) for h in learner.history),
        divergences=sum(int(h["diverged"]) for h in learner.history),
        excitation=excitation,
        tracking_outputs=problem.factory.tracking_outputs,
        effort_limits=problem.factory.effort_limits,
        steps_at_effort_limit=sum(int(h.get("at_effort_limit", 0)) for h in learner.history),
    )
    plot_learning_curve(
        learner.history,
        nominal_loss,
        run_dir / "figures" / "learning_curve.png",
        title=f"{config.system}, {config.learner}",
    )
    write_tracking_figures(problem, config, tracking, run_dir / "figures" / "tracking")
    if render:
        render_run_diagrams(problem, config, learner.theta, run_dir / "figures")
    summary = result.summary()
    (run_dir / EVALUATION_FILE).write_text(dumps_strict(summary, indent=2), encoding="utf-8")
    return result


def write_tracking_figures(
    problem: LinearizationProblem,
    config: ExperimentConfig,
    results: dict[str, TrackingResult],
    stem: Path,
) -> list[Path]:
    """The tracking plot ``<stem>.png`` (one panel per output), the error over time
    ``<stem>_error.png`` (the paper's Fig. 2b; per period for a square wave) and, for
    plants with a 3-D position (the quadrotor), its path ``<stem>_3d.png`` (Fig. 3a)."""
    factory = problem.factory
    title = f"{config.tracking.reference} tracking, {config.system}"
    period = config.tracking.period if config.tracking.reference == "square-wave" else None
    paths = [
        plot_tracking(
            results, stem.with_suffix(".png"), title=title, output_labels=factory.output_labels
        ),
        plot_tracking_error(
            results,
            stem.with_name(stem.name + "_error.png"),
            title=f"{title}: tracking error",
            outputs=factory.tracking_outputs,
            period=period,
        ),
    ]
    if factory.tracking_outputs is not None and len(factory.tracking_outputs) == 3:
        path = stem.with_name(stem.name + "_3d.png")
        paths.append(plot_tracking_3d(results, path, title, factory.tracking_outputs))
    return paths


def render_run_diagrams(
    problem: LinearizationProblem,
    config: ExperimentConfig,
    theta: np.ndarray | None,
    folder: Path,
    format: str = "svg",
) -> list[Path]:
    """Render the training and tracking diagrams of a problem (svg, png or dot)."""
    from fbl_drake.diagrams.render import RenderDiagram

    training = problem.build_training_diagram("learned")
    tracking = build_tracking(problem, "learned", theta, config.tracking)
    return [
        RenderDiagram(training.diagram, folder / f"training_diagram.{format}"),
        RenderDiagram(tracking.diagram, folder / f"tracking_diagram.{format}"),
    ]


def load_run(
    run_dir: str | Path, overrides: tuple[str, ...] = ()
) -> tuple[ExperimentConfig, LinearizationProblem, Learner]:
    """Config, problem and learner (theta from the checkpoint) of a run folder."""
    run_dir = Path(run_dir)
    config = load_config(run_dir / CONFIG_FILE, overrides)
    problem = build_problem(config)
    learner = make_learner(config, problem)
    learner.load(run_dir / CHECKPOINT_FILE)
    return config, problem, learner


def format_figures(figures: dict[str, float]) -> str:
    """One ``name: value`` per line (a diverged figure prints ``inf``)."""
    lines = []
    for name, value in figures.items():
        if isinstance(value, float):
            text = "inf" if math.isinf(value) else f"{value:.6g}"
        else:
            text = str(value)
        lines.append(f"{name}: {text}")
    return "\n".join(lines)
