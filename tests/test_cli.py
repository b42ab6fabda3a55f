"""The command line in smoke mode: train, resume, evaluate, track, render, help and errors."""

import contextlib
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from script_helpers import env_with_module

from fbl_drake.cli import main
from fbl_drake.experiments.config import load_config
from fbl_drake.learning.checkpoint import load_checkpoint

#: A small held-out set, tracking run and basis, for any learner.
SETUP = [
    "-o", "evaluation.num_samples=100",
    "-o", "tracking.duration=1.0",
    "-o", "basis=rbf",
    "-o", "basis.num_functions=30",
]  # fmt: skip
#: SETUP and a small least-squares budget (the double pendulum's default learner).
SMALL = ["-o", "learner.rounds=2", "-o", "learner.rollouts_per_round=100", *SETUP]
SUMMARY_NAMES = (
    "nominal_loss",
    "ideal_loss",
    "learned_loss",
    "normalised_loss",
    "gap_closed",
    "tracking_rms_ideal",
    "tracking_rms_nominal",
    "tracking_rms_learned",
)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_cli(*argv) -> tuple[int, str, str]:
    """``main(argv)`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exit_:  # argparse (--help, usage errors) and explicit exits
            code = exit_.code if isinstance(exit_.code, int) else 1
            if isinstance(exit_.code, str):
                err.write(exit_.code)
    return code, out.getvalue(), err.getvalue()


def figures_of(stdout: str) -> dict[str, str]:
    """The ``name: value`` lines of a command's output."""
    pairs = (line.split(": ", 1) for line in stdout.splitlines() if ": " in line)
    return {name: value for name, value in pairs}


def train(output: Path, *extra) -> tuple[int, str, str]:
    return run_cli("train", "double-pendulum", "--output", output, "--no-progress", *extra)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One small least-squares run (2 rounds of 100 rollouts), without rendering."""
    output = tmp_path_factory.mktemp("cli") / "run"
    code, stdout, stderr = train(output, "--no-render", *SMALL)
    assert code == 0, stderr
    return output, stdout


def test_train_writes_the_run_folder(run_dir):
    output, _ = run_dir
    config = load_config(output / "config.yaml")
    assert config == load_config(overrides=[o for o in SMALL if o != "-o"])
    checkpoint = load_checkpoint(output / "checkpoint.pt")
    assert checkpoint["learner"] == "least-squares" and checkpoint["epoch"] == 2
    rows = [json.loads(line) for line in (output / "metrics.jsonl").read_text().splitlines()]
    assert [row["epoch"] for row in rows] == [1, 2]  # one JSON line per epoch
    assert all(row["rollouts"] == 100 and row["transitions"] == 500 for row in rows)
    assert "heldout_normalised" in rows[-1]
    evaluation = json.loads((output / "evaluation.json").read_text())
    assert set(SUMMARY_NAMES) <= set(evaluation)
    assert evaluation["transitions"] == 1000
    for name in ("learning_curve.png", "tracking.png"):
        assert (output / "figures" / name).read_bytes().startswith(PNG_MAGIC), name
    assert not list((output / "figures").glob("*.svg")), "--no-render writes no SVG"


def test_train_prints_the_figures_last(run_dir):
    output, stdout = run_dir
    lines = stdout.strip().splitlines()
    assert lines[0] == f"run folder: {output}"
    figures = figures_of(stdout)
    for name in SUMMARY_NAMES:
        assert name in figures, name
        float(figures[name])  # every figure is a number
    assert figures["transitions"] == "1000" and figures["diverged_rollouts"] == "0"
    # Measured: normalised loss 0.26, gap closed 0.74.
    assert float(figures["normalised_loss"]) < 0.5
    assert float(figures["gap_closed"]) > 0.5
    evaluation = json.loads((output / "evaluation.json").read_text())
    assert float(figures["normalised_loss"]) == pytest.approx(evaluation["normalised_loss"], 1e-5)


def test_train_renders_the_diagrams(tmp_path):
    pytest.importorskip(
        "fbl_drake.diagrams.render", reason="fbl_drake.diagrams.render is not written yet"
    )
    if shutil.which("dot") is None:
        pytest.skip("rendering SVG needs the Graphviz 'dot' binary")
    overrides = [
        *SMALL,
        "-o",
        "learner.rounds=1",
        "-o",
        "learner.rollouts_per_round=20",
    ]
    code, _, stderr = train(tmp_path / "run", *overrides)
    assert code == 0, stderr
    for name in ("training_diagram.svg", "tracking_diagram.svg"):
        text = (tmp_path / "run" / "figures" / name).read_text()
        assert text.lstrip().startswith(("<?xml", "<svg")) and "</svg>" in text, name


def test_a_second_train_into_the_same_folder_exits_2(run_dir):
    output, _ = run_dir
    before = (output / "checkpoint.pt").read_bytes()
    code, _, stderr = train(output, "--no-render", *SMALL)
    assert code == 2
    assert stderr.startswith("error:") and "already holds a run" in stderr and "--resume" in stderr
    assert (output / "checkpoint.pt").read_bytes() == before


def test_resume_of_a_finished_run_reevaluates_it(run_dir, tmp_path):
    source, first_stdout = run_dir
    output = tmp_path / "run"
    shutil.copytree(source, output)
    metrics_before = (output / "metrics.jsonl").read_text()
    code, stdout, stderr = train(output, "--resume", "--no-render")
    assert code == 0, stderr
    assert "resumed least-squares" in stdout and "at epoch 2" in stdout
    assert load_checkpoint(output / "checkpoint.pt")["epoch"] == 2
    assert (output / "metrics.jsonl").read_text() == metrics_before  # nothing trained again
    figures, first = figures_of(stdout), figures_of(first_stdout)
    assert figures["transitions"] == first["transitions"] == "1000"
    assert float(figures["normalised_loss"]) == pytest.approx(float(first["normalised_loss"]), 1e-4)


def test_resume_continues_an_interrupted_run(tmp_path, interrupt_round_two):
    output = tmp_path / "run"
    code, _, stderr = train(output, "--no-render", *SMALL)
    assert code == 130
    assert "interrupted" in stderr and "--resume" in stderr
    assert load_checkpoint(output / "checkpoint.pt")["epoch"] == 1
    first_row = (output / "metrics.jsonl").read_text().splitlines()
    assert len(first_row) == 1

    interrupt_round_two()  # restored
    code, stdout, stderr = train(output, "--resume", "--no-render")
    assert code == 0, stderr
    assert "at epoch 1" in stdout
    assert load_checkpoint(output / "checkpoint.pt")["epoch"] == 2
    rows = (output / "metrics.jsonl").read_text().splitlines()
    assert rows[0] == first_row[0]  # the interrupted run's epoch, kept from the checkpoint
    assert [json.loads(row)["epoch"] for row in rows] == [1, 2]
    assert json.loads(rows[1])["data"] == 1000
    assert figures_of(stdout)["transitions"] == "1000"


def test_resume_with_more_epochs_extends_a_run(tmp_path):
    output = tmp_path / "run"
    small = [*SMALL, "-o", "learner.rollouts_per_round=20"]
    assert train(output, "--no-render", "--epochs", "1", *small)[0] == 0
    code, _, stderr = train(output, "--resume", "--no-render", "--epochs", "2")
    assert code == 0, stderr
    assert load_config(output / "config.yaml").learner.rounds == 2
    assert load_checkpoint(output / "checkpoint.pt")["epoch"] == 2
    assert len((output / "metrics.jsonl").read_text().splitlines()) == 2


def test_train_reinforce_smoke(tmp_path):
    output = tmp_path / "run"
    code, stdout, stderr = train(
        output,
        "--no-render",
        "--learner", "reinforce",
        "--seed", "4",
        *SETUP,
        "-o", "learner.epochs=3",
        "-o", "learner.rollouts_per_epoch=10",
    )  # fmt: skip
    assert code == 0, stderr
    config = load_config(output / "config.yaml")
    assert (config.learner_name, config.seed) == ("reinforce", 4)
    assert load_checkpoint(output / "checkpoint.pt")["learner"] == "reinforce"
    rows = [json.loads(line) for line in (output / "metrics.jsonl").read_text().splitlines()]
    assert [row["epoch"] for row in rows] == [1, 2, 3]
    assert figures_of(stdout)["transitions"] == str(3 * 10 * 5)


def test_evaluate_prints_the_figures_of_a_run(run_dir):
    output, train_stdout = run_dir
    code, stdout, stderr = run_cli("evaluate", output)
    assert code == 0, stderr
    figures = figures_of(stdout)
    assert set(SUMMARY_NAMES) <= set(figures)
    trained = figures_of(train_stdout)
    for name in ("nominal_loss", "ideal_loss", "tracking_rms_nominal"):
        assert float(figures[name]) == pytest.approx(float(trained[name]), rel=1e-5), name
    assert float(figures["normalised_loss"]) == pytest.approx(
        float(trained["normalised_loss"]), rel=1e-4
    )


def test_track_a_square_wave_plots_and_prints(run_dir):
    output, _ = run_dir
    code, stdout, stderr = run_cli("track", output, "--reference", "square-wave")
    assert code == 0, stderr
    figure = output / "figures" / "tracking_square-wave.png"
    assert stdout.startswith(f"figure: {figure}")
    assert figure.read_bytes().startswith(PNG_MAGIC)
    figures = figures_of(stdout)
    rms = {c: float(figures[f"tracking_rms_{c}"]) for c in ("ideal", "nominal", "learned")}
    # Measured over 1 s (the run's duration): ideal 0, nominal 0.37, learned 0.42.
    assert rms["ideal"] < 1e-3 < rms["nominal"] < 10.0
    assert 0 <= rms["learned"] < 10.0


def test_render_writes_dot_files(tmp_path):
    code, stdout, stderr = run_cli(
        "render", "double-pendulum", "--output", tmp_path, "--format", "dot",
        "-o", "basis=rbf", "-o", "basis.num_functions=5",
    )  # fmt: skip
    assert code == 0, stderr
    for name in ("training_diagram.dot", "tracking_diagram.dot"):
        path = tmp_path / name
        assert str(path) in stdout
        text = path.read_text()
        assert text.lstrip().startswith("digraph") and "plant" in text, name


@pytest.mark.parametrize(
    "command",
    [[], ["train"], ["evaluate"], ["track"], ["render"], ["config"], ["fit"], ["control"]],
)
def test_every_help_exits_0(command):
    code, stdout, _ = run_cli(*command, "--help")
    assert code == 0
    assert stdout.startswith("usage: python -m fbl_drake")


def test_module_help_runs_in_a_fresh_interpreter():
    result = subprocess.run(
        [sys.executable, "-m", "fbl_drake", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    for command in ("train", "evaluate", "track", "render"):
        assert command in result.stdout


@pytest.mark.parametrize(
    ("override", "named"),
    [("bogus=1", "bogus"), ("tracking.period=-1", "tracking.period"), ("seed", "KEY=VALUE")],
)
def test_a_bad_override_exits_2_with_an_error(tmp_path, override, named):
    code, stdout, stderr = train(tmp_path / "run", "-o", override)
    assert code == 2
    assert stderr.startswith("error:") and named in stderr
    assert not (tmp_path / "run").exists(), "nothing is written for a bad config"


def test_a_bad_override_of_evaluate_exits_2(run_dir):
    output, _ = run_dir
    code, _, stderr = run_cli("evaluate", output, "-o", "basis.kind=fourier")
    assert code == 2 and stderr.startswith("error:") and "fourier" in stderr


def test_a_malformed_yaml_override_exits_2(tmp_path):
    # Regression: a YAML syntax error in an override once crashed main with a traceback.
    code, _, stderr = train(tmp_path / "run", "-o", "seed=[1,")
    assert code == 2 and stderr.startswith("error:") and "seed=[1," in stderr


def test_usage_errors(tmp_path):
    code, _, stderr = run_cli("evaluate", tmp_path / "no-such-run")
    assert code == 2 and stderr.startswith("error:") and "no-such-run" in stderr
    code, _, stderr = run_cli("train", "double-pendulum", "--resume")
    assert code != 0 and "--resume needs --output" in stderr
    code, _, stderr = run_cli("train", "cartpole")
    assert code == 2 and "invalid choice" in stderr
    code, _, stderr = run_cli("track", tmp_path, "--reference", "triangle")
    assert code == 2 and "invalid choice" in stderr


def test_resume_without_an_output_folder_exits_2():
    code, _, err = run_cli("train", "double-pendulum", "--resume")
    assert code == 2
    assert "--output" in err


def test_config_prints_yaml_that_loads_back_to_the_same_config(tmp_path):
    overrides = ["seed=7", "basis=rbf", "basis.width_scale=0.5"]
    code, out, _ = run_cli("config", *(a for o in overrides for a in ("-o", o)))
    assert code == 0
    assert "basis: !RbfConfig" in out and "learner: !LeastSquaresConfig" in out
    path = tmp_path / "config.yaml"
    path.write_text(out, encoding="utf-8")
    assert load_config(path) == load_config(overrides=overrides)


def _reject_constant(token: str):
    raise ValueError(f"not JSON: {token}")


def test_every_json_file_a_run_writes_is_strict_json(tmp_path):
    # A polynomial basis in (sin q, cos q) with every monomial holds sin² + cos² = 1: its
    # Gram matrix is rank-deficient, so the full-space condition number is infinite.
    output = tmp_path / "run"
    code, stdout, stderr = train(
        output, "--no-render", *SMALL, "-o", "basis=polynomial", "-o", "basis.degree=2",
        "-o", "basis.cos_degree=null",
    )  # fmt: skip
    assert code == 0, stderr
    assert figures_of(stdout)["gram_condition_number"] == "inf"
    files = sorted(output.rglob("*.json")) + sorted(output.rglob("*.jsonl"))
    assert {f.name for f in files} == {"evaluation.json", "metrics.jsonl"}
    for path in files:
        text = path.read_text()
        lines = text.splitlines() if path.suffix == ".jsonl" else [text]
        for line in lines:
            json.loads(line, parse_constant=_reject_constant)  # NaN, Infinity raise
    evaluation = json.loads((output / "evaluation.json").read_text())
    assert evaluation["gram_condition_number"] is None  # null: not finite (documented)
    assert 1 <= evaluation["gram_condition_number_range"] < float("inf")
    assert evaluation["gram_rank"] < evaluation["gram_dimension"]


def test_quadrotor_train_track_and_render(tmp_path):
    output = tmp_path / "quad"
    code, stdout, stderr = run_cli(
        "train", "quadrotor", "--output", output, "--no-progress", "--attitude", "rigid-body",
        "-o", "learner.rounds=1", "-o", "learner.rollouts_per_round=20",
        "-o", "basis.degree=1", "-o", "evaluation.num_samples=50",
        "-o", "tracking.duration=0.5",
    )  # fmt: skip
    assert code == 0, stderr
    figures = figures_of(stdout)
    assert load_config(output / "config.yaml").attitude == "rigid-body"
    assert float(figures["tracking_rms_ideal"]) < float(figures["tracking_rms_nominal"])
    for name in ("tracking.png", "tracking_3d.png", "training_diagram.svg"):
        assert (output / "figures" / name).is_file(), name
    svg = (output / "figures" / "training_diagram.svg").read_text()
    assert "OutputDerivatives" in svg or "xi" in svg
    code, stdout, stderr = run_cli("track", output, "--reference", "corkscrew")
    assert code == 0, stderr
    assert (output / "figures" / "tracking_corkscrew_3d.png").is_file()
    assert float(figures_of(stdout)["tracking_rms_ideal"]) < 0.05


def test_arm_train_with_both_learners_evaluate_and_track(tmp_path):
    small = (
        "-o", "evaluation.num_samples=30", "-o", "tracking.duration=3.0",
        "-o", "basis.num_state_samples=200",
    )  # fmt: skip
    ppo = tmp_path / "arm-ppo"
    code, stdout, stderr = run_cli(
        "train", "arm", "--output", ppo, "--no-progress", "--epochs", "2",
        "-o", "learner.rollouts_per_epoch=16", "-o", "learner.minibatch_size=16",
        "-o", "basis.hidden_sizes=[16, 16]", *small,
    )  # fmt: skip
    assert code == 0, stderr
    config = load_config(ppo / "config.yaml")
    assert (config.learner_name, config.basis.kind, config.num_steps) == ("ppo", "mlp", 1)
    figures = figures_of(stdout)
    # The square wave's first step (at 2.5 s) is inside the run; the ideal tracks best.
    assert float(figures["tracking_l2_ideal"]) < float(figures["tracking_l2_nominal"])
    assert 0 <= float(figures["effort_limit_share_training"]) <= 1
    for name in ("tracking.png", "tracking_error.png", "learning_curve.png"):
        assert (ppo / "figures" / name).is_file(), name

    ls = tmp_path / "arm-ls"
    code, stdout, stderr = run_cli(
        "train", "arm", "--learner", "least-squares", "--output", ls, "--no-progress",
        "-o", "learner.rounds=1", "-o", "learner.rollouts_per_round=30",
        "-o", "basis.degree=1", *small,
    )  # fmt: skip
    assert code == 0, stderr
    basis = load_config(ls / "config.yaml").basis  # the learner's own default (the study's)
    assert (basis.kind, basis.cos_degree) == ("polynomial", 1)

    code, stdout, stderr = run_cli("evaluate", ls)
    assert code == 0, stderr
    assert "tracking_l2_learned" in figures_of(stdout)
    code, stdout, stderr = run_cli("track", ls, "--duration", "1.0")
    assert code == 0, stderr
    assert (ls / "figures" / "tracking_square-wave_error.png").is_file()


def test_arm_effects_are_configurable_from_the_command_line(tmp_path):
    code, stdout, stderr = run_cli(
        "train", "arm", "--output", tmp_path / "bad", "--no-progress",
        "-o", "arm.actuator_bandwidth=-3",
    )  # fmt: skip
    assert code != 0
    assert "arm.actuator_bandwidth must be finite and > 0" in stderr


def test_the_ray_backend_without_ray_exits_2_with_a_one_line_error(tmp_path):
    # A real process whose `import ray` fails, as where the ray extra is not installed.
    env = env_with_module(
        tmp_path / "no_ray", "ray", "raise ImportError(\"No module named 'ray'\")\n"
    )
    output = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "fbl_drake", "train", "double-pendulum", "--backend", "ray",
         "--output", str(output), "--no-progress", "--no-render"],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: workers.backend=ray needs Ray")
    assert "pip install 'fbl-drake[ray]'" in lines[0] and "Traceback" not in result.stderr
    assert not output.exists(), "nothing is written when the backend cannot start"
