"""``bench/floor.py`` in its quick mode: every system runs, prints each figure, and the
floor (the plant alone under the recorded held inputs) simulates the training diagram's
motion."""

import pytest
from script_helpers import bench_figures

SYSTEMS = ("double_pendulum", "quadrotor", "arm")
FIGURES = (
    "rollout_ms",
    "plant_ms",
    "rollout_over_plant",
    "floor_state_error",
    "no_correction_rollout_over_plant",
    "python_calls_per_rollout",
    "python_calls_between_holds",
)


@pytest.mark.slow  # three systems' problems built and a few rollouts timed (about 10 s)
def test_bench_floor_prints_every_figure_and_the_floor_repeats_the_motion(tmp_path):
    figures = bench_figures("floor.py", "--quick", cwd=tmp_path)
    f = {name: float(value) for name, value in figures.items()}
    names = {f"{system}_{figure}" for system in SYSTEMS for figure in FIGURES}
    assert names <= set(f), names - set(f)
    for system in SYSTEMS:
        assert f[f"{system}_rollout_ms"] > 0 and f[f"{system}_plant_ms"] > 0
        assert f[f"{system}_floor_state_error"] <= 1e-9
        assert f[f"{system}_python_calls_between_holds"] == 0


@pytest.mark.slow  # three systems' problems, every block duplicated in both forms (about 20 s)
def test_bench_block_costs_prints_every_block_of_both_forms(tmp_path):
    names = set(bench_figures("block_costs.py", "--quick", cwd=tmp_path))
    blocks = ("v_table", "w_table", "nominal_law", "loss")
    for system in SYSTEMS:
        assert {f"{system}_{form}_{b}_ms" for form in ("python", "drake") for b in blocks} <= names
        assert {f"{system}_python_correction_ms", f"{system}_leaf_ms"} <= names
