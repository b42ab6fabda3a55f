"""``bench/plants.py`` in its smoke mode: every part runs, prints each
figure its docstring names, and meets the targets at the test suite's reduced budgets."""

import pytest
from script_helpers import bench_figures

NAMES = {
    "pendulum_rms_learned", "pendulum_rms_ideal", "pendulum_user_lines",
    "acrobot_rms_learned", "acrobot_rms_ideal", "acrobot_rms_nominal",
    "cartpole_rms_learned", "cartpole_rms_ideal", "cartpole_rms_nominal",
    "arm_hand_rms_learned", "arm_hand_rms_nominal", "arm_hand_rms_ideal",
    "arm_hand_derivative_check_error",
}  # fmt: skip


@pytest.mark.slow  # three parts' training runs at reduced budgets (about two minutes)
def test_bench_plants_prints_every_figure_and_meets_the_targets(tmp_path):
    figures = bench_figures("plants.py", "--smoke", cwd=tmp_path, timeout=900)
    f = {name: float(value) for name, value in figures.items()}
    assert NAMES <= set(f), NAMES - set(f)
    assert f["pendulum_user_lines"] < 40
    assert f["pendulum_rms_learned"] <= 1.5 * f["pendulum_rms_ideal"]
    assert f["acrobot_rms_learned"] <= 2 * f["acrobot_rms_ideal"] < f["acrobot_rms_nominal"]
    assert f["cartpole_rms_learned"] <= 2 * f["cartpole_rms_ideal"] < f["cartpole_rms_nominal"]
    assert f["acrobot_internal_range"] < 1.5 and f["cartpole_internal_range"] < 1.5
    assert f["arm_hand_rms_learned"] <= 0.5 * f["arm_hand_rms_nominal"]
    assert f["arm_hand_derivative_check_error"] <= 1e-6
