"""Zero dynamics in tracking: an underactuated plant's internal states reported (names,
ranges) and kept within their bounds, the run stopped with a message naming the state,
its value, the bound and the time; the start state holds them at the centre of X; the
cart-pole trained and tracked end to end through the CLI."""

import json

import numpy as np
import pytest

from fbl_drake.cli import main
from fbl_drake.diagrams.internal_states import InternalStates
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import (
    build_tracking,
    start_state,
    track,
    track_all,
    tracking_figures,
    tracking_stops,
)
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.linearization.xi_map import LinearXiMap, XiMap
from fbl_drake.plants import CartPoleFactory, StateBox

#: A short budget: one round of least squares, a small held-out set, 4 s of tracking.
SHORT = [
    "learner.rounds=1",
    "learner.rollouts_per_round=200",
    "evaluation.num_samples=200",
    "tracking.duration=4.0",
]


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cart_pole") / "run"
    overrides = [item for o in SHORT for item in ("-o", o)]
    argv = ["train", "cart-pole", "--output", folder, "--no-progress", "--no-render", *overrides]
    assert main([str(a) for a in argv]) == 0
    return folder


def test_a_short_run_tracks_within_the_bounds_and_reports_the_internal_states(run_dir):
    figures = json.loads((run_dir / "evaluation.json").read_text(encoding="utf-8"))
    assert figures["normalised_loss"] < 1e-3  # held-out evaluation on (x, v) ran
    assert figures["tracking_rms_learned"] < 2 * figures["tracking_rms_ideal"]
    assert figures["tracking_rms_nominal"] > 5 * figures["tracking_rms_ideal"]
    for controller in ("ideal", "nominal", "learned"):
        assert figures[f"tracking_stopped_{controller}"] == 0
        for state in ("pole_q", "pole_w"):
            low = figures[f"internal_min_{state}_{controller}"]
            high = figures[f"internal_max_{state}_{controller}"]
            assert -1.5 < low < 0 < high < 1.5, (state, controller, low, high)
    assert "tracking_stopped_linear" not in figures  # its state is xi: no internal states
    assert not any(key.startswith("internal_") and "cart" in key for key in figures)


def test_the_ranges_are_those_of_the_logged_pole_states():
    config = load_config(overrides=["system=cart-pole", "tracking.duration=3.0"])
    problem = build_problem(config)
    result = track(problem, "ideal", None, config.tracking)
    assert result.internal_ranges.keys() == {"pole_q", "pole_w"}
    for name, index in (("pole_q", 1), ("pole_w", 3)):
        assert result.internal_ranges[name] == (result.x[:, index].min(), result.x[:, index].max())
    swing = result.internal_ranges["pole_q"]
    assert swing[1] - swing[0] > 0.2  # the reference swings the pole: it is not held
    figures = result.to_dict()
    assert figures["stopped"] is None and figures["internal_ranges"]["pole_q"] == list(swing)
    json.dumps(figures)


def test_a_tight_bound_stops_the_run_with_a_message_naming_the_state_and_bound():
    config = load_config(overrides=["system=cart-pole", "tracking.duration=5.0"])
    problem = build_problem(config)
    problem.factory = CartPoleFactory(angle_bound=0.1)  # the same plant, a tight bound
    result = track(problem, "ideal", None, config.tracking)
    stop = result.stop
    assert result.stopped and not result.diverged and result.rms_error == np.inf
    assert (stop.name, stop.index, stop.low, stop.high) == ("pole_q", 1, -0.1, 0.1)
    assert abs(stop.value) > 0.1 and 0 < stop.time < 5.0
    assert result.times[-1] <= stop.time + 1e-9  # nothing logged after the stop
    assert np.all(np.abs(result.x[:, 1]) <= 0.1)  # the samples before it were inside
    message = stop.message()
    assert "pole_q" in message and "[-0.1, 0.1]" in message and f"t = {stop.time:.4g} s" in message
    assert result.to_dict()["stop"]["name"] == "pole_q"
    results = {"ideal": result}
    assert tracking_figures(results)["tracking_stopped_ideal"] == 1.0
    assert tracking_stops(results) == [f"ideal stopped: {message}"]


def test_a_violent_reference_drives_the_pole_over_and_stops_every_controller():
    config = load_config(
        overrides=["system=cart-pole", "tracking.reference.frequency=4.0", "tracking.duration=6"]
    )
    results = track_all(build_problem(config), None, config.tracking, ("ideal", "nominal"))
    for name, result in results.items():
        assert result.stopped, name
        assert result.stop.name == "pole_q" and abs(result.stop.value) > np.pi / 2
    assert len(tracking_stops(results)) == 2


def test_the_cli_track_prints_the_stop_and_a_flag(run_dir, capsys):
    code, out = run_cli(["track", run_dir, "-o", "tracking.reference.frequency=4.0"], capsys)
    assert code == 0
    assert "tracking_stopped_learned: 1" in out and "tracking_rms_learned: inf" in out
    line = next(row for row in out.splitlines() if row.startswith("learned stopped:"))
    assert "internal state pole_q" in line and "left its bound [-1.571, 1.571] at t =" in line
    assert (run_dir / "figures" / "tracking_sinusoid.png").is_file()


def test_the_start_holds_the_internal_states_at_the_centre_of_x():
    config = load_config(overrides=["system=cart-pole"])
    problem = build_problem(config)
    problem.state_box = StateBox(low=(-1.0, 0.1, -1.0, 0.2), high=(1.0, 0.3, 1.0, 0.6))
    source = build_tracking(problem, "ideal", None, config.tracking).reference_source
    x0 = start_state(problem, source, 0.0)
    np.testing.assert_allclose(x0[[1, 3]], [0.2, 0.4])  # the pole: its part of the centre
    np.testing.assert_allclose(x0[[0, 2]], [0.0, 0.5 * 2.0])  # the cart: on y_d(0), y_d'(0)


class _Nonlinear(XiMap):
    """xi = (x0 + sin x0, x2 + x1 x2): a nonlinear xi that leaves x1 and x3 free."""

    num_states, num_xi = 4, 2

    def xi(self, x):
        x = np.asarray(x, float)
        return np.stack([x[..., 0] + np.sin(x[..., 0]), x[..., 2] * (1 + x[..., 1])], -1)


@pytest.mark.parametrize("xi_map", [LinearXiMap(np.eye(4)[[0, 2]]), _Nonlinear()])
def test_state_with_xi_holds_the_fixed_states_at_the_guess(xi_map):
    guess = np.array([0.3, 0.5, -0.2, 0.7])
    x = xi_map.state_with_xi(np.array([0.4, 0.6]), guess, fixed=(1, 3))
    np.testing.assert_allclose(xi_map.xi(x), [0.4, 0.6], atol=1e-10)
    assert (x[1], x[3]) == (0.5, 0.7)


def test_a_nonlinear_xi_with_more_free_states_than_entries_is_solved():
    x = _Nonlinear().state_with_xi(np.array([0.4, 0.6]), np.array([0.3, 0.5, -0.2, 0.7]))
    np.testing.assert_allclose(_Nonlinear().xi(x), [0.4, 0.6], atol=1e-10)


def test_a_linear_xi_with_free_states_starts_nearest_the_guess():
    xi_map = LinearXiMap(np.eye(4)[[0, 2]])
    x = xi_map.state_with_xi(np.array([0.4, 0.6]), np.array([9.0, 0.5, 9.0, 0.7]))
    np.testing.assert_allclose(x, [0.4, 0.5, 0.6, 0.7])


def test_internal_states_of_a_family_without_them_is_none_and_bad_bounds_are_named():
    from fbl_drake.plants import DoublePendulumFactory

    assert InternalStates.of(DoublePendulumFactory()) is None
    with pytest.raises(ValueError, match="pole_q's bound"):
        InternalStates((1,), ("pole_q",), ((0.5, -0.5),))
    with pytest.raises(ValueError, match="one name each"):
        InternalStates((1, 3), ("pole_q",))
