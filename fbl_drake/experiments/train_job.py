"""The main job: train a correction, evaluate it, and write a run folder."""

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fbl_drake.analysis.persistency_of_excitation import (
    ExcitationReport,
    excitation_of_distribution,
)
from fbl_drake.analysis.visited_transitions import VisitedTransitions
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.diagrams.tracking_diagram import TrackingResult
from fbl_drake.experiments.config import (
    LEARNERS,
    SYSTEMS,
    ExperimentConfig,
    SquareWaveConfig,
    dump_config,
    load_config,
)
from fbl_drake.experiments.evaluation import (
    Evaluator,
    LossEvaluation,
    build_tracking,
    track_all,
    tracking_figures,
)
from fbl_drake.experiments.figures import (
    plot_coverage,
    plot_learning_curve,
    plot_online,
    plot_tracking,
    plot_tracking_3d,
    plot_tracking_error,
)
from fbl_drake.experiments.json_files import dumps_strict
from fbl_drake.experiments.visited_coverage import VisitedCoverage
from fbl_drake.experiments.worker_backends import WORKER_BACKENDS, build_worker
from fbl_drake.learning.learner import Callback, Learner
from fbl_drake.learning.problem import LinearizationProblem, make_correction
from fbl_drake.learning.rollout_worker import RolloutWorker
from fbl_drake.plants import PlantFactory
from fbl_drake.robot.robot_fleet_worker import RobotFleetWorker
from fbl_drake.robot.robot_rollout_worker import ONLINE_FILE, RobotRolloutWorker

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
    """The plant family of ``config`` with its settings (:data:`SYSTEMS`)."""
    return SYSTEMS[config.system].build_factory(config)


def build_problem(config: ExperimentConfig) -> LinearizationProblem:
    """The plant family, nominal model and seeded basis of ``config``."""
    config.validate()
    factory = build_factory(config)
    box = factory.default_state_box()
    parameterization = make_correction(factory, config.basis, box, config.seed)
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
        blocks=config.workers.blocks,
    )


def make_learner(
    config: ExperimentConfig, problem: LinearizationProblem, worker: RolloutWorker | None = None
) -> Learner:
    """The learner of ``config.learner`` (its entry of :data:`LEARNERS`), with those
    settings and the seed (``worker``: its rollout worker; None: a serial one)."""
    seed = int(np.random.SeedSequence([config.seed, 2]).generate_state(1)[0])
    entry = LEARNERS[config.learner_name]
    return entry.learner_class(
        problem, config.learner, worker=worker, seed=seed, divergence_stop=config.divergence_stop
    )


@dataclass
class TrainingResult:
    """What any training run measured (:func:`run_training`): a :class:`RunResult` in
    simulation, a :class:`RobotRunResult` on a robot.

    Attributes:
        run_dir: the run folder.
        wall_time_s: the run's time, from start to its figures.
        transitions: training transitions collected.
    """

    run_dir: Path
    wall_time_s: float
    transitions: int

    def summary(self) -> dict[str, float]:
        """The figures ``evaluation.json`` holds and the command line prints."""
        raise NotImplementedError


@dataclass
class RobotRunResult(TrainingResult):
    """What training on a robot measured (its tracking is ``fbl_drake control RUN``'s)."""

    first_batch_loss: float
    last_batch_loss: float
    robot: dict[str, float]

    def summary(self) -> dict[str, float]:
        return {
            "transitions": self.transitions,
            "first_batch_loss": self.first_batch_loss,
            "last_batch_loss": self.last_batch_loss,
            "last_over_first": self.last_batch_loss / self.first_batch_loss,
            **self.robot,
            "wall_time_s": self.wall_time_s,
        }


@dataclass
class RunResult(TrainingResult):
    """What the main job measured in simulation: held-out losses and tracking runs."""

    losses: LossEvaluation
    tracking: dict[str, TrackingResult]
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
) -> TrainingResult:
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

    Returns:
        A :class:`RunResult` (held-out losses, tracking runs), or on a robot
        (``workers.backend: robot``) a :class:`RobotRunResult`, which has no tracking in
        simulation (``fbl_drake control RUN`` tracks on the robot).

    Raises:
        FileExistsError: if ``run_dir`` holds a checkpoint and ``resume`` is False.
        ConfigError: for a backend that cannot start (``ray`` without Ray installed).
    """
    start = time.perf_counter()
    run_dir = Path(run_dir)
    if (run_dir / CHECKPOINT_FILE).exists() and not resume:
        raise FileExistsError(
            f"{run_dir} already holds a run; pass --resume or choose another --output"
        )
    caveat = SYSTEMS[config.system].caveats.get(type(config.learner))
    if caveat:
        log(f"note: {caveat}")
    problem = build_problem(config)
    # Before the folder (no folder on failure); a robot's worker connects on first use.
    with build_worker(config, problem, run_dir) as worker:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "figures").mkdir(exist_ok=True)
        (run_dir / CONFIG_FILE).write_text(dump_config(config), encoding="utf-8")
        run = _Run(config, problem, run_dir, resume, log, callback)
        learner = _start_learner(run, worker)
        if not WORKER_BACKENDS[config.workers.backend].simulated:
            return _train_on_robot(run, learner, progress, start)
        evaluator = Evaluator(problem, config.evaluation, learned_worker=learner.worker)
        nominal_loss = evaluator.mean_loss("nominal")
        _train(run, learner, evaluator, nominal_loss, progress)
        result = _measure(run, learner, evaluator, start)
        _write_figures(run, learner, result, nominal_loss, render)
        return result


@dataclass
class _Run:
    """One training run: what :func:`run_training` was given, once the problem exists."""

    config: ExperimentConfig
    problem: LinearizationProblem
    folder: Path
    resume: bool
    log: Callable[[str], None]
    callback: Callback | None


def _start_learner(run: _Run, worker: RolloutWorker) -> Learner:
    """The run's learner on ``worker``, from its checkpoint when resuming."""
    learner = make_learner(run.config, run.problem, worker)
    checkpoint = run.folder / CHECKPOINT_FILE
    if run.resume and checkpoint.exists():
        learner.load(checkpoint)
        run.log(f"resumed {run.config.learner_name} from {checkpoint} at epoch {learner.epoch}")
    return learner


class _EpochRecorder:
    """The callback of each epoch: adds the job's metrics (the batch loss normalised by
    the nominal's, held-out losses every ``evaluation.every`` epochs), writes the epoch's
    line of ``metrics.jsonl``, keeps the visited (x, v), calls the user's callback and
    moves the progress bar."""

    def __init__(
        self,
        run: _Run,
        evaluator: Evaluator | None,
        nominal_loss: float | None,
        learner: Learner,
        bar: tqdm,
    ):
        self._run, self._evaluator, self._nominal_loss = run, evaluator, nominal_loss
        self._epochs, self._bar = learner.planned_epochs, bar
        self._metrics_path = run.folder / METRICS_FILE
        with self._metrics_path.open("w", encoding="utf-8") as f:  # rewritten from the
            for row in learner.history:  # checkpoint's history
                f.write(dumps_strict(row) + "\n")
        self._visited_path = run.folder / VISITED_FILE
        self._visited = VisitedTransitions()
        if run.resume and self._visited_path.exists():
            self._visited = VisitedTransitions.load(self._visited_path)
            self._visited.truncate(min(learner.epoch, self._visited.num_epochs))
        # On a robot, the visited Gram matrix live (its eigenvalues cost about 0.4 s per
        # epoch for the arm's 1,968 functions; in process `analyse gram RUN` reports it).
        self._coverage = None
        parameterization = run.problem.parameterization
        simulated = WORKER_BACKENDS[run.config.workers.backend].simulated
        if not simulated and isinstance(parameterization, LinearCorrection):
            self._coverage = VisitedCoverage(parameterization, self._visited)
        if isinstance(learner.worker, (RobotRolloutWorker, RobotFleetWorker)):  # live figures
            learner.worker.on_update = self._live

    def __call__(self, learner: Learner, metrics: dict[str, float]) -> bool | None:
        epochs, every = self._epochs, self._run.config.evaluation.every
        metrics.update(learner.worker.statistics())
        metrics["normalised_batch_loss"] = metrics["batch_loss"] / _reference_loss(
            self._nominal_loss, learner
        )
        if self._coverage is not None:
            metrics.update(self._coverage.add(learner.last_batch))
        due = learner.epoch % every == 0 or learner.epoch in (1, epochs) or epochs <= every
        if self._evaluator is not None and due:
            heldout = self._evaluator.mean_loss("learned", learner.theta)
            metrics["heldout_normalised"] = heldout / self._nominal_loss
        with self._metrics_path.open("a", encoding="utf-8") as f:
            f.write(dumps_strict(metrics) + "\n")
        callback = self._run.callback
        stop = callback is not None and callback(learner, metrics) is False
        certified = getattr(learner.worker, "coverage_certified", None)
        if certified:  # the robot's collection stopped on robot.coverage_target
            self._run.log(certified)
            stop = True
        self._visited.add(learner.last_batch)
        if self._run.config.record_transitions:
            self._record(learner)
        if learner.epoch % VISITED_SAVE_EVERY == 0 or learner.epoch == epochs or stop:
            self._visited.save(self._visited_path)  # ~50 ms for 100,000 rows: not every epoch
        self._bar.update(1)
        postfix = {"loss": f"{metrics['normalised_batch_loss']:.3g}"}
        if "visited_rank" in metrics:
            postfix["rank"] = (
                f"{metrics['visited_rank']}/{metrics['visited_rank'] + metrics['visited_rank_deficit']}"
            )
            postfix["lambda_min"] = f"{metrics['visited_lambda_min']:.2g}"
        self._bar.set_postfix(postfix)
        return False if stop else None

    def _live(self, figures: dict[str, float]) -> None:
        """The online fit's newest coverage in the progress bar, as it arrives."""
        size = figures["visited_rank"] + figures["visited_rank_deficit"]
        self._bar.set_postfix(
            {"rank": f"{figures['visited_rank']}/{size}",
             "lambda_min": f"{figures['visited_lambda_min']:.2g}",
             "updates": figures["updates_taken"]}
        )  # fmt: skip

    def _record(self, learner: Learner) -> None:
        """Append the epoch's valid transitions to ``transitions/`` (``record_transitions``)."""
        from fbl_drake.experiments.transition_recording import TRANSITIONS_DIR, record_batch

        config = self._run.config
        meta = {"system": config.system, "dt": config.dt, "source": "simulation"}
        record_batch(
            self._run.folder / TRANSITIONS_DIR, learner.last_batch, learner.behaviour_theta, meta
        )


def _reference_loss(nominal_loss: float | None, learner: Learner) -> float:
    """What batch losses are normalised by: the nominal law's held-out loss, or on a robot
    (no held-out set) the first epoch's batch loss, collected with the initial correction."""
    return nominal_loss if nominal_loss is not None else learner.history[0]["batch_loss"]


def _train_on_robot(run: _Run, learner: Learner, progress: bool, start: float) -> RobotRunResult:
    """Training on a robot: no held-out set or tracking in simulation (``fbl_drake control
    RUN`` tracks on the robot); ``evaluation.json`` gets the robot's figures."""
    _train(run, learner, None, None, progress)
    history = learner.history
    result = RobotRunResult(
        run.folder,
        time.perf_counter() - start,
        transitions=sum(int(h["transitions"]) for h in history),
        first_batch_loss=history[0]["batch_loss"],
        last_batch_loss=history[-1]["batch_loss"],
        robot=learner.worker.statistics(),
    )
    plot_learning_curve(
        history,
        history[0]["batch_loss"],
        run.folder / "figures" / "learning_curve.png",
        title=f"{run.config.system} on the robot, {run.config.learner_name}",
        reference="epoch 1, the initial correction",
    )
    if any("visited_rank" in h for h in history):
        plot_coverage(
            history,
            run.folder / "figures" / "coverage.png",
            title=f"{run.config.system} on the robot: the visited Gram matrix",
        )
    online = run.folder / ONLINE_FILE
    if online.exists():
        rows = [json.loads(line) for line in online.read_text(encoding="utf-8").splitlines()]
        plot_online(
            {"robot": rows},
            run.folder / "figures" / "online.png",
            title=f"{run.config.system} on the robot: learning while the arm moves",
        )
    summary = result.summary()
    (run.folder / EVALUATION_FILE).write_text(dumps_strict(summary, indent=2), encoding="utf-8")
    return result


def _train(
    run: _Run,
    learner: Learner,
    evaluator: Evaluator | None,
    nominal_loss: float | None,
    progress: bool,
) -> None:
    """Train to the learner's planned epochs, recording each (:class:`_EpochRecorder`)."""
    epochs = learner.planned_epochs
    with tqdm(
        total=epochs,
        initial=learner.epoch,
        desc=run.config.learner_name,
        disable=not progress,
        unit="epoch",
        dynamic_ncols=True,
    ) as bar:  # closed however learning ends, before any message about it
        learner.learn(
            epochs,
            callback=_EpochRecorder(run, evaluator, nominal_loss, learner, bar),
            checkpoint_path=run.folder / CHECKPOINT_FILE,
            checkpoint_every=run.config.checkpoint_every,
        )


def _measure(run: _Run, learner: Learner, evaluator: Evaluator, start: float) -> RunResult:
    """The trained correction's held-out losses, tracking runs and (for a linear basis)
    the persistency of excitation of the basis under X x V (one block of P's Hessian);
    ``start``: the run's start (``time.perf_counter()``)."""
    problem, config = run.problem, run.config
    losses = evaluator.evaluate(learner.theta)
    tracking = track_all(problem, learner.theta, config.tracking)
    excitation = None
    if isinstance(problem.parameterization, LinearCorrection):
        excitation = excitation_of_distribution(
            problem.parameterization,
            problem.state_box,
            20 * problem.parameterization.num_design,
            np.random.default_rng(config.evaluation.seed),
            v_radius=problem.virtual_input_radius,
        )
    history = learner.history
    return RunResult(
        run.folder,
        time.perf_counter() - start,
        losses=losses,
        tracking=tracking,
        transitions=sum(int(h["transitions"]) for h in history),
        divergences=sum(int(h["diverged"]) for h in history),
        excitation=excitation,
        tracking_outputs=problem.factory.tracking_outputs,
        effort_limits=problem.factory.effort_limits,
        steps_at_effort_limit=sum(int(h.get("at_effort_limit", 0)) for h in history),
    )


def _write_figures(
    run: _Run, learner: Learner, result: RunResult, nominal_loss: float, render: bool
) -> None:
    """The run folder's figures (learning curve, tracking, diagrams) and evaluation.json."""
    config, figures = run.config, run.folder / "figures"
    plot_learning_curve(
        learner.history,
        nominal_loss,
        figures / "learning_curve.png",
        title=f"{config.system}, {config.learner_name}",
    )
    write_tracking_figures(run.problem, config, result.tracking, figures / "tracking")
    if render:
        render_run_diagrams(run.problem, config, learner.theta, figures)
    summary = result.summary()
    (run.folder / EVALUATION_FILE).write_text(dumps_strict(summary, indent=2), encoding="utf-8")


def write_tracking_figures(
    problem: LinearizationProblem,
    config: ExperimentConfig,
    results: dict[str, TrackingResult],
    stem: Path,
) -> list[Path]:
    """The tracking plot ``<stem>.png`` (one panel per output, and per internal state of an
    underactuated plant), the error over time
    ``<stem>_error.png`` (the paper's Fig. 2b; per period for a square wave) and, for
    plants with a 3-D position (the quadrotor), its path ``<stem>_3d.png`` (Fig. 3a)."""
    factory = problem.factory
    reference = config.tracking.reference
    title = f"{reference.name} tracking, {config.system}"
    period = reference.period if isinstance(reference, SquareWaveConfig) else None
    names = factory.state_names() if factory.internal_states else None
    internal = [(i, names[i] if names else f"x[{i}]") for i in factory.internal_states]
    paths = [
        plot_tracking(
            results,
            stem.with_suffix(".png"),
            title=title,
            output_labels=factory.output_labels,
            internal_states=internal,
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
        span = getattr(factory, "path_min_span", 1.0)  # the figure's smallest box side (m)
        paths.append(plot_tracking_3d(results, path, title, factory.tracking_outputs, span))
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
