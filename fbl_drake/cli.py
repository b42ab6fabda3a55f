"""Command line: ``python -m fbl_drake {train,evaluate,track,render,config,analyse,fit,control,robot}
...``."""

import argparse
import json
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

from fbl_drake import checks
from fbl_drake.experiments.config import (
    ATTITUDES,
    LEARNERS,
    REFERENCES,
    SYSTEMS,
    apply_overrides,
    load_config,
    with_epochs,
)
from fbl_drake.experiments.worker_backends import WORKER_BACKENDS
from fbl_drake.learning.divergence_stop import LearningDiverged
from fbl_drake.robot.robot_config import DEFAULT_LCM_URL
from fbl_drake.robot.robot_link import BusUnavailable, RobotLost
from fbl_drake.robot.safe_commands import RobotSafetyStop

#: The help of ``-o KEY=VALUE`` where it sets any setting of the experiment config.
OVERRIDE_HELP = (
    "override one setting, dotted keys, YAML values; repeatable. A name chooses "
    "a learner, basis or reference with the system's defaults (-o learner=reinforce, "
    "-o basis=rbf, -o tracking.reference=square-wave); a dotted key sets one setting of "
    "the one in use (-o learner.learning_rate=0.01 -o basis.width_scale=0.5)"
)


def add_override_option(parser: argparse.ArgumentParser, help: str = OVERRIDE_HELP) -> None:
    """Add the repeatable ``-o KEY=VALUE`` (``--set``), collected in ``overrides``."""
    parser.add_argument(
        "-o",
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=help,
    )


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--config FILE`` and repeatable ``-o KEY=VALUE`` (used by the CLI and bench)."""
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="YAML file of an ExperimentConfig (unknown keys are errors)",
    )
    add_override_option(parser)


def example_parser(
    doc: str, output: str, quick_help: str = "a small budget (the smoke test's)"
) -> argparse.ArgumentParser:
    """The command line of a script in ``examples/``: the first line of its docstring
    ``doc``, ``--output DIR`` (default ``output``) and ``--quick``, on also with
    ``FBL_EXAMPLES_QUICK=1`` (as the smoke tests run it)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--output", type=Path, default=Path(output))
    parser.add_argument(
        "--quick",
        action="store_true",
        default=os.environ.get("FBL_EXAMPLES_QUICK") == "1",
        help=quick_help,
    )
    return parser


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m fbl_drake",
        description="Learn feedback-linearizing controllers for roughly known plants (Drake).",
    )
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (
        _add_train,
        _add_evaluate,
        _add_track,
        _add_config,
        _add_render,
        _add_analyse,
        _add_fit,
        _add_control,
        _add_robot,
    ):
        add(sub)
    # Also after the command (train ... --debug); `analyze` is `analyse`'s parser.
    for command in {id(c): c for c in sub.choices.values()}.values():
        command.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP
        )
    return parser


DEBUG_HELP = "show the traceback of every error, a config or file error's too"
#: The errors of a user's input: printed on one line, exit code 2.
USER_ERRORS = (
    checks.ConfigError,
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
    BusUnavailable,
)
#: Printed after the traceback of any other error: a bug of the library.
BUG_HINT = (
    "fbl-drake failed with the error above, which is not a config or file error but a "
    "bug: please report it with the command line and this traceback"
)


def _add_train(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="train a correction, evaluate it, write a run folder")
    train.add_argument("system", choices=sorted(SYSTEMS), help="the plant family")
    train.add_argument(
        "--learner",
        choices=tuple(LEARNERS),
        help="least-squares (for linear bases; the default, but on the arm), reinforce (the "
        "paper's), ppo (clipped surrogate, GAE; for any basis, e.g. -o basis=mlp; the arm's "
        "default) or natural-gradient, with the system's settings of it; the same as "
        "-o learner=NAME",
    )
    train.add_argument("--seed", type=int, help="seed of every random draw of training")
    train.add_argument(
        "--attitude",
        choices=ATTITUDES,
        help="the quadrotor's attitude model: paper (default) or rigid-body",
    )
    train.add_argument(
        "--epochs",
        type=int,
        help="the learner's budget: its epochs (reinforce, ppo, natural-gradient) or rounds "
        "(least-squares); default from the config",
    )
    train.add_argument(
        "--output",
        type=Path,
        metavar="DIR",
        help="run folder (default: runs/<system>-<learner>-<time>)",
    )
    train.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted run in --output from its checkpoint",
    )
    train.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="rollout worker processes or actors (workers.num_workers); more than 1 "
        "without --backend means --backend process",
    )
    train.add_argument(
        "--backend",
        choices=tuple(WORKER_BACKENDS),
        help="where rollouts run (workers.backend): serial (default), process (local "
        "processes) or ray (Ray actors; pip install 'fbl-drake[ray]'), the same "
        "batches on each; or robot (the arm over LCM, docs/robot.md)",
    )
    train.add_argument(
        "--lcm",
        metavar="URL",
        action="append",
        help="the robot's LCM bus (robot.lcm_url; with --backend robot), e.g. "
        "udpm://239.255.76.67:7667?ttl=0; repeated, several robots feeding one learner "
        "(robot.lcm_urls), each on its own bus",
    )
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    train.add_argument("--no-render", action="store_true", help="skip rendering the diagrams")
    add_config_options(train)


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    evaluate = sub.add_parser("evaluate", help="held-out losses and tracking RMS of a trained run")
    evaluate.add_argument("run", type=Path, help="a run folder written by train")
    add_config_options(evaluate)


def _add_track(sub: argparse._SubParsersAction) -> None:
    track = sub.add_parser("track", help="track a reference with each controller of a run; plot it")
    track.add_argument("run", type=Path, help="a run folder written by train")
    track.add_argument(
        "--reference",
        choices=REFERENCES,
        help="the reference to track (-o tracking.reference=NAME): the run's, with its "
        "settings, if it is that one, else the system's defaults of it",
    )
    track.add_argument("--duration", type=float, help="override tracking.duration (s)")
    track.add_argument(
        "--meshcat-html",
        type=Path,
        metavar="FILE",
        help="also write the learned controller's run as a self-contained Meshcat "
        "animation (HTML), the plant beside its desired trajectory",
    )
    add_config_options(track)


def _add_config(sub: argparse._SubParsersAction) -> None:
    config = sub.add_parser(
        "config",
        help="print the resolved config as YAML (a starting point for --config)",
        description="Print the resolved config as YAML: the system's defaults (-o system=arm), "
        "the --config file and the overrides; only the settings that apply, each tagged "
        "setting (learner, basis, tracking.reference) with its tag.",
    )
    add_config_options(config)


def _add_render(sub: argparse._SubParsersAction) -> None:
    render = sub.add_parser("render", help="render the training and tracking diagrams")
    render.add_argument("system", choices=sorted(SYSTEMS), help="the plant family")
    render.add_argument(
        "--output", type=Path, default=Path("."), metavar="DIR", help="folder to write to"
    )
    render.add_argument("--format", choices=("svg", "png", "dot"), default="svg")
    add_config_options(render)


def _add_analyse(sub: argparse._SubParsersAction) -> None:
    analyse = sub.add_parser(
        "analyse",
        aliases=["analyze"],
        help="Gram report, convexity probe or optimum of P for a system or a run folder",
        description="gram: rank, conditioning, named dependencies and bootstrap error of the "
        "design's Gram matrix (and of W with --weighted); probe: the loss along random lines "
        "and on a 2-D slice; optimum: theta* of the continuous problem P beside the "
        "controllers. Prints a report, writes JSON and figures to --output (default: "
        "RUN_DIR/analysis or ./analysis-SYSTEM).",
    )
    analyse.add_argument("analysis", choices=("gram", "probe", "optimum"))
    analyse.add_argument("target", help="a system (e.g. double-pendulum) or a run folder")
    analyse.add_argument("--output", type=Path, metavar="DIR", help="folder to write to")
    analyse.add_argument("--seed", type=int, default=0, help="seed of the analysis's samples")
    analyse.add_argument(
        "--samples", type=int, help="samples of X x V (default: 20 x the matrix's dimension)"
    )
    analyse.add_argument("--bootstrap", type=int, default=20, help="gram: bootstrap resamples")
    analyse.add_argument(
        "--weighted",
        action="store_true",
        help="gram: also W = E[Psi^T A_p^T A_p Psi] with --model's A_p",
    )
    analyse.add_argument("--model", choices=("ideal", "nominal"), default="ideal")
    analyse.add_argument(
        "--loss", choices=("continuous", "discrete"), default="continuous", help="probe: which"
    )
    analyse.add_argument(
        "--at", choices=("initial", "optimum", "run"), help="probe: the theta probed through"
    )
    analyse.add_argument("--lines", type=int, default=4, help="probe: random lines")
    analyse.add_argument("--points", type=int, default=21, help="probe: points per line")
    analyse.add_argument("--slice-points", type=int, default=11, help="probe: grid per side")
    analyse.add_argument(
        "--radius", type=float, default=1.0, help="probe: RMS move of the correction at the ends"
    )
    analyse.add_argument("--rollouts", type=int, default=200, help="probe --loss discrete")
    add_config_options(analyse)


def _add_fit(sub: argparse._SubParsersAction) -> None:
    fit = sub.add_parser(
        "fit",
        help="fit least squares offline to logged transitions; write a run folder",
        description="Least squares fitted to logged one-step transitions (transition folders, "
        "or run folders holding transitions/: a robot run's, or an in-process run's with "
        "-o record_transitions=true), with the learner's own relabelling and ridge choice. "
        "The settings are the first LOG's run folder's config.yaml unless --config is "
        "given; -o basis=KIND refits the same data with another basis. Writes a run folder "
        "that evaluate, track, control and LoadLearnedLaw read.",
    )
    fit.add_argument(
        "logs", nargs="+", type=Path, metavar="LOG", help="a transitions or run folder"
    )
    fit.add_argument(
        "--output", type=Path, metavar="DIR", help="run folder (default: runs/<system>-fit-<time>)"
    )
    add_config_options(fit)


def _fit(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.fit_job import fit_config, fit_transitions, read_logs
    from fbl_drake.experiments.train_job import format_figures

    config = fit_config(args.logs, args.config, tuple(args.overrides))
    data = read_logs(args.logs)
    output = args.output or Path("runs") / f"{config.system}-fit-{time.strftime('%Y%m%d-%H%M%S')}"
    result = fit_transitions(config, data, output)
    print(f"run folder: {result.run_dir}")
    print(format_figures(result.figures()))
    return 0


def _add_control(sub: argparse._SubParsersAction) -> None:
    control = sub.add_parser(
        "control",
        help="run a run's linearizing law with LQR tracking against a robot over LCM",
        description="Drive a robot on Drake's iiwa LCM protocol (torque-only) with a run's "
        "law and the LQR tracking law of its tracking settings, one command per dt: first "
        "a settling phase to the in-process tracking run's start state, then the reference "
        "from its t = 0. Every command passes the safety layer that guards training: the "
        "correction bounded (robot.max_correction), the safety filter (robot.safety_margin) "
        "and the effort limits. Writes the samples (npz), the tracking figures as "
        "in-process tracking computes them, the link's and the filter's counts (JSON), the "
        "tracking figure, a figure of the filter's interventions if any, and lcm.log, to "
        "RUN/robot/ (or --output). Exit code 4, with nothing scored, when no robot "
        "answers, the filter finds no safe command (a safety stop), or settling ends "
        "further than robot.settle_tolerance from the start state.",
    )
    control.add_argument("run", type=Path, help="a run folder written by train or fit")
    control.add_argument(
        "--reference", choices=REFERENCES, help="the reference (-o tracking.reference=NAME)"
    )
    control.add_argument("--lcm", metavar="URL", help="the LCM bus (robot.lcm_url)")
    control.add_argument("--controller", choices=("learned", "nominal", "ideal"), default="learned")
    control.add_argument(
        "--duration", type=float, help="scored tracking time (s; default tracking.duration)"
    )
    control.add_argument(
        "--settle", type=float, default=3.0, help="settling time before it (s, not scored)"
    )
    control.add_argument("--output", type=Path, metavar="DIR", help="default: RUN/robot")
    add_config_options(control)


def _control_trust(run: Path, config, problem, law, learner):
    """The trust in the law's correction from the run's visited (x, v) (robot.trust_coverage)
    at the ridge ``learner`` fitted it with (least squares' chosen weight; none: the most
    cautious), or None."""
    from fbl_drake.experiments.control_job import run_trust

    if not (config.robot.trust_coverage and law.correction is not None):
        return None
    correction = law.correction
    theta = correction.GetTheta(correction.CreateDefaultContext())
    ridge = float(getattr(learner, "ridge", float("nan")))
    trust = run_trust(run, problem, theta, config.robot.authority_floor, ridge)
    if trust is None:
        print("note: no visited.npz in the run folder, or a correction not linear in theta: "
              "the correction is used untrusted (robot.trust_coverage)", file=sys.stderr)  # fmt: skip
    return trust


def _control(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.control_job import (
        CONTROL_DIR,
        ControlStopped,
        run_control,
        write_control,
        write_stopped,
    )
    from fbl_drake.experiments.load_learned_law import load_deployment
    from fbl_drake.experiments.train_job import format_figures
    from fbl_drake.robot.iiwa_adapter import IiwaTorqueAdapter
    from fbl_drake.robot.robot_link import RobotLink, RobotLost, next_log_path
    from fbl_drake.robot.status_guard import RobotLimits

    overrides = list(args.overrides)
    if args.reference:
        overrides.append(f"tracking.reference={args.reference}")
    if args.lcm:
        overrides.append(f"robot.lcm_url={args.lcm}")
    config, problem, law, learner = load_deployment(args.run, args.controller, tuple(overrides))
    duration = checks.positive(
        "--duration", config.tracking.duration if args.duration is None else args.duration
    )
    settle = checks.non_negative("--settle", args.settle, "s")
    factory = problem.factory
    if factory.num_states != 2 * factory.num_inputs:
        raise checks.ConfigError(
            f"control speaks Drake's iiwa protocol, for joint-space systems (x = (q, q')); "
            f"{config.system} has {factory.num_states} states and {factory.num_inputs} inputs"
        )
    folder = args.output or args.run / CONTROL_DIR
    folder.mkdir(parents=True, exist_ok=True)
    lcm_log = next_log_path(folder) if config.robot.log_lcm else None
    limits = RobotLimits.of(factory)
    link = RobotLink(IiwaTorqueAdapter(factory.num_inputs), config.robot, lcm_log, limits=limits)
    settings = {"run": str(args.run), "controller": args.controller, "duration": duration,
                "settle": settle, "lcm_url": config.robot.lcm_url}  # fmt: skip
    trust = _control_trust(args.run, config, problem, law, learner)
    try:
        record = run_control(
            config, problem, law, link, args.controller, duration, settle, trust=trust
        )
    except RobotLost as error:
        print(f"robot: {error}; nothing was scored", file=sys.stderr)
        return 4
    except ControlStopped as stopped:
        write_stopped(config, problem, stopped, folder, settings)
        stats = stopped.statistics
        counts = ", ".join(f"{name} {stats[name]:g}" for name in ("commands", "filtered_commands",
                           "refused_messages", "robot_limit_stops") if name in stats)  # fmt: skip
        print(f"robot: {stopped}; nothing was scored ({counts}); what was sent is in "
              f"{folder}", file=sys.stderr)  # fmt: skip
        return 4
    finally:
        link.close()
    figures = write_control(config, problem, record, folder, settings)
    print(f"output: {folder}")
    print(format_figures(figures))
    return 0


def _add_robot(sub: argparse._SubParsersAction) -> None:
    robot = sub.add_parser(
        "robot",
        help="run a stand-in robot: the simulated arm behind Drake's iiwa LCM driver protocol",
        description="Run the true simulated arm (every unmodelled effect, and the timing "
        "effect: command latency and jitter) as a robot driver speaking Drake's iiwa "
        "protocol in torque-only mode: lcmt_iiwa_status every 5 ms of robot time, "
        "lcmt_iiwa_command torques applied (checked, counted), a watchdog hold, joint-limit "
        "stops, the driver's own state as lcmt_drake_signal. Runs until Ctrl-C or SIGTERM "
        "(or --duration), then prints a summary (docs/robot.md).",
    )
    robot.add_argument("robot", choices=("arm",), help="the robot: Baxter's right arm")
    robot.add_argument(
        "--lcm",
        metavar="URL",
        help=f"the LCM bus (robot.lcm_url; default {DEFAULT_LCM_URL})",
    )
    robot.add_argument(
        "--realtime-rate",
        type=float,
        default=1.0,
        metavar="R",
        help="robot seconds per wall second (default 1; 0: as fast as the simulation goes); "
        "it says so on stderr when it cannot keep up",
    )
    robot.add_argument(
        "--watchdog",
        type=float,
        default=0.1,
        metavar="S",
        help="robot seconds without an accepted command before the damped hold (default 0.1)",
    )
    robot.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds of robot time"
    )
    add_override_option(
        robot,
        help="override one setting of the arm (arm.*: -o arm.effects=[actuator_lag,timing] "
        "-o arm.command_latency=0.005 -o arm.seed=2) or of the bus (robot.status_channel, "
        "robot.command_channel, robot.driver_channel); repeatable",
    )


def _train(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.train_job import (
        CONFIG_FILE,
        RunResult,
        format_figures,
        run_training,
    )

    overrides = list(args.overrides)
    for key in ("learner", "seed", "attitude"):
        if getattr(args, key) is not None:
            overrides.append(f"{key}={getattr(args, key)}")
    config_file = args.config
    if args.resume:
        if args.output is None:
            raise checks.ConfigError(
                "--resume needs --output DIR, the folder of the run to continue"
            )
        config_file = config_file or args.output / CONFIG_FILE
    if args.workers is not None and args.workers < 1:
        raise checks.ConfigError(f"--workers must be >= 1, got {args.workers}")
    backend = _backend_overrides(args)
    if args.lcm and len(args.lcm) == 1:
        backend.append(f"robot.lcm_url={args.lcm[0]}")
    elif args.lcm:
        backend.append(f"robot.lcm_urls={json.dumps(args.lcm)}")
    config = load_config(config_file, overrides + backend + [f"system={args.system}"])
    config = apply_overrides(config, _workers_overrides(args, config.workers.backend))
    if args.epochs is not None:
        config = with_epochs(config, checks.integer("--epochs", args.epochs))
    output = args.output or Path("runs") / (
        f"{config.system}-{config.learner_name}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    result = run_training(
        config, output, resume=args.resume, progress=not args.no_progress, render=not args.no_render
    )
    print(f"run folder: {result.run_dir}")
    print(format_figures(result.summary()))
    if isinstance(result, RunResult):  # a robot's run tracks on the robot, not here
        from fbl_drake.experiments.evaluation import tracking_stops

        for line in tracking_stops(result.tracking):
            print(line)
    return 0


def _backend_overrides(args: argparse.Namespace) -> list[str]:
    """``workers.*`` overrides of ``--backend``, applied with the config's own overrides (so
    that what the backend allows, ``workers.ray_address``, validates): ``--backend serial``
    alone also sets one worker (to resume a parallel run serially)."""
    if args.backend is None:
        return []
    items = [f"workers.backend={args.backend}"]
    if args.backend == "serial" and args.workers is None:
        items.append("workers.num_workers=1")
    return items


def _workers_overrides(args: argparse.Namespace, backend: str) -> list[str]:
    """``workers.*`` overrides of ``--workers`` on a config whose backend is ``backend``:
    ``--workers N`` (N > 1) alone selects the process backend unless the config already
    names process or ray."""
    if args.workers is None:
        return []
    items = [f"workers.num_workers={args.workers}"]
    if args.backend is None and args.workers > 1 and backend == "serial":
        items.append("workers.backend=process")
    return items


def _evaluate(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.evaluation import (
        Evaluator,
        track_all,
        tracking_figures,
        tracking_stops,
    )
    from fbl_drake.experiments.train_job import format_figures, load_run

    config, problem, learner = load_run(args.run, tuple(args.overrides))
    losses = Evaluator(problem, config.evaluation, learned_worker=learner.worker).evaluate(
        learner.theta
    )
    results = track_all(problem, learner.theta, config.tracking)
    factory = problem.factory
    figures = losses.figures()
    figures.update(tracking_figures(results, factory.tracking_outputs, factory.effort_limits))
    print(format_figures(figures))
    for line in tracking_stops(results):
        print(line)
    return 0


def _track(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.evaluation import track_all, tracking_figures, tracking_stops
    from fbl_drake.experiments.train_job import format_figures, load_run, write_tracking_figures

    overrides = list(args.overrides)
    if args.reference:
        overrides.append(f"tracking.reference={args.reference}")
    if args.duration is not None:
        overrides.append(f"tracking.duration={args.duration}")
    config, problem, learner = load_run(args.run, tuple(overrides))
    results = track_all(problem, learner.theta, config.tracking)
    stem = args.run / "figures" / f"tracking_{config.tracking.reference.name}"
    stem.parent.mkdir(exist_ok=True)  # a folder of `fit` has no figures yet
    for path in write_tracking_figures(problem, config, results, stem):
        print(f"figure: {path}")
    if args.meshcat_html is not None:
        from fbl_drake.experiments.animation import write_tracking_animation

        path = write_tracking_animation(problem.factory, results["learned"], args.meshcat_html)
        print(f"animation: {path}")
    factory = problem.factory
    print(
        format_figures(tracking_figures(results, factory.tracking_outputs, factory.effort_limits))
    )
    for line in tracking_stops(results):  # an internal state left its bound
        print(line)
    return 0


def _render(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.train_job import build_problem, render_run_diagrams

    config = load_config(args.config, list(args.overrides) + [f"system={args.system}"])
    for path in render_run_diagrams(build_problem(config), config, None, args.output, args.format):
        print(path)
    return 0


def _config(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.config import dump_config

    print(dump_config(load_config(args.config, list(args.overrides))), end="")
    return 0


def _analyse(args: argparse.Namespace) -> int:
    from fbl_drake.experiments import analysis_job

    _check_analysis_options(args)
    target = analysis_job.load_target(args.target, args.config, tuple(args.overrides), args.output)
    if args.analysis == "gram":
        analysis_job.analyse_gram(
            target,
            args.samples,
            args.bootstrap,
            weighted=args.weighted,
            model=args.model,
            seed=args.seed,
        )
    elif args.analysis == "optimum":
        analysis_job.analyse_optimum(target, args.samples, seed=args.seed)
    else:
        analysis_job.analyse_probe(
            target,
            args.loss,
            args.at,
            args.lines,
            args.points,
            args.slice_points,
            args.radius,
            args.samples or 2000,
            args.rollouts,
            seed=args.seed,
        )
    return 0


def _check_analysis_options(args: argparse.Namespace) -> None:
    """Raise ConfigError naming the first bad option of ``analyse``."""
    if args.samples is not None:
        checks.integer("--samples", args.samples)
    checks.integer("--bootstrap", args.bootstrap, minimum=0)
    checks.integer("--lines", args.lines)
    checks.integer("--points", args.points, minimum=5)
    if args.slice_points != 0:
        checks.integer("--slice-points (0: no slice)", args.slice_points, minimum=3)
    checks.positive("--radius", args.radius)
    checks.integer("--rollouts", args.rollouts)


def _robot(args: argparse.Namespace) -> int:
    from fbl_drake.experiments.config import apply_section_overrides
    from fbl_drake.robot.robot_config import RobotConfig
    from fbl_drake.robot.stand_in_robot import StandInRobot, stand_in_effects

    sections = {"arm": stand_in_effects(), "robot": RobotConfig()}
    if args.lcm is not None:
        args.overrides.insert(0, f"robot.lcm_url={args.lcm}")
    sections = apply_section_overrides(sections, args.overrides)
    robot = StandInRobot(
        sections["arm"], sections["robot"], realtime_rate=args.realtime_rate, watchdog=args.watchdog
    )
    handlers = {
        signum: signal.signal(signum, lambda *_: robot.request_stop())
        for signum in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        print(robot.run(args.duration), file=sys.stderr, flush=True)
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    return 0


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill PID``) received while a command runs: it stops the command the way
    Ctrl-C does (the last checkpoint kept, worker processes stopped)."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated(f"received {signal.Signals(signum).name}")


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command of ``python -m fbl_drake`` with ``argv`` (default: ``sys.argv[1:]``).

    While the command runs (in the main thread), SIGTERM is handled like Ctrl-C: a
    training run keeps its last checkpoint and stops its worker processes before exiting.

    Returns:
        The exit code: 0 on success; 1 for an error that is not the user's, a bug of the
        library (its traceback printed, with a request to report it); 2 for a usage,
        config or file error (printed to stderr on one line; ``--debug``: raised, with its
        traceback); 3 when a training run was stopped as diverging (the message says why
        and what to change; the checkpoint is kept); 4 when a robot stopped answering (no
        status for ``robot.status_timeout_s``) or a safety stop halted it (what training
        collected is kept; ``control`` writes nothing); 130 when interrupted by Ctrl-C, 143 when
        stopped by SIGTERM.
    """
    args = _parser().parse_args(argv)
    if threading.current_thread() is not threading.main_thread():
        return _run(args)
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return _run(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(args: argparse.Namespace) -> int:
    commands = {
        "train": _train,
        "evaluate": _evaluate,
        "track": _track,
        "render": _render,
        "config": _config,
        "analyse": _analyse,
        "analyze": _analyse,
        "fit": _fit,
        "control": _control,
        "robot": _robot,
    }
    try:
        return commands[args.command](args)
    except USER_ERRORS as error:
        if args.debug:
            raise
        print(f"error: {' '.join(str(error).splitlines())}", file=sys.stderr)
        return 2
    except LearningDiverged as error:
        print(f"diverged: {error}", file=sys.stderr)
        return 3
    except (RobotLost, RobotSafetyStop) as error:
        print(
            f"robot: {error}; the transitions collected are kept in the run folder, and "
            "`train ... --resume --output DIR` continues",
            file=sys.stderr,
        )
        return 4
    except KeyboardInterrupt as interrupt:
        terminated = isinstance(interrupt, Terminated)
        print(
            f"{'terminated' if terminated else 'interrupted'}: the last checkpoint is kept; "
            "continue with `train SYSTEM --resume --output DIR`",
            file=sys.stderr,
        )
        return 143 if terminated else 130
    except Exception:
        if args.debug:
            raise
        traceback.print_exc()
        print(BUG_HINT, file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
