"""The divergence stop: a run whose loss grows by orders of magnitude, or whose rollouts
mostly diverge, for several epochs stops with a message and keeps its checkpoint."""

import math
import subprocess
import sys

import pytest
import torch

from fbl_drake.cli import main
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem, make_learner
from fbl_drake.learning.checkpoint import load_checkpoint
from fbl_drake.learning.divergence_stop import DivergenceStop, LearningDiverged

#: REINFORCE's settings tuned on the 150 RBFs, on the double pendulum's degree-4
#: polynomials: the batch loss goes to 1e3-1e5 x the first epoch's.
DIVERGING = [
    "learner=reinforce",
    "basis=polynomial",
    "learner.learning_rate=0.01",
    "learner.sigma=3.0",
    "learner.sigma_final=3.0",
    "learner.rollouts_per_epoch=50",
    "learner.epochs=40",
]


def row(epoch, loss, diverged=0, rollouts=50):
    return {"epoch": epoch, "batch_loss": loss, "diverged": diverged, "rollouts": rollouts}


def test_a_loss_grown_by_the_factor_for_patience_epochs_stops():
    history = [row(1, 1.0), row(2, 150.0), row(3, 1e4), row(4, math.inf)]
    reason = DivergenceStop().reason(history)
    assert reason is not None
    assert "the last 3 epochs diverged" in reason
    assert "epoch 2: batch loss 150 x the first epoch's" in reason
    assert "epoch 4: batch loss inf x" in reason


def test_one_good_epoch_among_the_last_ones_keeps_the_run_going():
    stop = DivergenceStop()
    assert stop.reason([row(1, 1.0), row(2, 150.0), row(3, 50.0), row(4, 1e4)]) is None
    assert stop.reason([row(1, 1.0), row(2, 150.0), row(3, 1e4)]) is None  # too few epochs
    assert (
        DivergenceStop(enabled=False).reason([row(k, 1e6 if k > 1 else 1) for k in (1, 2, 3, 4, 5)])
        is None
    )


def test_mostly_diverged_rollouts_stop_even_when_the_loss_is_modest():
    history = [row(1, 1.0), row(2, 2.0, diverged=25), row(3, 2.0, diverged=30), row(4, 3, 40)]
    reason = DivergenceStop().reason(history)
    assert reason is not None and "epoch 3: 30 of 50 rollouts diverged" in reason
    assert DivergenceStop(diverged_share=0.9).reason(history) is None


@pytest.mark.parametrize(
    ("settings", "named"),
    [
        ({"loss_growth": 1.0}, "divergence_stop.loss_growth"),
        ({"loss_growth": math.nan}, "divergence_stop.loss_growth"),
        ({"diverged_share": 0.0}, "divergence_stop.diverged_share"),
        ({"diverged_share": 1.5}, "divergence_stop.diverged_share"),
        ({"patience": 0}, "divergence_stop.patience"),
        ({"enabled": "maybe"}, "enabled"),
    ],
)
def test_bad_settings_are_refused_by_name(settings, named):
    with pytest.raises(ValueError, match=named):
        DivergenceStop(**settings).validate()
    key, value = next(iter(settings.items()))
    with pytest.raises(ValueError, match=named):
        load_config(overrides=[f"divergence_stop.{key}={value}"])


def test_a_diverging_learner_stops_early_and_keeps_its_checkpoint(tmp_path):
    config = load_config(overrides=DIVERGING)
    learner = make_learner(config, build_problem(config))
    checkpoint = tmp_path / "checkpoint.pt"
    with pytest.raises(LearningDiverged, match="learner.learning_rate \\(now 0.01\\)") as stopped:
        learner.learn(checkpoint_path=checkpoint, checkpoint_every=10)
    assert learner.epoch < 10, "it spent its budget instead of stopping"
    assert f"keeps epoch {learner.epoch}" in str(stopped.value)
    saved = torch.load(checkpoint, weights_only=True)
    assert saved["epoch"] == learner.epoch  # written at the stop, not at the last multiple
    assert len(saved["history"]) == learner.epoch


def test_the_stop_can_be_switched_off():
    config = load_config(
        overrides=[*DIVERGING, "learner.epochs=6", "divergence_stop.enabled=false"]
    )
    learner = make_learner(config, build_problem(config))
    history = learner.learn()
    assert len(history) == 6
    assert DivergenceStop().reason(history) is not None  # it did diverge


def test_the_command_line_says_why_and_what_to_change(tmp_path, capsys):
    options = [item for override in DIVERGING for item in ("-o", override)]
    code = main(["train", "double-pendulum", "--output", str(tmp_path), *options])
    assert code == 3
    message = capsys.readouterr().err
    assert "diverged: reinforce stopped at epoch" in message
    assert "Lower learner.learning_rate" in message
    assert (tmp_path / "checkpoint.pt").exists()
    assert (tmp_path / "metrics.jsonl").read_text().count("\n") >= 4


def test_rollouts_diverging_from_the_first_epoch_stop_on_their_share():
    # Every rollout diverged at its first step: no finite batch loss to compare with.
    history = [row(k, math.inf, diverged=50) for k in (1, 2, 3, 4)]
    stop = DivergenceStop()
    assert stop.reason(history[:3]) is None  # the first epoch and `patience` after it
    reason = stop.reason(history)
    assert reason is not None and "the first epoch had no finite batch loss" in reason
    assert "epoch 4: 50 of 50 rollouts diverged" in reason
    assert stop.diverged_from_start(history)
    assert not stop.diverged_from_start([row(1, 1.0, diverged=10), *history[1:]])
    # Without a finite first loss a few diverged rollouts are no reason to stop.
    assert stop.reason([row(1, math.inf, 50), *(row(k, 5.0, 10) for k in (2, 3, 4))]) is None


#: Initial rates of 1e9 rad/s: every rollout diverges at its first step, whatever theta.
DIVERGING_FROM_THE_START = ["-o", "rate_limit=1e9", "--no-progress", "--no-render"]


@pytest.mark.parametrize("learner", ["reinforce", "ppo", "natural-gradient"])
def test_a_run_diverging_from_the_first_epoch_exits_3_naming_what_to_change(tmp_path, learner):
    output = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "fbl_drake", "train", "double-pendulum", "--learner", learner,
         "--epochs", "6", "--output", str(output), *DIVERGING_FROM_THE_START],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 3, result.stderr
    assert f"diverged: {learner} stopped at epoch 4" in result.stderr
    assert "50 of 50 rollouts diverged" in result.stderr
    assert "lower rate_limit" in result.stderr and "nominal_scale" in result.stderr
    assert (output / "checkpoint.pt").exists()


def test_least_squares_with_no_transition_exits_3_naming_what_to_change(tmp_path):
    output = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "fbl_drake", "train", "double-pendulum", "--epochs", "3",
         "-o", "learner.rollouts_per_round=20", "--output", str(output),
         *DIVERGING_FROM_THE_START],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 3, result.stderr
    assert "diverged: least-squares stopped at epoch 1" in result.stderr
    assert "0 transitions are stored (20 of 20 rollouts" in result.stderr
    assert "nothing to fit" in result.stderr and "lower rate_limit" in result.stderr
    assert load_checkpoint(output / "checkpoint.pt")["epoch"] == 1
