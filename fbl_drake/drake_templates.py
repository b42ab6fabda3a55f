"""Instantiating pydrake templates without pydrake's stack inspection.

pydrake's templates (``TemplateSystem``, ``TemplateClass``) find the module that holds an
instantiation's helpers with ``inspect.stack()``. That reads the source line of every frame
on the stack, and ``inspect.getmodule`` scans ``sys.modules`` once per frame
(python/cpython#92041): with torch and sympy loaded, 0.2-0.6 s per instantiation on the
2-core machine, more than a second of every process's import for the quadrotor plant and
the multibody controller. :func:`InstantiateTemplate` asks for instantiations while that
lookup reads the frame directly, which names the same module (the frame ``frame`` levels
above the lookup, as ``inspect.stack()[frame][0]`` is), and restores pydrake's function
after. Where a pydrake release has no such function, it simply instantiates.
"""

import contextlib
import inspect
import sys
from collections.abc import Iterator, Sequence
from types import ModuleType

from pydrake.common import cpp_template
from pydrake.systems import scalar_conversion

__all__ = ["InstantiateTemplate"]

_LOOKUP = "_get_module_from_stack"


def _module_of_frame(frame: int = 2) -> ModuleType | None:
    """The module of the frame ``frame`` levels up (0: this function's own frame), as
    ``inspect.getmodule(inspect.stack()[frame][0])`` finds it, without reading every frame."""
    return inspect.getmodule(sys._getframe(frame))


@contextlib.contextmanager
def _frame_lookup() -> Iterator[None]:
    modules = [m for m in (cpp_template, scalar_conversion) if hasattr(m, _LOOKUP)]
    saved = [getattr(m, _LOOKUP) for m in modules]
    for module in modules:
        setattr(module, _LOOKUP, _module_of_frame)
    try:
        yield
    finally:
        for module, lookup in zip(modules, saved, strict=True):
            setattr(module, _LOOKUP, lookup)


def InstantiateTemplate(template, params: Sequence) -> list:
    """``[template[p] for p in params]``, without pydrake's ``inspect.stack()`` lookups.

    Args:
        template: a pydrake template (``TemplateSystem``, ``TemplateClass``).
        params: the parameters to instantiate (``None`` for the default).

    Returns:
        The instantiations, in the order of ``params``.
    """
    with _frame_lookup():
        return [template[param] for param in params]
