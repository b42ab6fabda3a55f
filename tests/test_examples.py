"""Every script in examples/ runs from a fresh folder in its quick mode and writes what it
says it writes."""

import ast
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from meshcat_html import keyframes

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_example(name: str, cwd: Path, *args: str) -> dict[str, str]:
    """Run ``examples/<name>.py --output out`` with ``FBL_EXAMPLES_QUICK=1`` in ``cwd``;
    return its ``name: value`` lines."""
    env = {**os.environ, "FBL_EXAMPLES_QUICK": "1", "OPENBLAS_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / f"{name}.py"), "--output", "out", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, f"{name}:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    pairs = (line.split(": ", 1) for line in result.stdout.splitlines() if ": " in line)
    return dict(pairs)


def is_png(path: str | Path) -> bool:
    return Path(path).read_bytes().startswith(PNG_MAGIC)


def test_every_example_has_a_docstring_and_a_smoke_test():
    scripts = sorted(p.stem for p in EXAMPLES.glob("*.py"))
    tested = sorted(name.removeprefix("test_") for name in globals() if name.startswith("test_"))
    for name in scripts:
        docstring = ast.get_docstring(ast.parse((EXAMPLES / f"{name}.py").read_text()))
        assert docstring and "What it shows" in docstring, name
        assert f"python examples/{name}.py" in docstring, name
        assert name in tested, f"examples/{name}.py has no smoke test here"


def test_compose_training_diagram(tmp_path):
    figures = run_example("compose_training_diagram", tmp_path)
    assert (tmp_path / figures["diagram"]).is_file()
    nominal = [float(v) for v in figures["nominal l-bar_k"].split()]
    ideal = [float(v) for v in figures["ideal l-bar_k"].split()]
    assert len(nominal) == len(ideal) == 5
    assert max(ideal) < 1e-3 < min(nominal)  # the true model's controller is at the floor


def test_train_from_python(tmp_path):
    figures = run_example("train_from_python", tmp_path)
    assert figures["rounds_run"] == "2"  # the quick budget; the callback saw each round
    assert is_png(tmp_path / figures["figure"])
    run = tmp_path / figures["run folder"]
    assert (run / "checkpoint.pt").is_file() and (run / "metrics.jsonl").is_file()
    assert float(figures["normalised_loss"]) < 1.0


def test_bring_your_own_plant(tmp_path):
    figures = run_example("bring_your_own_plant", tmp_path)
    assert figures["derived relative degree"] == "(2,)"
    assert float(figures["normalised_loss"]) < 0.1
    assert float(figures["tracking_rms_learned"]) < float(figures["tracking_rms_nominal"])
    assert is_png(tmp_path / figures["figure"])
    tracks = keyframes((tmp_path / figures["animation"]).read_text(encoding="utf-8"))
    assert len(tracks["/drake/plant/block"]) == 61  # 3 s at dt = 0.05, both ends


def test_drake_pendulum(tmp_path):
    figures = run_example("drake_pendulum", tmp_path)
    rms = {name: float(figures[f"tracking_rms_{name}"]) for name in ("ideal", "nominal", "learned")}
    assert rms["learned"] <= 1.5 * rms["ideal"] < rms["nominal"]
    assert is_png(tmp_path / figures["figure"])


def test_multibody_family(tmp_path):
    figures = run_example("multibody_family", tmp_path)
    assert figures["derived relative degree"] == "(2,)"
    assert float(figures["gap_closed"]) > 1.0  # 1.039 measured
    rms = {name: float(figures[f"tracking_rms_{name}"]) for name in ("ideal", "nominal", "learned")}
    assert rms["learned"] < rms["ideal"] < rms["nominal"]
    assert float(figures["max_abs_shoulder_learned"]) < math.pi / 2  # the zero dynamics bounded
    assert is_png(tmp_path / figures["figure"])
    # The family, training, evaluation and tracking: the lines between the example's
    # markers that are neither blank nor comments.
    lines = (EXAMPLES / "multibody_family.py").read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if "# The user code" in line)
    end = next(i for i, line in enumerate(lines) if "# The end of the user code" in line)
    code = [line for line in lines[start + 1 : end] if line.strip() and "#" != line.strip()[0]]
    assert len(code) == 14


def test_analyse_basis(tmp_path):
    figures = run_example("analyse_basis", tmp_path)
    assert (int(figures["gram_rank"]), int(figures["gram_dimension"])) == (78, 84)
    assert float(figures["probe_max_line_residual"]) < 1e-8  # P is quadratic in theta
    assert float(figures["optimum_normalised_loss"]) < 1e-2
    assert is_png(tmp_path / "out" / "gram_spectrum.png")
    assert is_png(tmp_path / "out" / "probe_lines.png")
    assert is_png(tmp_path / "out" / "probe_slice.png")


def test_meshcat_tracking(tmp_path):
    figures = run_example("meshcat_tracking", tmp_path)
    assert float(figures["tracking_rms_ideal"]) < float(figures["tracking_rms_nominal"])
    tracks = keyframes((tmp_path / figures["animation"]).read_text(encoding="utf-8"))
    assert len(tracks["/drake/plant/body"]) == 101  # 2 s at dt = 0.01, at 50 frames/s
    assert (tmp_path / "out" / "quadrotor" / "tracking_figure-eight_3d.png").is_file()


def test_deploy_learned_law(tmp_path):
    figures = run_example("deploy_learned_law", tmp_path)
    # The run's correction, in a diagram the example wrote, tracks better than the nominal law.
    assert float(figures["tracking_rms_learned"]) < 0.5 * float(figures["tracking_rms_nominal"])
    assert is_png(tmp_path / figures["figure"])
    assert "learned_law" in (tmp_path / figures["diagram"]).read_text(encoding="utf-8")
    assert (tmp_path / figures["run folder"] / "checkpoint.pt").is_file()


def test_arm_hand_circle(tmp_path):
    figures = run_example("arm_hand_circle", tmp_path)
    assert float(figures["derivative_check_error"]) <= 1e-6
    assert float(figures["tracking_rms_learned"]) < float(figures["tracking_rms_nominal"])
    assert is_png(tmp_path / figures["figure"])
    tracks = keyframes((tmp_path / figures["animation"]).read_text(encoding="utf-8"))
    assert len(tracks["/drake/plant/right_hand"]) == 61  # 3 s at dt = 0.05, both ends
    assert len(tracks["/drake/desired/marker"]) == 61


@pytest.mark.slow  # the same example on the arm (its animation: tests/test_animation.py)
def test_meshcat_tracking_of_the_arm(tmp_path):
    figures = run_example("meshcat_tracking", tmp_path, "--system", "arm")
    tracks = keyframes((tmp_path / figures["animation"]).read_text(encoding="utf-8"))
    assert len(tracks["/drake/plant/right_hand"]) == 41  # 2 s at dt = 0.05
    assert (tmp_path / "out" / "arm" / "tracking_square-wave_error.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        "compose_training_diagram",
        "train_from_python",
        "bring_your_own_plant",
        "drake_pendulum",
        "analyse_basis",
        "meshcat_tracking",
        "deploy_learned_law",
        "arm_hand_circle",
        "multibody_family",
    ],
)
def test_example_runs_with_its_full_budget(name, tmp_path):
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    env.pop("FBL_EXAMPLES_QUICK", None)
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / f"{name}.py"), "--output", "out"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    assert "figure: " in result.stdout or "diagram: " in result.stdout
