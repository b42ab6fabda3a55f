"""The ``analyse`` command: Gram reports, convexity probes and the optimum of P, for a
system's config or a run folder, printed as text and written as strict JSON and figures."""

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fbl_drake import checks
from fbl_drake.experiments.config import ExperimentConfig, load_config
from fbl_drake.experiments.evaluation import heldout_requests
from fbl_drake.experiments.json_files import dumps_strict
from fbl_drake.experiments.train_job import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    VISITED_FILE,
    build_problem,
    format_figures,
    load_run,
)
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plants import PLANT_FACTORIES

ANALYSES = ("gram", "probe", "optimum")
PROBE_LOSSES = ("continuous", "discrete")
PROBE_CENTRES = ("initial", "optimum", "run")


@dataclass
class AnalysisTarget:
    """What an analysis runs on: a system's config, or a run folder and its learned theta."""

    config: ExperimentConfig
    problem: LinearizationProblem
    output: Path
    run_dir: Path | None = None
    learner: str | None = None
    theta: np.ndarray | None = None

    @property
    def state_names(self) -> list[str] | None:
        """The names the reports give the states (None: ``x[i]``)."""
        names = self.problem.factory.state_names()
        return None if names is None else list(names)


def load_target(
    target: str,
    config_file: Path | None = None,
    overrides: tuple[str, ...] = (),
    output: Path | None = None,
) -> AnalysisTarget:
    """A system name (with ``--config`` and overrides) or a run folder written by ``train``.

    Raises:
        ConfigError: if ``target`` is neither, or ``--config`` is given with a run folder.
        FileNotFoundError: if a run folder lacks its config or checkpoint.
    """
    if target in PLANT_FACTORIES:
        config = load_config(config_file, list(overrides) + [f"system={target}"])
        return AnalysisTarget(
            config, build_problem(config), Path(output or f"analysis-{config.system}")
        )
    run_dir = Path(target)
    if not run_dir.is_dir():
        raise checks.ConfigError(
            f"{target!r} is neither a system ({', '.join(sorted(PLANT_FACTORIES))}) nor a "
            "run folder written by train"
        )
    if config_file is not None:
        raise checks.ConfigError(
            "--config is for a system; a run folder brings its own config.yaml"
        )
    for name in (CONFIG_FILE, CHECKPOINT_FILE):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"run folder {run_dir} has no {name}")
    config, problem, learner = load_run(run_dir, overrides)
    return AnalysisTarget(
        config,
        problem,
        Path(output or run_dir / "analysis"),
        run_dir=run_dir,
        learner=config.learner_name,
        theta=learner.theta,
    )


def analyse_gram(
    target: AnalysisTarget,
    num_samples: int | None = None,
    num_bootstrap: int = 20,
    num_blocks: int = 20,
    weighted: bool = False,
    model: str = "ideal",
    seed: int = 0,
    log: Callable[[str], None] = print,
) -> dict:
    """G under X x V (and of the run's visited data), optionally W with a model's A_p.

    Writes ``gram.json`` and ``gram_spectrum.png`` into the target's output folder.
    """
    from fbl_drake.analysis import plot_spectrum

    options = {
        "num_bootstrap": num_bootstrap,
        "num_blocks": num_blocks,
        "state_names": target.state_names,
    }
    start = time.perf_counter()
    reports = _gram_reports(target, num_samples, weighted, model, seed, options)
    wall = time.perf_counter() - start
    figures: dict = {}
    for label, report in reports.items():
        log(f"{label}\n{report.describe()}\n")
        figures |= report.figures(_prefix(label))
    figures["gram_wall_s"] = wall
    log(format_figures(figures))
    target.output.mkdir(parents=True, exist_ok=True)
    picture = plot_spectrum(
        reports,
        target.output / "gram_spectrum.png",
        title=f"Gram spectra, {target.config.system}, {_basis_label(target.config)}",
    )
    document = _document(
        target,
        figures=figures,
        reports={label: report.to_dict() for label, report in reports.items()},
    )
    log(f"wrote: {_write_json(target.output / 'gram.json', document)}\nwrote: {picture}")
    return document


def _gram_reports(
    target: AnalysisTarget,
    num_samples: int | None,
    weighted: bool,
    model: str,
    seed: int,
    options: dict,
) -> dict:
    """Label -> ExcitationReport: G under X x V, of the run's visited (x, v) for a run
    folder, and W with ``model``'s A_p when ``weighted``."""
    from fbl_drake.analysis import (
        excitation_of_distribution,
        excitation_report,
        sample_plant,
        weighted_excitation_report,
    )

    problem = target.problem
    parameterization = _linear(problem, "gram")
    rng = np.random.default_rng(seed)
    reports = {
        "G (x ~ X, v ~ V)": excitation_of_distribution(
            parameterization,
            problem.state_box,
            num_samples or 20 * parameterization.num_design,
            rng,
            v_radius=problem.virtual_input_radius,
            **options,
        )
    }
    if target.run_dir is not None:
        visited = _visited(target.run_dir)
        reports["G (the run's visited x, v)"] = excitation_report(
            parameterization, visited.x, visited.v, rng=rng, **options
        )
    if weighted:
        samples = sample_plant(
            problem, rng, num_samples or 20 * parameterization.num_parameters, model
        )
        reports[f"W ({model} model's A_p)"] = weighted_excitation_report(
            parameterization, samples, rng=rng, **options
        )
    return reports


def _visited(run_dir: Path):
    """The run's logged transitions (VisitedTransitions), at least one."""
    from fbl_drake.analysis import VisitedTransitions

    path = run_dir / VISITED_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"run folder {run_dir} holds no {VISITED_FILE}: no logged (x, v) to "
            "analyse (it was trained before train saved them); train it again"
        )
    visited = VisitedTransitions.load(path)
    if len(visited) == 0:
        raise checks.ConfigError(f"{path} holds no transitions (every rollout diverged?)")
    return visited


def analyse_optimum(
    target: AnalysisTarget,
    num_samples: int | None = None,
    num_heldout: int = 5000,
    seed: int = 0,
    log: Callable[[str], None] = print,
) -> dict:
    """theta* of P (true plant) beside the nominal, ideal and (for a run) learned controller.

    Writes ``optimum.json`` and ``optimum_theta.npy`` into the target's output folder.
    """
    learners = {} if target.theta is None else {target.learner.replace("-", "_"): target.theta}
    comparison = optimum_comparison(
        target.problem, target.config, learners, num_samples, num_heldout, seed
    )
    log(comparison.describe() + "\n")
    document = _document(target, **comparison.to_dict())
    log(format_figures(document["figures"]))
    target.output.mkdir(parents=True, exist_ok=True)
    json_path = _write_json(target.output / "optimum.json", document)
    theta_path = target.output / "optimum_theta.npy"
    np.save(theta_path, comparison.optimum.theta)
    log(f"wrote: {json_path}\nwrote: {theta_path}")
    return document


def optimum_comparison(
    problem: LinearizationProblem,
    config: ExperimentConfig,
    learners: dict[str, np.ndarray] | None = None,
    num_samples: int | None = None,
    num_heldout: int = 5000,
    seed: int = 0,
):
    """theta* of P with the true plant (``num_samples`` fitting samples, default 20 x the
    parameters; ``num_heldout`` held-out ones) and the comparison on P and on the main
    job's held-out l-bar set, with ``learners`` (name -> theta) beside it."""
    from fbl_drake.analysis import compare_with_optimum, problem_optimum, sample_plant

    parameterization = _linear(problem, "optimum")
    rng = np.random.default_rng(seed)
    samples = sample_plant(problem, rng, num_samples or 20 * parameterization.num_parameters)
    heldout = sample_plant(problem, rng, num_heldout)
    optimum = problem_optimum(parameterization, samples, heldout)
    requests = heldout_requests(problem, config.evaluation)
    return compare_with_optimum(problem, optimum, heldout, requests, learners)


def analyse_probe(
    target: AnalysisTarget,
    loss: str = "continuous",
    at: str | None = None,
    num_lines: int = 4,
    num_points: int = 21,
    slice_points: int = 11,
    radius: float = 1.0,
    num_samples: int = 2000,
    num_rollouts: int = 200,
    num_steps: int = 1,
    seed: int = 0,
    log: Callable[[str], None] = print,
) -> dict:
    """The loss along random lines and on a slice through a theta (any parameterization).

    ``loss``: ``continuous`` (P with the true plant's A_p, on ``num_samples`` samples) or
    ``discrete`` (mean l-bar of ``num_rollouts`` rollouts of ``num_steps`` steps through the
    training diagram). ``at``: ``initial`` (the parameterization's initial theta),
    ``optimum`` (theta* of P, linear bases) or ``run`` (a run folder's theta; the default
    for run folders). Writes ``probe_<loss>.json`` and two PNGs.
    """
    from fbl_drake.analysis import probe_convexity, sample_plant

    if loss not in PROBE_LOSSES:
        raise checks.ConfigError(f"unknown probe loss {loss!r}; expected one of {PROBE_LOSSES}")
    at = at or ("run" if target.theta is not None else "initial")
    if at not in PROBE_CENTRES:
        raise checks.ConfigError(f"unknown probe centre {at!r}; expected one of {PROBE_CENTRES}")
    problem, parameterization = target.problem, target.problem.parameterization
    rng = np.random.default_rng(seed)
    samples = sample_plant(problem, rng, num_samples)
    theta = _probe_centre(target, at, samples)
    objective = _probe_objective(problem, loss, samples, rng, num_rollouts, num_steps)
    probe = probe_convexity(
        parameterization,
        objective,
        theta,
        samples.x,
        samples.v,
        rng,
        num_lines=num_lines,
        num_points=num_points,
        slice_points=slice_points,
        radius=radius,
        loss_name=loss,
    )
    log(
        f"probe through theta = {at} ({type(parameterization).__name__}, "
        f"{'linear' if parameterization.is_linear else 'not linear'} in theta)"
    )
    log(probe.describe() + "\n")
    log(format_figures(probe.figures()))
    target.output.mkdir(parents=True, exist_ok=True)
    pictures = _plot_probe(target, probe, at)
    document = _document(target, at=at, **probe.to_dict())
    json_path = _write_json(target.output / f"probe_{loss}.json", document)
    for path in [json_path, *pictures]:
        log(f"wrote: {path}")
    return document


def _probe_centre(target: AnalysisTarget, at: str, samples) -> np.ndarray:
    """The theta a probe goes through: the run's, theta* of P on ``samples``, or the
    parameterization's initial one."""
    from fbl_drake.analysis import problem_optimum

    if at == "run":
        if target.theta is None:
            raise checks.ConfigError("--at run needs a run folder, not a system")
        return target.theta
    if at == "optimum":
        return problem_optimum(_linear(target.problem, "probe --at optimum"), samples).theta
    return target.problem.parameterization.initial_parameters()


def _probe_objective(
    problem: LinearizationProblem,
    loss: str,
    samples,
    rng: np.random.Generator,
    num_rollouts: int,
    num_steps: int,
):
    """theta -> the loss probed: P on ``samples``, or the mean l-bar of rollouts drawn
    from ``rng``."""
    from fbl_drake.analysis import continuous_objective, discrete_objective

    if loss == "continuous":
        return continuous_objective(problem.parameterization, samples)
    if not 1 <= num_steps <= problem.num_steps:
        raise checks.ConfigError(f"num_steps must be in [1, {problem.num_steps}], got {num_steps}")
    requests = RolloutRequests.sample(
        rng,
        problem.state_box,
        num_rollouts,
        num_steps,
        problem.num_inputs,
        v_radius=problem.virtual_input_radius,
        num_outputs=problem.num_outputs,
    )
    return discrete_objective(problem, requests)


def _plot_probe(target: AnalysisTarget, probe, at: str) -> list[Path]:
    """The lines' PNG and, when the probe has a slice, the slice's."""
    from fbl_drake.analysis import plot_lines, plot_slice

    loss = probe.loss_name
    where = f"{target.config.system}, {_basis_label(target.config)}"
    pictures = [
        plot_lines(
            probe,
            target.output / f"probe_{loss}_lines.png",
            title=f"{loss} loss along random lines through theta = {at}\n"
            f"{where} (dashed: quadratic fits)",
        )
    ]
    if probe.slice is not None:
        pictures.append(
            plot_slice(
                probe,
                target.output / f"probe_{loss}_slice.png",
                title=f"{loss} loss on a 2-D slice through theta = {at}\n{where}\n"
                f"dashed: quadratic fit (residual {probe.slice.relative_residual:.2g})",
            )
        )
    return pictures


def _document(target: AnalysisTarget, **content) -> dict:
    """What every analysis file holds: the system and basis, then ``content``."""
    return {"system": target.config.system, "basis": _basis_label(target.config), **content}


def _write_json(path: Path, document: dict) -> Path:
    path.write_text(dumps_strict(document, indent=2), encoding="utf-8")
    return path


def _linear(problem: LinearizationProblem, what: str):
    parameterization = problem.parameterization
    if not parameterization.is_linear:
        raise checks.ConfigError(
            f"analyse {what} needs a basis linear in theta (rbf, polynomial), got "
            f"{type(parameterization).__name__}; analyse probe works for any parameterization"
        )
    return parameterization


def _prefix(label: str) -> str:
    if label.startswith("W"):
        return "weighted_gram"
    return "visited_gram" if "visited" in label else "gram"


def _basis_label(config: ExperimentConfig) -> str:
    b = config.basis
    if b.kind == "rbf":
        return f"{b.num_functions} RBFs, width {b.width_scale:g}"
    if b.kind == "polynomial":
        return f"polynomial degree {b.degree}"
    return b.kind
