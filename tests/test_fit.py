"""``fbl_drake fit`` (least squares offline from logged transitions), ``record_transitions``
and ``LoadLearnedLaw``."""

import json

import numpy as np
import pytest
import torch

from fbl_drake.cli import main
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import load_run, run_training
from fbl_drake.robot.transition_log import read_transitions

RUN_SETTINGS = [
    "learner.rounds=2",
    "learner.rollouts_per_round=60",
    "basis.degree=2",
    "evaluation.num_samples=50",
    "tracking.duration=1.0",
    "record_transitions=true",
]


@pytest.fixture(scope="module")
def ls_run(tmp_path_factory):
    """A short least-squares run of the double pendulum that logged its transitions."""
    run = tmp_path_factory.mktemp("ls") / "run"
    run_training(load_config(None, RUN_SETTINGS), run, progress=False, render=False)
    return run


def _figures(text: str) -> dict[str, str]:
    return dict(line.split(": ", 1) for line in text.splitlines() if ": " in line)


def test_the_log_holds_the_transitions_learned_from(ls_run):
    _, _, learner = load_run(ls_run)
    stored = learner.stored_transitions()
    records = read_transitions(ls_run / "transitions")
    assert records["valid"].all() and len(records["x"]) == len(stored["x"]) == 600
    for name in ("x", "x_next", "u"):
        np.testing.assert_array_equal(records[name], stored[name])
    assert sorted(set(records["batch"])) == [0, 1] and set(records["step"]) == set(range(5))
    np.testing.assert_allclose(records["time"], 0.05 * records["step"])


def test_fit_of_a_runs_log_reproduces_its_theta(ls_run, tmp_path, capsys):
    assert main(["fit", str(ls_run), "--output", str(tmp_path / "fit")]) == 0
    figures = _figures(capsys.readouterr().out)
    _, _, learner = load_run(ls_run)
    _, _, fitted = load_run(tmp_path / "fit")
    assert figures["transitions"] == "600" and figures["heldout_split"] == "run"
    assert fitted.ridge == learner.ridge
    scale = np.max(np.abs(learner.theta))
    assert np.max(np.abs(fitted.theta - learner.theta)) <= 1e-9 * scale
    assert float(figures["normalised_loss"]) < 1.0
    config = (tmp_path / "fit" / "config.yaml").read_text()
    assert "learner: !LeastSquaresConfig" in config
    assert json.loads((tmp_path / "fit" / "fit.json").read_text())["ridge"] == learner.ridge


def test_fit_refits_the_same_data_with_another_basis(ls_run, tmp_path, capsys):
    from fbl_drake.experiments import LoadLearnedLaw

    out = tmp_path / "rbf"
    args = ["fit", str(ls_run / "transitions"), "--config", str(ls_run / "config.yaml")]
    assert main([*args, "--output", str(out), "-o", "basis=rbf"]) == 0
    figures = _figures(capsys.readouterr().out)
    assert figures["transitions"] == "600"
    assert "basis: !RbfConfig" in (out / "config.yaml").read_text()
    # A run folder like any other: evaluate and LoadLearnedLaw read it.
    assert main(["evaluate", str(out), "-o", "evaluation.num_samples=20"]) == 0
    assert "tracking_l2_learned" in capsys.readouterr().out
    law = LoadLearnedLaw(out)
    theta = torch.load(out / "checkpoint.pt", weights_only=True)["theta"].numpy()
    assert law.correction.parameterization.num_parameters == theta.size


def test_fit_without_a_log_or_into_a_run_fails_clearly(ls_run, tmp_path, capsys):
    assert main(["fit", str(tmp_path)]) == 2
    assert "holds no transition log" in capsys.readouterr().err
    assert main(["fit", str(ls_run), "--output", str(ls_run)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["fit", str(ls_run), "-o", "dt=0.02", "--output", str(tmp_path / "x")]) == 2
    assert "relabelling needs the system and dt" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_batch_logged_again_appends_nothing(ls_run, tmp_path):
    from fbl_drake.experiments.transition_recording import record_batch
    from fbl_drake.learning.rollout_batch import RolloutBatch

    rng = np.random.default_rng(0)
    batch = RolloutBatch.empty(3, 2, 4, 2)
    batch.x[:] = rng.normal(size=batch.x.shape)
    for name in ("v", "u_hat", "u", "loss"):
        getattr(batch, name)[:] = rng.normal(size=getattr(batch, name).shape)
    batch.valid[:] = True
    batch.valid[2, 1] = False
    meta = {"dt": 0.05}
    assert record_batch(tmp_path, batch, None, meta) == 5
    assert record_batch(tmp_path, batch, None, meta) == 0  # a resumed run's repeated epoch
    records = read_transitions(tmp_path)
    assert len(records["x"]) == 5
    np.testing.assert_array_equal(records["x_next"], batch.transitions()["x_next"])


def test_load_learned_law_is_the_runs_law(ls_run):
    from fbl_drake.experiments import LoadLearnedLaw

    _, problem, learner = load_run(ls_run)
    law = LoadLearnedLaw(ls_run)
    nominal = problem.make_controller("nominal")
    rng = np.random.default_rng(1)
    context = law.CreateDefaultContext()
    for _ in range(3):
        x, v = problem.state_box.sample(rng, 1)[0], rng.normal(size=2)
        correction = problem.parameterization.correction(learner.theta, x[None], v[None])[0]
        expected = nominal.CalcControl(x, v) + correction
        np.testing.assert_allclose(law.CalcInput(context, x, v), expected, rtol=1e-12, atol=1e-12)
        ideal = LoadLearnedLaw(ls_run, "ideal")
        np.testing.assert_allclose(
            ideal.CalcInput(ideal.CreateDefaultContext(), x, v),
            problem.make_controller("ideal").CalcControl(x, v),
        )
    assert LoadLearnedLaw(ls_run, "nominal").correction is None


def test_load_learned_law_refuses_what_is_not_a_run(ls_run, tmp_path):
    from fbl_drake.experiments import LoadLearnedLaw

    with pytest.raises(FileNotFoundError, match="is not a run folder: it has no config.yaml"):
        LoadLearnedLaw(tmp_path)
    with pytest.raises(FileNotFoundError, match="is not a run folder: it does not exist"):
        LoadLearnedLaw(tmp_path / "missing")
    with pytest.raises(ValueError, match="controller"):
        LoadLearnedLaw(ls_run, "best")
