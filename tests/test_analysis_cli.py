"""``analyse gram|probe|optimum`` on a system and on a run folder; the visited (x, v) a run
saves; strict JSON, readable figures and clear errors."""

import contextlib
import io
import json
import shutil

import numpy as np
import pytest

from fbl_drake.analysis import VisitedTransitions
from fbl_drake.cli import main
from fbl_drake.learning.rollout_batch import RolloutBatch

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

SMALL = ["-o", "basis=rbf", "-o", "basis.num_functions=10", "--samples", "400"]
TINY_RUN = [
    "--no-render",
    "-o", "learner.rounds=2",
    "-o", "learner.rollouts_per_round=40",
    "-o", "evaluation.num_samples=40",
    "-o", "tracking.duration=0.5",
    "-o", "basis=rbf",
    "-o", "basis.num_functions=10",
]  # fmt: skip


def run_cli(*argv) -> tuple[int, str, str]:
    """``main(argv)`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def figures_of(stdout: str) -> dict[str, str]:
    pairs = (line.split(": ", 1) for line in stdout.splitlines() if ": " in line)
    return {name: value for name, value in pairs}


def strict_json(path):
    return json.loads(path.read_text(encoding="utf-8"), parse_constant=pytest.fail)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny least-squares run: 2 rounds of 40 rollouts of 5 steps."""
    output = tmp_path_factory.mktemp("analyse") / "run"
    code, _, stderr = run_cli(
        "train", "double-pendulum", "--output", output, "--no-progress", *TINY_RUN
    )
    assert code == 0, stderr
    return output


def test_gram_of_a_system_prints_writes_json_and_the_spectrum(tmp_path):
    code, out, err = run_cli(
        "analyse", "gram", "double-pendulum", "--output", tmp_path, *SMALL, "--bootstrap", "5"
    )
    assert code == 0, err
    figures = figures_of(out)
    assert figures["gram_dimension"] == "30" and int(figures["gram_rank"]) <= 30
    assert figures["gram_num_samples"] == "400" and figures["gram_bootstrap_resamples"] == "5"
    assert "G: " in out and "tolerance" in out
    document = strict_json(tmp_path / "gram.json")
    report = document["reports"]["G (x ~ X, v ~ V)"]
    assert report["rank"] == int(figures["gram_rank"]) and len(report["eigenvalues"]) == 30
    assert (tmp_path / "gram_spectrum.png").read_bytes().startswith(PNG_MAGIC)


def test_gram_weighted_names_dependencies_of_a_polynomial_basis(tmp_path):
    code, out, err = run_cli(
        "analyse", "gram", "double-pendulum", "--output", tmp_path, "--weighted",
        "-o", "basis=polynomial", "-o", "basis.degree=2", "-o", "basis.cos_degree=null",
        "--samples", "600", "--bootstrap", "0",
    )  # fmt: skip
    assert code == 0, err
    figures = figures_of(out)
    # 28 monomials of 6 features, two identities sin² + cos² = 1: 2 x 3 in G, 2 x 3 x 2 in W.
    assert (figures["gram_dimension"], figures["gram_rank"]) == ("84", "78")
    assert (figures["weighted_gram_dimension"], figures["weighted_gram_rank"]) == ("168", "156")
    assert "(sin joint2_q)^2 ~ +1.6" in out and "du2: (sin joint1_q)^2" in out


def test_optimum_and_probe_of_a_system(tmp_path):
    code, out, err = run_cli(
        "analyse", "optimum", "double-pendulum", "--output", tmp_path, *SMALL,
        "-o", "evaluation.num_samples=30",
    )  # fmt: skip
    assert code == 0, err
    figures = figures_of(out)
    assert float(figures["optimum_normalised_loss"]) < 1.0
    assert figures["nominal_normalised_loss"] == "1"
    assert np.load(tmp_path / "optimum_theta.npy").shape == (60,)
    assert strict_json(tmp_path / "optimum.json")["figures"]["optimum_dimension"] == 60

    code, out, err = run_cli(  # analyze: the alias
        "analyze", "probe", "double-pendulum", "--output", tmp_path, *SMALL,
        "--lines", "2", "--points", "7", "--slice-points", "5",
    )  # fmt: skip
    assert code == 0, err
    assert float(figures_of(out)["probe_continuous_max_relative_residual"]) < 1e-9
    document = strict_json(tmp_path / "probe_continuous.json")
    assert document["at"] == "initial" and len(document["lines"]) == 2
    for name in ("probe_continuous_lines.png", "probe_continuous_slice.png"):
        assert (tmp_path / name).read_bytes().startswith(PNG_MAGIC)


def test_run_folder_holds_the_visited_data_and_gram_reads_it(run_dir):
    visited = VisitedTransitions.load(run_dir / "visited.npz")
    assert len(visited) == visited.num_seen == 2 * 40 * 5  # no thinning below the capacity
    assert visited.num_epochs == 2 and visited.x.shape == (400, 4) and visited.v.shape == (400, 2)
    code, out, err = run_cli("analyse", "gram", run_dir, "--samples", "300", "--bootstrap", "4")
    assert code == 0, err
    figures = figures_of(out)
    assert figures["visited_gram_num_samples"] == "400" and figures["gram_num_samples"] == "300"
    assert "G (the run's visited x, v)" in out
    assert (run_dir / "analysis" / "gram_spectrum.png").read_bytes().startswith(PNG_MAGIC)


def test_probe_and_optimum_of_a_run_use_its_theta(run_dir):
    code, out, err = run_cli("analyse", "optimum", run_dir, "--samples", "300")
    assert code == 0, err
    figures = figures_of(out)
    assert "least_squares_gap_to_optimum" in figures and "least_squares_discrete_loss" in figures
    code, out, err = run_cli(
        "analyse", "probe", run_dir, "--loss", "discrete", "--rollouts", "10", "--lines", "1",
        "--points", "5", "--slice-points", "0", "--samples", "100",
    )  # fmt: skip
    assert code == 0, err
    assert "through theta = run" in out
    assert not (run_dir / "analysis" / "probe_discrete_slice.png").exists()


def test_clear_errors(run_dir, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(run_dir, bare)
    (bare / "visited.npz").unlink()
    code, _, err = run_cli("analyse", "gram", bare)
    assert code == 2 and "holds no visited.npz" in err
    code, _, err = run_cli("analyse", "gram", tmp_path / "nowhere")
    assert code == 2 and "neither a system" in err
    code, _, err = run_cli("analyse", "gram", run_dir, "--config", run_dir / "config.yaml")
    assert code == 2 and "brings its own config.yaml" in err
    (bare / "visited.npz").write_bytes(b"not a numpy file")
    code, _, err = run_cli("analyse", "gram", bare)
    assert code == 2 and "not a file of visited transitions" in err


def batch_of(x: np.ndarray) -> RolloutBatch:
    """A batch with one rollout whose steps are the rows of x (all valid)."""
    steps = len(x)
    return RolloutBatch(
        x=np.concatenate([x, x[-1:]])[None],
        v=x[None, :, :1],
        u_hat=np.zeros((1, steps, 1)),
        u=np.zeros((1, steps, 1)),
        loss=np.zeros((1, steps)),
        valid=np.ones((1, steps), bool),
        scored=np.ones((1, steps), bool),
        diverged=np.zeros(1, bool),
        regularized=np.zeros((1, steps), bool),
    )


def test_visited_transitions_thin_uniformly_and_resume_exactly(tmp_path):
    batches = [batch_of(np.arange(7 * e, 7 * e + 7, dtype=float)[:, None]) for e in range(6)]
    whole = VisitedTransitions(capacity=10)
    for batch in batches:
        whole.add(batch)
    # 42 transitions, kept while the index is a multiple of the stride, which doubles
    # while more than 10 would be kept: ceil(42 / 4) = 11 > 10, so it ends at 8.
    assert whole.num_seen == 42 and whole.stride == 8
    np.testing.assert_array_equal(whole.x[:, 0], [0, 8, 16, 24, 32, 40])
    # Interrupted after epoch 4 with the file saved after epoch 5: truncate, then resume.
    partial = VisitedTransitions(capacity=10)
    for batch in batches[:5]:
        partial.add(batch)
    partial.save(tmp_path / "visited.npz")
    resumed = VisitedTransitions.load(tmp_path / "visited.npz")
    resumed.truncate(4)
    for batch in batches[4:]:
        resumed.add(batch)
    np.testing.assert_array_equal(resumed.x, whole.x)
    assert resumed.num_seen == whole.num_seen and resumed.stride == whole.stride
    with pytest.raises(ValueError, match="num_epochs"):
        resumed.truncate(9)
    with pytest.raises(ValueError, match="capacity"):
        VisitedTransitions(capacity=0)
    with pytest.raises(FileNotFoundError):
        VisitedTransitions.load(tmp_path / "missing.npz")
