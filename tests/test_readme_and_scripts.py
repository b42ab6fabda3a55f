"""Every command in the README and every script runs (in a smoke mode where it trains)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _run(args, cwd, timeout=600):
    result = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, (
        f"{args} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    )
    return result.stdout


def test_readme_python_example_runs(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert blocks, "the README has a Python example"
    script = tmp_path / "example.py"
    script.write_text(blocks[0], encoding="utf-8")
    out = _run([sys.executable, str(script)], cwd=tmp_path)
    assert (tmp_path / "training_diagram.svg").read_text().lstrip().startswith(("<?xml", "<svg"))
    numbers = [float(t) for t in re.findall(r"[-+]?\d+\.\d+(?:e[-+]?\d+)?|nan", out)]
    assert len(numbers) >= 5  # the first sample is NaN, then five losses


def test_readme_names_the_two_commands_and_ci_runs_the_test_command():
    assert "bash scripts/setup.sh && python3 -m fbl_drake train double-pendulum" in README
    assert "python3 -m pytest" in README
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "bash scripts/setup.sh" in ci and "python3 -m pytest" in ci


def test_shell_scripts_parse():
    for script in (ROOT / "scripts" / "setup.sh", ROOT / ".ci" / "run"):
        _run(["bash", "-n", str(script)], cwd=ROOT)


@pytest.mark.parametrize("script", ["double_pendulum.py", "rbf_width.py"])
def test_bench_scripts_run_in_smoke_mode(script, tmp_path):
    out = _run([sys.executable, str(ROOT / "bench" / script), "--smoke"], cwd=tmp_path)
    lines = [line for line in out.splitlines() if line.strip()]
    assert lines and all(re.fullmatch(r"[a-z0-9_.]+: \S+", line) for line in lines), out
    if script == "double_pendulum.py":
        names = {line.split(":")[0] for line in lines}
        assert {
            "reinforce_wall_s",
            "reinforce_normalised_loss",
            "least_squares_normalised_loss",
            "least_squares_transitions",
            "tracking_rms_ideal",
            "tracking_rms_nominal",
            "tracking_rms_reinforce",
            "tracking_rms_least_squares",
        } <= names


@pytest.mark.slow
def test_readme_main_job_runs_as_written(tmp_path):
    """The README's main job with its default settings (about a minute)."""
    out = _run(
        [sys.executable, "-m", "fbl_drake", "train", "double-pendulum", "--no-progress"],
        cwd=tmp_path,
        timeout=1800,
    )
    figures = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    assert float(figures["normalised_loss"]) < 1e-2


@pytest.mark.parametrize(
    ("command", "names"),
    [
        (
            ["bench/analysis.py"],
            {
                "gram_rank",
                "gram_dimension",
                "gram_condition",
                "gram_lambda_min",
                "gram_wall_s",
                "optimum_normalised_loss",
                "reinforce_normalised_loss",
                "natural_gradient_normalised_loss",
                "least_squares_normalised_loss",
                "default_basis",
                "default_least_squares_normalised_loss",
            },
        ),
        (["bench/basis_study.py"], {"default_basis", "poly2_optimum_normalised_loss"}),
        (["-m", "fbl_drake.analysis.theorem_one"], {"exact_basis_max_input_error"}),
    ],
)
def test_analysis_scripts_run_in_quick_mode(command, names, tmp_path):
    args = [str(ROOT / c) if c.endswith(".py") else c for c in command]
    out = _run([sys.executable, *args, "--quick"], cwd=tmp_path)
    lines = [line for line in out.splitlines() if line.strip()]
    assert lines and all(re.fullmatch(r"[a-z0-9_.]+: \S+", line) for line in lines), out
    assert names <= {line.split(":")[0] for line in lines}


def test_readme_analysis_example_runs(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    example = next(b for b in blocks if "fbl_drake.analysis" in b)
    script = tmp_path / "analysis_example.py"
    script.write_text(example, encoding="utf-8")
    out = _run([sys.executable, str(script)], cwd=tmp_path)
    assert "rank 78 of 84" in out
    assert re.search(r"\(sin q2\)\^2 ~ \+1\.6\d \[1\] -(0\.9\d|1) \[\(cos q2\)\^2\]", out), out
    assert 0 < float(out.strip().splitlines()[-1]) < 1
