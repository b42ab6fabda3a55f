"""Fixtures shared by the test modules.

``problem``: the learning problem of the default config with the module's
``PROBLEM_OVERRIDES`` (a list of ``-o`` overrides; none: the double pendulum's defaults),
built once per module. ``factory``: the double pendulum's plant family and ``reference``:
its reference model, two double integrators at dt = 0.05 (a module may define its own). ``interrupt_round_two``: least squares' second update raises
KeyboardInterrupt (as Ctrl-C in round two); calling it restores the update.
"""

import pytest

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.linearization import ReferenceModel
from fbl_drake.plants import DoublePendulumFactory


@pytest.fixture(scope="module")
def problem(request):
    overrides = list(getattr(request.module, "PROBLEM_OVERRIDES", ()))
    return build_problem(load_config(overrides=overrides))


@pytest.fixture(scope="module")
def factory() -> DoublePendulumFactory:
    return DoublePendulumFactory()


@pytest.fixture(scope="module")
def reference() -> ReferenceModel:
    return ReferenceModel((2, 2), 0.05)


@pytest.fixture
def interrupt_round_two(monkeypatch):
    from fbl_drake.learning.least_squares import LeastSquares

    update = LeastSquares.update
    calls = []

    def interrupted_in_round_two(self, batch):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return update(self, batch)

    monkeypatch.setattr(LeastSquares, "update", interrupted_in_round_two)
    return lambda: monkeypatch.setattr(LeastSquares, "update", update)
