"""The value checks of fbl_drake.checks: accepted values come back converted, rejected
ones raise ValueError naming the setting, the expectation and the value."""

import math

import numpy as np
import pytest

from fbl_drake import checks


def test_accepted_values_come_back_converted():
    assert checks.positive("dt", 1) == 1.0 and isinstance(checks.positive("dt", 1), float)
    assert checks.non_negative("rate_limit", 0) == 0.0
    assert checks.finite("offset", -2.5) == -2.5
    assert checks.finite_number("level", 3) == 3.0 and isinstance(
        checks.finite_number("l", 3), float
    )
    assert checks.greater_than("joint_range", math.inf, 0) == math.inf
    assert checks.at_least("epochs", 3, 1) == 3
    assert checks.integer("num_steps", np.int64(4)) == 4
    assert checks.one_of("backend", "ray", ("serial", "ray")) == "ray"


@pytest.mark.parametrize(
    ("check", "value", "message"),
    [
        (checks.positive, 0.0, "dt must be a finite number > 0, got 0.0"),
        (checks.positive, math.nan, "dt must be a finite number > 0, got nan"),
        (checks.positive, True, "dt must be a finite number > 0, got True"),
        (checks.positive, "1", "dt must be a finite number > 0, got '1'"),
        (checks.non_negative, -1.0, "dt must be finite and >= 0, got -1.0"),
        (checks.finite_number, math.inf, "dt must be a finite number, got inf"),
        (checks.finite_number, "0.5", "dt must be a finite number, got '0.5'"),
        (checks.finite, math.inf, "dt must be finite, got inf"),
        (checks.integer, 0, "dt must be an integer >= 1, got 0"),
        (checks.integer, 2.0, "dt must be an integer >= 1, got 2.0"),
    ],
)
def test_rejected_values_name_the_setting_and_the_expectation(check, value, message):
    with pytest.raises(ValueError) as error:
        check("dt", value)
    assert str(error.value) == message


def test_bounds_units_and_choices():
    with pytest.raises(ValueError, match=r"^m1 must be > 0, got -1$"):
        checks.greater_than("m1", -1, 0)
    with pytest.raises(ValueError, match=r"^epochs must be >= 1, got 0$"):
        checks.at_least("epochs", 0, 1)
    with pytest.raises(ValueError, match=r"^period must be a finite number > 0 \(s\), got 0$"):
        checks.positive("period", 0, unit="s")
    with pytest.raises(ValueError, match=r"^backend 'gpu' unknown; expected one of \('serial',\)$"):
        checks.one_of("backend", "gpu", ["serial"])
