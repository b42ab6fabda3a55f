"""Every module, public class and public function of fbl_drake has a docstring (as
python-control's test_docstrings checks for its own)."""

import dataclasses
import importlib
import inspect
import pkgutil
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"

#: Modules that need an optional extra; checked when it is installed.
OPTIONAL = {"fbl_drake.envs": "gymnasium", "fbl_drake.learning.ray_worker": "ray"}


def public_modules() -> list[str]:
    """Every package listed in pyproject.toml and the modules in it (some packages live
    outside fbl_drake/, mapped by ``package-dir``, so walking fbl_drake/ misses them)."""
    packages = tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))["tool"]["setuptools"][
        "packages"
    ]
    names = set(packages)
    for package in packages:
        path = importlib.import_module(package).__path__
        for info in pkgutil.iter_modules(path, f"{package}."):
            if not info.ispkg and not info.name.endswith("__main__"):
                names.add(info.name)
    return sorted(names)


def has_docstring(obj) -> bool:
    doc = obj.__doc__  # not inspect.getdoc: a class must not borrow its base's
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        # A dataclass without a docstring gets its signature as __doc__.
        if doc and doc.startswith(f"{obj.__name__}("):
            return False
    return bool(doc and doc.strip())


def test_every_public_module_class_and_function_has_a_docstring():
    missing = []
    for name in public_modules():
        extra = next((e for m, e in OPTIONAL.items() if name.startswith(m)), None)
        if extra is not None and importlib.util.find_spec(extra) is None:
            continue
        module = importlib.import_module(name)
        if not has_docstring(module):
            missing.append(f"module {name}")
        for attr, obj in vars(module).items():
            if attr.startswith("_") or getattr(obj, "__module__", None) != name:
                continue
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and not has_docstring(obj):
                missing.append(f"{name}.{attr}")
    assert not missing, "no docstring: " + ", ".join(missing)


def test_the_walk_sees_the_layers():
    names = public_modules()
    for layer in (
        "systems",
        "linearization",
        "bases",
        "plants",
        "diagrams",
        "learning",
        "analysis",
    ):
        assert any(n.startswith(f"fbl_drake.{layer}.") for n in names), layer
    assert "fbl_drake.analysis.persistency_of_excitation" in names
    assert "fbl_drake.experiments.animation" in names
