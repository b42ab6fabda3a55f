"""Fixtures shared by the test modules.

``problem``: the learning problem of the default config with the module's
``PROBLEM_OVERRIDES`` (a list of ``-o`` overrides; none: the double pendulum's defaults),
built once per module.
"""

import pytest

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem


@pytest.fixture(scope="module")
def problem(request):
    overrides = list(getattr(request.module, "PROBLEM_OVERRIDES", ()))
    return build_problem(load_config(overrides=overrides))
