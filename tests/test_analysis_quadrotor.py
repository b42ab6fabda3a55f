"""Each analysis tool on the quadrotor (14 states, its linearization derived from the plant,
a polynomial basis on 11 features) with a small budget: degree 2 instead of the family's 3."""

import contextlib
import dataclasses
import io
import json

import numpy as np
import pytest

from fbl_drake.cli import main
from fbl_drake.experiments.analysis_job import (
    analyse_gram,
    analyse_optimum,
    analyse_probe,
    load_target,
)
from fbl_drake.plants.quadrotor_plant import STATE_NAMES

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ANGLES = ("pitch", "roll", "yaw")
#: sin and cos of the 3 angles, thrust, its rate and the 3 angular rates.
NUM_FEATURES = 11
#: Monomials of degree <= 2 in 11 features; the design is (phi, phi v1, ..., phi v4).
NUM_FUNCTIONS, NUM_ENTRIES = 78, 5 * 78


@pytest.fixture(scope="module")
def quadrotor(tmp_path_factory):
    """The analysis target of ``analyse ... quadrotor -o basis.degree=2`` (built once)."""
    return load_target(
        "quadrotor",
        overrides=("basis.degree=2", "evaluation.num_samples=20"),
        output=tmp_path_factory.mktemp("quadrotor"),
    )


def run(analysis, target, tmp_path, **options) -> tuple[dict, str]:
    """An analysis written into ``tmp_path``: its JSON document and what it printed."""
    printed: list[str] = []
    document = analysis(dataclasses.replace(target, output=tmp_path), log=printed.append, **options)
    return document, "\n".join(printed)


def strict(path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"), parse_constant=pytest.fail)


def test_the_target_is_the_quadrotor_named_state_by_state(quadrotor):
    assert quadrotor.problem.factory.num_states == 14 and quadrotor.problem.num_inputs == 4
    assert quadrotor.state_names == list(STATE_NAMES)
    assert quadrotor.problem.parameterization.features.num_features == NUM_FEATURES
    assert quadrotor.problem.parameterization.num_design == NUM_ENTRIES


def test_gram_counts_and_names_the_identities_of_the_angles(quadrotor, tmp_path):
    document, printed = run(
        analyse_gram, quadrotor, tmp_path, num_samples=1000, num_bootstrap=0, weighted=True
    )
    figures = document["figures"]
    # sin² + cos² = 1 for each of the 3 angles, in each of the 5 design blocks: 15 flat
    # directions of G; W repeats them for each of the 4 inputs.
    assert (figures["gram_dimension"], figures["gram_rank"]) == (NUM_ENTRIES, NUM_ENTRIES - 15)
    assert figures["weighted_gram_dimension"] == 4 * NUM_ENTRIES
    assert figures["weighted_gram_rank"] == 4 * NUM_ENTRIES - 60
    assert figures["gram_dependent_functions"] == 15
    report = document["reports"]["G (x ~ X, v ~ V)"]
    pivots = {d["pivot"] for d in report["dependencies"]}
    assert pivots == {
        f"(sin {a})^2{block}" for a in ANGLES for block in ["", " * v1", " * v2", " * v3", " * v4"]
    }
    assert "du1: (sin pitch)^2" in printed and "x[" not in printed
    written = strict(tmp_path / "gram.json")["figures"]
    assert written["gram_rank"] == NUM_ENTRIES - 15 and written["gram_condition"] is None  # inf
    assert (tmp_path / "gram_spectrum.png").read_bytes().startswith(PNG_MAGIC)


def test_probe_finds_the_continuous_loss_quadratic_and_the_discrete_one_near_it(
    quadrotor, tmp_path
):
    document, _ = run(
        analyse_probe, quadrotor, tmp_path, num_lines=2, num_points=5, slice_points=3,
        num_samples=300,
    )  # fmt: skip
    assert document["figures"]["probe_continuous_max_relative_residual"] < 1e-9
    assert document["figures"]["probe_continuous_convex"] == 1
    document, _ = run(
        analyse_probe, quadrotor, tmp_path, loss="discrete", num_lines=1, num_points=5,
        slice_points=0, num_samples=50, num_rollouts=10,
    )  # fmt: skip
    # A step of the real plant under the held input: close to quadratic, not exactly.
    residual = document["figures"]["probe_discrete_max_relative_residual"]
    assert 0 < residual < 1e-3
    for name in ("continuous_lines", "continuous_slice", "discrete_lines"):
        assert (tmp_path / f"probe_{name}.png").read_bytes().startswith(PNG_MAGIC)


def test_optimum_beats_the_nominal_controller_on_p_and_on_the_sampled_loop(quadrotor, tmp_path):
    document, printed = run(
        analyse_optimum, quadrotor, tmp_path, num_samples=1500, num_heldout=1000
    )
    figures = document["figures"]
    assert figures["optimum_dimension"] == 4 * NUM_ENTRIES
    assert figures["optimum_samples"] == 1500
    # Degree 2 leaves about 6 % of L(0) on P (on 5,000 held-out samples: 0.09 fitted on
    # 1,500, 0.057 on 6,000): far below the nominal controller, above the ideal one.
    assert figures["optimum_continuous_normalised_loss"] < 0.2
    assert figures["nominal_normalised_loss"] == 1
    assert figures["ideal_normalised_loss"] < figures["optimum_normalised_loss"] < 0.2
    assert "optimum of P" in printed
    assert np.load(tmp_path / "optimum_theta.npy").shape == (4 * NUM_ENTRIES,)


@pytest.mark.slow  # a training run and three problem builds: ~10 s (what is quadrotor-specific
# here, the tools on 14 states and 4 inputs, the tests above check)
def test_gram_and_optimum_of_a_quadrotor_run_folder(tmp_path):
    """``train quadrotor`` (2 rounds of 20 rollouts of 25 steps), then ``analyze`` (the
    alias) ``gram`` and ``optimum`` of its folder: its visited data and its theta."""
    run_dir = tmp_path / "run"
    small = ["-o", "basis.degree=2", "-o", "evaluation.num_samples=20"]
    train = [
        "train", "quadrotor", "--output", run_dir, "--no-progress", "--no-render", *small,
        "-o", "learner.rounds=2", "-o", "learner.rollouts_per_round=20",
        "-o", "tracking.duration=0.5",
    ]  # fmt: skip
    for argv in (
        train,
        ["analyze", "gram", run_dir, "--samples", "500", "--bootstrap", "0"],
        ["analyze", "optimum", run_dir, "--samples", "1500"],
    ):
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            assert main([str(a) for a in argv]) == 0, err.getvalue()
    gram = strict(run_dir / "analysis" / "gram.json")
    visited = gram["reports"]["G (the run's visited x, v)"]
    # Every transition of the run (2 x 20 x 25), and the same 15 identities as under X x V.
    assert (visited["num_samples"], visited["rank"]) == (1000, NUM_ENTRIES - 15)
    optimum = strict(run_dir / "analysis" / "optimum.json")["figures"]
    assert optimum["least_squares_gap_to_optimum"] > 0
    assert optimum["least_squares_normalised_loss"] < 1  # the learner improved on nominal
