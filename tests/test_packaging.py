"""Both an editable and a plain (wheel) install import everything and find the model files."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBE = """
import importlib, pathlib, sys
for name in ["fbl_drake", "fbl_drake.diagrams.training_diagram", "fbl_drake.diagrams.render",
             "fbl_drake.analysis", "fbl_drake.models", "fbl_drake.experiments.train_job",
             "fbl_drake.cli"]:
    importlib.import_module(name)
import fbl_drake, fbl_drake.diagrams, fbl_drake.analysis
from fbl_drake.models import model_text
from fbl_drake.plants import DoublePendulumFactory
assert "<sdf" in model_text("double_pendulum.sdf")
f = DoublePendulumFactory()
assert f.make_plant(f.true_params()).num_actuators() == 2
print(pathlib.Path(fbl_drake.__file__).parent)
print(pathlib.Path(fbl_drake.diagrams.__file__).parent)
print((pathlib.Path(fbl_drake.__file__).parent / "py.typed").exists())
"""


def _probe(env=None, cwd=None) -> list[str]:
    result = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, cwd=cwd, timeout=300
    )
    assert result.returncode == 0, result.stderr
    return result.stdout.split()


def test_installed_package_imports_from_anywhere(tmp_path):
    # The project as installed for this test run (editable in development and CI).
    package_dir, diagrams_dir, typed = _probe(cwd=tmp_path)
    assert Path(package_dir).name == "fbl_drake"
    assert typed == "True"


@pytest.mark.slow  # a pip build and install of a copy of the tree
def test_plain_install_imports_everything_and_finds_models(tmp_path):
    # Build from a copy, so the in-tree build folder of setuptools stays out of the checkout.
    source = tmp_path / "source"
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(
            ".git", "build", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache", "runs"
        ),
    )
    target = tmp_path / "site"
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "--target",
            str(target),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert build.returncode == 0, build.stderr
    env = {**os.environ, "PYTHONPATH": str(target)}
    package_dir, diagrams_dir, typed = _probe(env=env, cwd=tmp_path)
    assert Path(package_dir) == target / "fbl_drake"
    assert Path(diagrams_dir) == target / "fbl_drake" / "diagrams"
    assert typed == "True"
