"""run_training's callback: it sees each epoch's metrics and can stop training."""

import json

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import METRICS_FILE, run_training


def test_a_callback_records_each_epoch_and_stops_the_run(tmp_path):
    config = load_config(
        overrides=[
            "learner.rounds=5",
            "learner.rollouts_per_round=20",
            "evaluation.num_samples=20",
            "tracking.duration=0.5",
            "basis.degree=1",
        ]
    )
    seen = []

    def stop_after_two(learner, metrics):
        seen.append((learner.epoch, metrics["normalised_batch_loss"]))
        return learner.epoch < 2  # False at epoch 2 stops there

    result = run_training(
        config, tmp_path / "run", progress=False, render=False, callback=stop_after_two
    )
    assert [epoch for epoch, _ in seen] == [1, 2]
    assert all(loss > 0 for _, loss in seen)
    lines = (tmp_path / "run" / METRICS_FILE).read_text(encoding="utf-8").splitlines()
    assert [json.loads(line)["epoch"] for line in lines] == [1, 2]
    assert (tmp_path / "run" / "visited.npz").is_file()  # saved at the stop
    assert result.transitions == 2 * 20 * config.num_steps
