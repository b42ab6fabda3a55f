"""Drake's own plants as plant families (docs/drake_plants.md): tracking RMS of the ideal,
nominal and learned controllers on Drake's ``PendulumPlant`` (examples/drake_pendulum.py
itself, run in this process, and the number of its lines of user code) and on Drake's
``AcrobotPlant`` with y = theta2 (``train acrobot``'s defaults: least squares, the
sinusoid on the elbow), with the largest |theta1| of the learned tracking run (the
shoulder, the zero dynamics). Seeded: the same figures every run. Prints one
``name: value`` per line:

    python bench/plants_drake.py [--quick] [--figures DIR]

``--quick``: one round of least squares and short tracking runs (under 40 s);
``--figures DIR`` also writes ``drake_pendulum_tracking.png`` and ``acrobot_tracking.png``
(the elbow and the shoulder of each controller's run) there. ``measure(quick)`` returns
the figures as a dict (bench/plants.py calls it).
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread on a shared machine

import argparse
import contextlib
import importlib.util
import io
import math
import shutil
import tempfile
import tokenize
from pathlib import Path

import numpy as np

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import track_all
from fbl_drake.experiments.train_job import build_problem, make_learner

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "drake_pendulum.py"


def user_lines(path: Path) -> int:
    """Lines of code in ``path``: not blank, not a comment, not part of a docstring (of
    the module, a class or a function)."""
    import ast

    text = path.read_text(encoding="utf-8")
    docstrings = set()
    for node in ast.walk(ast.parse(text)):
        kinds = (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
        if isinstance(node, kinds) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                if isinstance(first.value.value, str):
                    docstrings.update(range(first.lineno, first.end_lineno + 1))
    skipped = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT}
    skipped |= {tokenize.DEDENT, tokenize.ENDMARKER}
    code = set()
    for token in tokenize.generate_tokens(io.StringIO(text).readline):
        if token.type not in skipped:
            code.update(range(token.start[0], token.end[0] + 1))
    return len(code - docstrings)


def pendulum(quick: bool, figures: Path | None) -> dict[str, float]:
    """examples/drake_pendulum.py run here (its own budget and seeds); its printed RMS."""
    spec = importlib.util.spec_from_file_location("drake_pendulum", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    with tempfile.TemporaryDirectory() as folder:
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            example.main(["--output", folder] + (["--quick"] if quick else []))
        lines = dict(row.split(": ", 1) for row in printed.getvalue().splitlines())
        if figures is not None:
            shutil.copy(lines["figure"], figures / "drake_pendulum_tracking.png")
    figures_out = {
        f"pendulum_rms_{name}": float(lines[f"tracking_rms_{name}"])
        for name in ("ideal", "nominal", "learned")
    }
    figures_out["pendulum_user_lines"] = float(user_lines(EXAMPLE))
    return figures_out


def acrobot(quick: bool, figures: Path | None) -> dict[str, float]:
    """``train acrobot``'s defaults (seed 0), trained and tracked in this process."""
    overrides = ["system=acrobot"]
    if quick:
        overrides += ["learner.rounds=1", "tracking.duration=5.0"]
    config = load_config(overrides=overrides)
    problem = build_problem(config)
    learner = make_learner(config, problem)
    learner.learn()
    results = track_all(problem, learner.theta, config.tracking)
    out = {f"acrobot_rms_{n}": results[n].rms_error for n in ("ideal", "nominal", "learned")}
    out["acrobot_rms_linear"] = results["linear"].rms_error
    learned = results["learned"].x
    out["acrobot_internal_range"] = float(np.max(np.abs(learned[:, 0])))
    out["acrobot_internal_rate_range"] = float(np.max(np.abs(learned[:, 2])))
    out["acrobot_nominal_internal_range"] = float(np.max(np.abs(results["nominal"].x[:, 0])))
    if figures is not None:
        plot_acrobot(results, problem.factory, figures / "acrobot_tracking.png")
    return out


def plot_acrobot(results, factory, path: Path) -> None:
    """The elbow (theta2, the output) against its reference and the shoulder (theta1, the
    zero dynamics) within its bound, for each controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (elbow, shoulder) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    first = results["ideal"]
    elbow.plot(first.times, first.y_desired[:, 0], "k--", lw=1.5, label="desired")
    for name in ("ideal", "nominal", "learned"):
        run = results[name]
        label = f"{name} (RMS {run.rms_error:.3g})"
        elbow.plot(run.times, run.x[:, 1], label=label)
        shoulder.plot(run.times, run.x[:, 0], label=name)
    low, high = factory.internal_bounds[0]
    for bound in (low, high):
        shoulder.axhline(bound, color="grey", lw=0.8, ls=":")
    elbow.set_ylabel("theta2, elbow [rad]")
    shoulder.set_ylabel("theta1, shoulder [rad]")
    shoulder.set_xlabel("t [s]")
    elbow.set_title("Drake's AcrobotPlant, y = theta2 (bounds of theta1 dotted)")
    elbow.legend(fontsize=8, loc="upper right")
    shoulder.legend(fontsize=8, loc="upper right")
    for ax in (elbow, shoulder):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def measure(quick: bool = False, figures: Path | None = None) -> dict[str, float]:
    """Every figure of the two Drake plants (seeded)."""
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
    return {**pendulum(quick, figures), **acrobot(quick, figures)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short budget (under 40 s)")
    parser.add_argument("--figures", type=Path, default=None, help="write the figures here")
    args = parser.parse_args()
    for name, value in measure(args.quick, args.figures).items():
        print(f"{name}: {value:.6g}" if math.isfinite(value) else f"{name}: {value}")


if __name__ == "__main__":
    main()
