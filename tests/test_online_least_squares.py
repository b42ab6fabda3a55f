"""OnlineLeastSquares against LeastSquares' relabelling and the normal equations, its
acceptance of proposals, the coverage (rank, leverage, the sketch, the D-gain) against
RunningGram, BackgroundFit's thread, and DesignedMotion's predicted paths and choices."""

import threading
from concurrent.futures import Future

import numpy as np
import pytest

from fbl_drake.analysis import RunningGram
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.online_least_squares import OnlineLeastSquares, coverage_of
from fbl_drake.learning.recursive_least_squares import ridge_grid
from fbl_drake.learning.rollout_requests import step_within_ball
from fbl_drake.robot.background_fit import BackgroundFit
from fbl_drake.robot.designed_motion import DesignedMotion

PROBLEM_OVERRIDES = ["basis=rbf", "basis.num_functions=20"]
GRID = ridge_grid(1e-12, 1e2, 29)


@pytest.fixture(scope="module")
def transitions(problem):
    """Two small rounds of least squares on the double pendulum: its stored transitions."""
    learner = LeastSquares(problem, LeastSquaresConfig(rounds=2, rollouts_per_round=40))
    learner.learn()
    return learner, learner.stored_transitions()


def test_observed_transitions_are_relabelled_as_least_squares_does(problem, transitions):
    learner, stored = transitions
    online = OnlineLeastSquares(problem, update_every=50, holdout=10, grid=GRID)
    for x, u, x_next in zip(stored["x"], stored["u"], stored["x_next"], strict=True):
        online.observe(x, u, x_next)
    design, target = online.take_rows()
    a, expected_target = learner.relabel_transitions(stored["x"], stored["x_next"], stored["u"])
    np.testing.assert_allclose(design, problem.parameterization.design(stored["x"], a), atol=1e-10)
    np.testing.assert_allclose(target, expected_target, atol=1e-10)
    assert online.observed == len(stored["x"]) and online.update_due
    online.absorb(design, target)
    np.testing.assert_allclose(online.normal_equations.gram, design.T @ design, rtol=1e-12)
    assert online.take_rows()[0].shape == (0, design.shape[1])  # taken once


def test_a_proposal_is_taken_only_if_it_beats_the_law_in_use(problem, transitions):
    _, stored = transitions
    online = OnlineLeastSquares(problem, update_every=60, holdout=20, grid=GRID)
    for x, u, x_next in list(zip(stored["x"], stored["u"], stored["x_next"], strict=True))[:60]:
        online.observe(x, u, x_next)
    online.absorb(*online.take_rows())
    hold = online.take_holdout()
    assert not online.update_due and len(hold[0]) == 20
    fit, record = online.propose(*hold, online.theta)  # against the nominal law (zeros)
    assert record.accepted and fit is not None
    assert record.candidate_rms < record.current_rms and record.transitions == 60
    # Against a law that fits the held-out rows exactly (their own least squares), the
    # candidate, fitted without them, cannot win: the law in use is kept.
    design, target = hold
    exact = np.linalg.lstsq(design, target, rcond=None)[0].T.ravel()
    kept, record = online.propose(*hold, exact)
    assert kept is None and not record.accepted and record.current_rms < 1e-6
    assert [r.accepted for r in online.history] == [True, False]


def test_the_coverage_gives_running_grams_rank_and_leverage(problem, transitions):
    _, stored = transitions
    par = problem.parameterization
    x, v = stored["x"], np.random.default_rng(1).uniform(-1, 1, (len(stored["x"]), 2))
    running = RunningGram(par)
    running.add(x, v)
    coverage = coverage_of(par, running.gram, running.num_samples, np.random.default_rng(0))
    report = running.report()
    assert coverage.rank == report.rank
    assert coverage.min_eigenvalue == pytest.approx(report.min_range_eigenvalue, rel=1e-6)
    points_x, points_v = problem.state_box.sample(np.random.default_rng(2), 50), v[:50] * 2
    exact = running.leverage(points_x, points_v)
    design = par.design(points_x, points_v)
    z = design @ coverage.factor
    np.testing.assert_allclose(np.einsum("ij,ij->i", z, z), exact, rtol=1e-6)
    # The sketch's estimate: unbiased, relative standard deviation sqrt(2 / 128) = 0.125.
    ratio = coverage.leverage(points_x, points_v) / exact
    assert abs(np.median(ratio) - 1) < 0.1 and np.all((ratio > 0.4) & (ratio < 1.8))
    assert coverage.d_gain(design[:10]) == pytest.approx(running.d_gain(design[:10]), rel=1e-6)
    assert coverage.sketched_d_gain(design[:10]) == pytest.approx(
        coverage.d_gain(design[:10]), rel=0.25
    )
    assert coverage.figures()["visited_rank_deficit"] == par.num_design - report.rank


def test_the_background_fit_proposes_in_its_own_thread(problem, transitions):
    _, stored = transitions
    online = OnlineLeastSquares(problem, update_every=100, holdout=20, grid=GRID)
    fit = BackgroundFit(online, np.random.default_rng(0))
    threads = set()
    original = online.propose

    def propose(*args):
        threads.add(threading.current_thread().name)
        return original(*args)

    online.propose = propose
    try:
        for x, u, x_next in zip(stored["x"], stored["u"], stored["x_next"], strict=True):
            fit.observe(x, u, x_next)
        results = fit.wait()
    finally:
        fit.close()
    proposals = [r for r in results if r.record is not None]
    assert len(proposals) == len(stored["x"]) // 100 and proposals[0].record.accepted
    assert threads and all(name.startswith("fbl-online-fit") for name in threads)
    assert online.normal_equations.num_rows == len(stored["x"])
    taken = [r.theta for r in proposals if r.theta is not None]
    np.testing.assert_array_equal(fit.theta, taken[-1])  # the last proposal taken is in use
    assert fit.coverage is not None and fit.coverage.num_samples == (len(stored["x"]) // 100) * 100


def _arm_motion(chooser, **options):
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    low = np.asarray(problem.state_box.low)[:7]
    high = np.asarray(problem.state_box.high)[:7]
    motion = DesignedMotion(
        problem.reference, low, high, 0.5, np.random.default_rng(3), chooser, **options
    )
    return problem, motion


def test_the_designed_motion_predicts_its_candidates_paths_and_takes_the_chosen_one():
    asked = []

    def chooser(draw):
        candidates, paths = draw()
        asked.append((candidates, paths))
        future = Future()
        future.set_result((candidates, 1))
        return future

    problem, motion = _arm_motion(chooser, candidates=4, target_period=1.0)
    dt = problem.reference.dt
    centre = np.asarray(problem.factory.reference_centre)
    motion.desired(0.0, centre)  # the first segment: no choice yet, a random one
    assert motion.misses == 1 and len(asked) == 1
    _, duration, _, target = motion._segment
    candidates, paths = asked[0]
    for x, v in paths:  # the choice asked for starts where this segment ends
        np.testing.assert_allclose(x[0], np.r_[target, np.zeros(7)], atol=1e-12)
        assert x.shape[1] == 14 and len(x) == len(v) <= 48
    motion.desired(duration, target)  # the next segment: the chooser's index 1
    assert motion.choices == 1
    start_time, chosen_duration, start, chosen_target = motion._segment
    assert (chosen_target == candidates[1][0]).all() and chosen_duration == candidates[1][1]
    # The prediction is the path the motion's own desired outputs take.
    x, v = motion.predicted_path(start, chosen_target, chosen_duration)
    steps = np.unique(np.linspace(0, int(chosen_duration / dt) - 1, len(x)).astype(int))
    for row, k in list(enumerate(steps))[::7]:
        y_d, rate_d, accel_d = motion.desired(start_time + k * dt, start)
        np.testing.assert_allclose(x[row], np.r_[y_d, rate_d], atol=1e-9)
        # Plus a draw from V (radius 1), shortened to stay in V as the loop commands it.
        expected = step_within_ball(accel_d, motion._noise[row], 1.0)
        np.testing.assert_allclose(v[row], expected, atol=1e-9)
    # Random targets peak at 0.8 of X's rate range, sweeps at X's rate range.
    for index, ((_, _), (cx, _)) in enumerate(zip(candidates, paths, strict=True)):
        peak = np.abs(cx[:, 7:]).max()
        assert peak <= (0.5 if index % 2 else 0.4) + 1e-9
    sweep_rates = np.abs(paths[1][0][:, 7:]).max(axis=0)
    assert sweep_rates.min() > 0.3  # every joint of a sweep moves fast


def test_a_choice_not_ready_in_time_is_a_random_segment_counted_as_missed():
    futures = []

    def chooser(draw):
        futures.append(Future())  # never finished
        return futures[-1]

    problem, motion = _arm_motion(chooser, candidates=3, target_period=1.0)
    centre = np.asarray(problem.factory.reference_centre)
    motion.desired(0.0, centre)
    _, duration, _, target = motion._segment
    motion.desired(duration, target)
    assert motion.misses == 2 and motion.choices == 0 and futures[0].cancelled()


def test_the_designed_motion_asks_for_the_segment_after_a_way_back_into_x():
    asked = []

    def chooser(draw):
        candidates, paths = draw()
        asked.append(paths[0][0][0, :7])  # where the candidates start
        future = Future()
        future.set_result((candidates, 0))
        return future

    problem, motion = _arm_motion(chooser, candidates=2, target_period=1.0)
    centre = np.asarray(problem.factory.reference_centre)
    motion.desired(0.0, centre)
    y = centre + 0.8  # beyond X
    motion.recentre(0.5, y)
    start_time, duration, _, back = motion._segment
    np.testing.assert_allclose(asked[-1], back, atol=1e-12)  # asked from the way back's end
    motion.desired(start_time + duration, back)
    assert motion.choices == 1  # and taken when it ended


def test_a_replay_of_logged_transitions_gives_a_row_per_proposal(problem, transitions):
    from fbl_drake.learning.online_least_squares import replay

    _, stored = transitions
    online = OnlineLeastSquares(problem, update_every=50, holdout=10, grid=GRID)
    rows = replay(online, stored["x"], stored["u"], stored["x_next"], np.random.default_rng(0))
    assert len(rows) == len(stored["x"]) // 50
    assert [r["transitions"] for r in rows] == [50 * (i + 1) for i in range(len(rows))]
    assert rows[0]["accepted"] and rows[0]["candidate_rms"] < rows[0]["current_rms"]
    ranks = [r["visited_rank"] for r in rows]
    assert ranks == sorted(ranks) and ranks[-1] <= problem.parameterization.num_design
    # The law in use is the last one taken: its residual on the next held-out rows is the
    # next proposal's current_rms.
    taken = [i for i, r in enumerate(rows) if r["accepted"]]
    assert online.theta.any() and taken[0] == 0
