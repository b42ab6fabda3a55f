"""``fbl_drake fit``: least squares fitted offline to logged transitions, written as a run."""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fbl_drake import checks
from fbl_drake.analysis.visited_transitions import VisitedTransitions
from fbl_drake.experiments.config import ExperimentConfig, dump_config, load_config
from fbl_drake.experiments.evaluation import Evaluator, LossEvaluation
from fbl_drake.experiments.json_files import dumps_strict
from fbl_drake.experiments.train_job import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    VISITED_FILE,
    build_problem,
    make_learner,
)
from fbl_drake.experiments.transition_recording import TRANSITIONS_DIR
from fbl_drake.learning.checkpoint import load_checkpoint
from fbl_drake.learning.least_squares import LeastSquares
from fbl_drake.robot.transition_log import LAYOUT_FILE, read_transitions

#: The fields a fit reads from each valid record.
FIT_FIELDS = ("x", "v", "x_next", "u", "loss")


@dataclass
class LoggedTransitions:
    """The valid transitions of one or more logs, in order, and where they came from.

    Attributes:
        folders: the transition folders read.
        x, x_next, u: (T, n), (T, n), (T, m) the transitions.
        v: (T, q) the virtual inputs they were collected with (what the run's law was
            asked for: its visited (x, v), whose Gram matrix ``control`` trusts by).
        loss: (T,) their logged one-step losses (under the law that collected them).
        skipped: records left out as not valid (a step cut short, non-finite data).
        meta: each folder's layout (system, dt, source, as its writer recorded them).
    """

    folders: list[Path]
    x: np.ndarray
    v: np.ndarray
    x_next: np.ndarray
    u: np.ndarray
    loss: np.ndarray
    skipped: int
    meta: list[dict]

    def __len__(self) -> int:
        return len(self.x)


def transitions_folder(path: str | Path) -> Path:
    """``path`` if it holds a transition log, else its ``transitions/`` (a run folder's).

    Raises:
        FileNotFoundError: if neither holds one.
    """
    path = Path(path)
    for folder in (path, path / TRANSITIONS_DIR):
        if (folder / LAYOUT_FILE).is_file():
            return folder
    raise FileNotFoundError(
        f"{path} holds no transition log: neither it nor {path / TRANSITIONS_DIR} has "
        f"{LAYOUT_FILE} (a robot run writes one; an in-process run with "
        "-o record_transitions=true)"
    )


def read_logs(paths: list[str | Path]) -> LoggedTransitions:
    """The valid records of the logs at ``paths`` (transition folders or run folders),
    concatenated in the order given.

    Raises:
        FileNotFoundError: for a path without a transition log.
        ConfigError: if the logs disagree on n and q.
    """
    folders = [transitions_folder(path) for path in paths]
    parts, metas, skipped = [], [], 0
    for folder in folders:
        records = read_transitions(folder)
        valid = records["valid"]
        skipped += int(np.sum(~valid))
        parts.append({name: records[name][valid] for name in FIT_FIELDS})
        metas.append(json.loads((folder / LAYOUT_FILE).read_text(encoding="utf-8")))
    sizes = {
        (m["num_states"], m["num_inputs"], m.get("num_outputs", m["num_inputs"])) for m in metas
    }
    if len(sizes) > 1:
        raise checks.ConfigError(
            f"the logs hold transitions of different (n, m, q): {sorted(sizes)}"
        )
    joined = {name: np.concatenate([p[name] for p in parts]) for name in FIT_FIELDS}
    return LoggedTransitions(folders, skipped=skipped, meta=metas, **joined)


def fit_config(
    logs: list[str | Path], config_file: str | Path | None, overrides: tuple[str, ...] = ()
) -> ExperimentConfig:
    """The fit's config: ``config_file``, else the ``config.yaml`` of the first log's run
    folder, with the least-squares learner (the system's settings of it unless the file's
    learner is least squares) and ``overrides`` (``basis=rbf`` refits with another basis).

    Raises:
        FileNotFoundError: if there is no config file to read.
    """
    if config_file is None:
        first = transitions_folder(logs[0])
        candidates = [first.parent / CONFIG_FILE, first / CONFIG_FILE]
        config_file = next((c for c in candidates if c.is_file()), None)
        if config_file is None:
            raise FileNotFoundError(
                f"no {CONFIG_FILE} beside the log {first}: pass --config FILE (the settings "
                "of the system the transitions came from)"
            )
    return load_config(config_file, ("learner=least-squares", *overrides))


def _check_logs(config: ExperimentConfig, data: LoggedTransitions) -> None:
    for folder, meta in zip(data.folders, data.meta, strict=True):
        for key, value in (("system", config.system), ("dt", config.dt)):
            if key in meta and meta[key] != value:
                raise checks.ConfigError(
                    f"{folder} holds transitions of {key} {meta[key]!r}, the config has "
                    f"{value!r}: the relabelling needs the system and dt they were collected at"
                )
    if len(data) < 2:
        raise checks.ConfigError(
            f"{len(data)} valid transitions in {data.folders}: a fit needs 2 or more"
        )


def run_split_state(data: LoggedTransitions) -> dict | None:
    """The generator state of the held-out split of the least-squares run that logged
    ``data`` and fitted exactly these transitions (its checkpoint's), else None."""
    checkpoint = data.folders[0].parent / CHECKPOINT_FILE
    if len(data.folders) != 1 or not checkpoint.is_file():
        return None
    try:
        state = load_checkpoint(checkpoint)
    except ValueError:
        return None
    extra = state.get("extra", {})
    if state.get("learner") != LeastSquares.name or not extra.get("split_rng"):
        return None
    same = all(
        name in extra and np.array_equal(extra[name].numpy(), getattr(data, name))
        for name in ("x", "x_next", "u")
    )
    return extra["split_rng"] if same else None


#: The fit's figures, beside its checkpoint.
FIT_FILE = "fit.json"


@dataclass
class FitResult:
    """What an offline fit measured.

    Attributes:
        run_dir: the run folder written.
        transitions: valid transitions fitted; ``skipped``: records left out as not valid.
        ridge: the ridge weight chosen on the held-out transitions.
        holdout_rms: RMS residual of the relabelled fit on the held-out transitions (input
            units), fitted on the rest.
        split: ``run`` (the held-out split of the least-squares run that logged these
            transitions, so its theta is reproduced) or ``seed`` (drawn from the seed).
        training_loss: the mean logged one-step loss of the fitted transitions, under the
            law that collected them.
        losses: held-out one-step losses of the nominal, ideal and fitted laws on the
            config's plant and held-out set (``evaluation.*``).
    """

    run_dir: Path
    transitions: int
    skipped: int
    ridge: float
    holdout_rms: float
    split: str
    training_loss: float
    losses: LossEvaluation

    def figures(self) -> dict[str, float | str]:
        figures = {
            "transitions": self.transitions,
            "skipped_records": self.skipped,
            "ridge": self.ridge,
            "heldout_split": self.split,
            "holdout_rms": self.holdout_rms,
            "training_loss": self.training_loss,
        }
        figures.update(self.losses.figures())
        return figures


def fit_transitions(
    config: ExperimentConfig, data: LoggedTransitions, output: str | Path
) -> FitResult:
    """Fit least squares to ``data`` with :class:`LeastSquares`' own relabelling and ridge
    choice (:meth:`LeastSquares.refit`), and write the run folder ``output``:
    ``config.yaml``, ``checkpoint.pt`` (read by ``evaluate``, ``track``, ``control`` and
    :func:`LoadLearnedLaw`), ``fit.json`` and ``visited.npz`` (the fitted (x, v), which
    ``control`` trusts the correction by).

    The held-out split is the one of the least-squares run that logged exactly these
    transitions when ``data`` is that run's own log (so its theta is reproduced), else one
    drawn from the config's seed.

    Raises:
        FileExistsError: if ``output`` already holds a run.
        ConfigError: if the logs disagree with the config (system, dt, n, q), hold fewer
            than 2 valid transitions, or the basis is not linear in theta.
    """
    output = Path(output)
    if (output / CHECKPOINT_FILE).exists():
        raise FileExistsError(f"{output} already holds a run; choose another --output")
    _check_logs(config, data)
    problem = build_problem(config)
    n, m = problem.factory.num_states, problem.num_inputs
    if data.x.shape[1:] != (n,) or data.u.shape[1:] != (m,):
        raise checks.ConfigError(
            f"the logs hold transitions of (n, m) = ({data.x.shape[1]}, {data.u.shape[1]}) "
            f"(states, inputs u), system {config.system} has ({n}, {m})"
        )
    learner = make_learner(config, problem)
    split = run_split_state(data)
    if split is not None:
        learner.rng.bit_generator.state = split
    learner.add_transitions(data.x, data.x_next, data.u)
    metrics = learner.refit()
    learner.epoch = 1
    learner.history = [{"epoch": 1, "transitions": len(data), "diverged": 0, **metrics}]
    losses = Evaluator(problem, config.evaluation, learned_worker=learner.worker).evaluate(
        learner.theta
    )
    result = FitResult(
        output,
        len(data),
        data.skipped,
        learner.ridge,
        float(metrics["holdout_rms"]),
        "run" if split is not None else "seed",
        float(np.mean(data.loss)),
        losses,
    )
    output.mkdir(parents=True, exist_ok=True)  # written once the fit has succeeded
    (output / CONFIG_FILE).write_text(dump_config(config), encoding="utf-8")
    learner.save(output / CHECKPOINT_FILE)
    (output / FIT_FILE).write_text(dumps_strict(result.figures(), indent=2), encoding="utf-8")
    visited = VisitedTransitions()
    visited.add_rows(data.x, data.v)
    visited.save(output / VISITED_FILE)  # control trusts the correction by its coverage
    return result
