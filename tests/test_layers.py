"""The structure docs/architecture.md states, checked on the code: no import runs back up
the layers, and no function of the library or of its benchmarks (bench/) is longer than
60 lines of code."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Each package or module of the library and its layer (docs/architecture.md, lowest first);
#: a module may import its own layer and the ones below.
LAYERS = {
    "fbl_drake.checks": 0,
    "fbl_drake.plant_interface": 0,
    "fbl_drake.drake_templates": 0,
    "fbl_drake.models": 0,
    "fbl_drake.bases": 1,
    "fbl_drake.linearization": 1,
    "fbl_drake.systems": 2,
    "fbl_drake.plants": 2,
    "fbl_drake.diagrams": 3,
    "fbl_drake.learning": 4,
    "fbl_drake.envs": 5,
    "fbl_drake.robot": 5,
    "fbl_drake.analysis": 6,
    "fbl_drake.experiments": 7,
    "fbl_drake.cli": 7,
    "fbl_drake.__main__": 7,
}
#: Where each package's files are (the package-dir mapping of pyproject.toml).
SOURCES = {"fbl_drake": ROOT / "fbl_drake", "fbl_drake.diagrams": ROOT / "diagrams",
           "fbl_drake.analysis": ROOT / "analysis", "fbl_drake.models": ROOT / "models"}  # fmt: skip
MAX_LINES = 60
#: Where no function may be longer than ``MAX_LINES``: the library's files and the benches'.
LENGTH_CHECKED = {**SOURCES, "bench": ROOT / "bench"}


def _modules() -> dict[str, Path]:
    modules = {}
    for package, folder in SOURCES.items():
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            name = ".".join((package, *parts)).removesuffix(".__init__")
            if package == "fbl_drake" and parts[0] in ("diagrams", "analysis", "models"):
                continue
            modules[name] = path
    return modules


def _layer(module: str) -> int | None:
    if module == "fbl_drake":
        return 0  # the package's __init__: a docstring and a version
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if module == prefix or module.startswith(prefix + "."):
            return LAYERS[prefix]
    return None


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.append((node.lineno, node.module))
    return [(line, name) for line, name in found if name.split(".")[0] == "fbl_drake"]


def test_every_module_has_a_layer():
    assert {name: _layer(name) for name in _modules() if _layer(name) is None} == {}


def test_no_import_runs_back_up_the_layers():
    upward = []
    for name, path in _modules().items():
        for line, imported in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            if imported != "fbl_drake" and _layer(imported) > _layer(name):
                upward.append(f"{path.relative_to(ROOT)}:{line} ({name}) imports {imported}")
    assert upward == []


def _docstring_lines(node: ast.AST) -> int:
    body = getattr(node, "body", None)
    first = body[0] if body else None
    if isinstance(first, ast.Expr) and isinstance(getattr(first, "value", None), ast.Constant):
        if isinstance(first.value.value, str):
            return first.end_lineno - first.lineno + 1
    return 0


def _code_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of a function without its docstring and without the classes it defines: a
    pydrake template function's body is its class, whose methods count one by one."""
    classes = sum(
        sub.end_lineno - sub.lineno + 1 for sub in ast.walk(node) if isinstance(sub, ast.ClassDef)
    )
    return node.end_lineno - node.lineno + 1 - _docstring_lines(node) - classes


@pytest.mark.parametrize("package", sorted(LENGTH_CHECKED))
def test_no_function_is_longer_than_sixty_lines(package):
    long = []
    for path in LENGTH_CHECKED[package].rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if (lines := _code_lines(node)) > MAX_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {lines}")
    assert long == []
