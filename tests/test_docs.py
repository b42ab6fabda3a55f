"""The Sphinx docs build with warnings as errors, and the API pages name every module."""

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from test_docstrings import public_modules

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_every_module_has_a_place_in_the_api_reference():
    text = "\n".join(p.read_text(encoding="utf-8") for p in (DOCS / "api").glob("*.rst"))
    documented = set(re.findall(r"\.\. automodule:: (\S+)", text))
    missing = [m for m in public_modules() if m not in documented and m != "fbl_drake"]
    assert not missing, f"add to docs/api/<layer>.rst: {missing}"


@pytest.mark.slow  # a whole Sphinx build (the API pages' coverage is checked above)
def test_the_docs_build_without_warnings(tmp_path):
    if (
        importlib.util.find_spec("sphinx") is None
        or importlib.util.find_spec("myst_parser") is None
    ):
        if os.environ.get("CI"):
            pytest.fail("CI must build the docs: install the docs extra (.ci/run does)")
        pytest.skip("the docs extra is not installed: pip install -e '.[docs]'")
    result = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         str(DOCS), str(tmp_path / "html")],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-6000:]
    for page in ("index", "architecture", "double_pendulum", "quadrotor", "examples"):
        assert (tmp_path / "html" / f"{page}.html").is_file(), page
    experiments = (tmp_path / "html" / "api" / "experiments.html").read_text(encoding="utf-8")
    assert "write_tracking_animation" in experiments


def test_the_readme_links_the_examples_the_tutorial_and_the_docs():
    readme = (DOCS.parent / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 120  # a newcomer reads it in two minutes
    local = [t for t in re.findall(r"\]\(([^)#]+)\)", readme) if "://" not in t]
    for target in local:
        assert (DOCS.parent / target).exists(), target
    for page in ("docs/usage.md", "docs/examples.md", "docs/tutorial.ipynb", "docs/robot.md"):
        assert page in local, page
    assert "sphinx -W -b html docs docs/_build/html" in readme
    usage = (DOCS / "usage.md").read_text(encoding="utf-8")
    usage_links = [t for t in re.findall(r"\]\(([^)#]+)\)", usage) if "://" not in t]
    for target in usage_links:
        assert (DOCS / target).exists(), target
    for script in (DOCS.parent / "examples").glob("*.py"):
        assert f"../examples/{script.name}" in usage_links, script.name
    assert "--meshcat-html FILE" in usage


#: Citations of what a user does not have: the design and review notes, issue numbers,
#: section signs, a shared folder (spelled in pieces, so that this file does not match).
UNAVAILABLE = re.compile(
    r"\b"
    + "DESI"
    + r"GN\b|\b"
    + "REVI"
    + r"EW\b|\b[Ii]"
    + r"ssues?\s+#?\d|"
    + "\u00a7"
    + r"|\.\./"
    + "shared"
    + r"|\b"
    + "shared/"
    + "facts"
)
TEXT_SUFFIXES = {".py", ".md", ".rst", ".ipynb", ".toml", ".yaml", ".txt", ".cfg", ".sh"}


def test_no_text_cites_a_document_or_an_issue_a_user_does_not_have():
    root = DOCS.parent
    found = []
    for folder in ("fbl_drake", "diagrams", "analysis", "models", "docs", "tests", "bench",
                   "examples", "scripts"):  # fmt: skip
        for path in sorted((root / folder).rglob("*")):
            if path.suffix in TEXT_SUFFIXES and "_build" not in path.parts:
                for number, line in enumerate(path.read_text(encoding="utf-8").splitlines()):
                    if UNAVAILABLE.search(line):
                        found.append(f"{path.relative_to(root)}:{number + 1}: {line.strip()}")
    for name in ("README.md", "pyproject.toml"):
        for number, line in enumerate((root / name).read_text(encoding="utf-8").splitlines()):
            if UNAVAILABLE.search(line):
                found.append(f"{name}:{number + 1}: {line.strip()}")
    assert not found, "say the fact itself, or link a page of docs/:\n" + "\n".join(found)
