"""Convexity probes: exactly quadratic for linear bases, close for l-bar, honest for others."""

import numpy as np
import pytest
import torch

from fbl_drake.analysis import (
    continuous_loss,
    continuous_objective,
    discrete_objective,
    probe_convexity,
    sample_plant,
)
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.rollout_requests import RolloutRequests


@pytest.fixture(scope="module")
def pendulum():
    problem = build_problem(
        load_config(overrides=["basis=rbf", "basis.num_functions=12", "seed=4"])
    )
    return problem, sample_plant(problem, np.random.default_rng(2), 300)


class TanhCorrection(Parameterization):
    """A stand-in for a network: Delta u = W2 tanh(W1 [x, v] + b1), flat theta. It uses only
    the Parameterization interface the MLP implements (not the MLP itself)."""

    is_linear = False

    def __init__(self, num_states: int, num_inputs: int, width: int = 5):
        self.num_states, self.num_inputs, self.width = num_states, num_inputs, width
        self._shapes = [(width, num_states + num_inputs), (width,), (num_inputs, width)]
        self.num_parameters = sum(int(np.prod(s)) for s in self._shapes)

    def _unpack(self, theta):
        parts, start = [], 0
        for shape in self._shapes:
            size = int(np.prod(shape))
            parts.append(theta[start : start + size].reshape(shape))
            start += size
        return parts

    def initial_parameters(self) -> np.ndarray:
        return 0.5 * np.random.default_rng(0).standard_normal(self.num_parameters)

    def correction(self, theta, x, v):
        w1, b1, w2 = self._unpack(self.check_parameters(theta))
        return np.tanh(np.concatenate([x, v], axis=-1) @ w1.T + b1) @ w2.T

    def correction_torch(self, theta, x, v):
        w1, b1, w2 = self._unpack(theta)
        return torch.tanh(torch.cat([x, v], dim=-1) @ w1.T + b1) @ w2.T


def probe_from_start(parameterization, objective, samples, rng, **options):
    """:func:`probe_convexity` through the parameterization's initial theta, over the
    samples' (x, v)."""
    theta = parameterization.initial_parameters()
    return probe_convexity(parameterization, objective, theta, samples.x, samples.v, rng, **options)


def test_continuous_loss_of_a_linear_basis_is_exactly_quadratic(pendulum):
    problem, samples = pendulum
    p = problem.parameterization
    rng = np.random.default_rng(0)
    theta = 0.1 * rng.standard_normal(p.num_parameters)
    probe = probe_convexity(
        p, continuous_objective(p, samples), theta, samples.x, samples.v, rng, num_points=9
    )
    for line in probe.lines:
        assert line.relative_residual < 1e-10
        # Second differences are 2 c2 h², the same at every point, to round-off.
        h = line.steps[1] - line.steps[0]
        np.testing.assert_allclose(
            line.second_differences, 2 * line.coefficients[2] * h**2, rtol=1e-8
        )
        assert line.second_difference_spread < 1e-8 and line.convex
    assert probe.slice.relative_residual < 1e-10
    assert np.all(probe.slice.hessian_eigenvalues > 0) and probe.convex_on_probe
    # The centre is theta itself, and the ends move the correction by the radius (RMS).
    assert probe.lines[0].losses[4] == pytest.approx(continuous_loss(p, theta, samples))
    moved = p.correction(theta + probe.lines[0].direction, samples.x, samples.v) - p.correction(
        theta, samples.x, samples.v
    )
    assert np.sqrt(np.mean(moved**2)) == pytest.approx(1.0, rel=1e-12)
    assert "exactly quadratic to round-off" in probe.describe()


def test_discrete_loss_of_a_linear_basis_is_close_to_quadratic(pendulum):
    problem, samples = pendulum
    p = problem.parameterization
    rng = np.random.default_rng(1)
    requests = RolloutRequests.sample(rng, problem.state_box, 20, 1, problem.num_inputs)
    probe = probe_from_start(
        p,
        discrete_objective(problem, requests),
        samples,
        rng,
        num_lines=1,
        num_points=7,
        slice_points=3,
        loss_name="discrete",
    )
    residual = probe.lines[0].relative_residual
    assert 1e-12 < residual < 1e-2  # not exactly, but nearly quadratic
    assert probe.convex_on_probe
    assert set(probe.figures()) >= {"probe_discrete_max_relative_residual", "probe_discrete_convex"}


def test_probe_works_for_a_nonlinear_parameterization_and_says_what_it_sees(pendulum):
    problem, samples = pendulum
    net = TanhCorrection(problem.factory.num_states, problem.num_inputs)
    rng = np.random.default_rng(3)
    probe = probe_from_start(
        net,
        continuous_objective(net, samples),
        samples,
        rng,
        num_lines=2,
        num_points=9,
        slice_points=5,
        radius=20.0,
    )
    # A tanh layer saturates: far from quadratic along lines of this length.
    assert probe.max_relative_residual > 1e-3
    assert "exactly quadratic" not in probe.describe()
    moved = net.correction(
        net.initial_parameters() + probe.lines[0].direction, samples.x, samples.v
    )
    base = net.correction(net.initial_parameters(), samples.x, samples.v)
    assert np.sqrt(np.mean((moved - base) ** 2)) == pytest.approx(20.0, rel=0.05)


def test_a_concave_objective_is_reported_not_convex(pendulum):
    problem, samples = pendulum
    p = problem.parameterization

    def concave(theta):
        return -continuous_loss(p, theta, samples)

    probe = probe_from_start(
        p, concave, samples, np.random.default_rng(0), num_lines=1, num_points=5, slice_points=3
    )
    assert not probe.lines[0].convex and not probe.convex_on_probe
    assert probe.figures()["probe_continuous_convex"] == 0


def test_the_same_seed_gives_the_same_probe(pendulum):
    problem, samples = pendulum
    p = problem.parameterization
    objective = continuous_objective(p, samples)

    def run():
        return probe_from_start(
            p, objective, samples, np.random.default_rng(9), num_lines=2, num_points=5,
            slice_points=0,
        )  # fmt: skip

    first, second = run(), run()
    assert first.slice is None
    for a, b in zip(first.lines, second.lines, strict=True):
        np.testing.assert_array_equal(a.losses, b.losses)


@pytest.mark.parametrize(
    "options", [{"num_lines": 0}, {"num_points": 3}, {"slice_points": 2}, {"radius": 0.0}]
)
def test_bad_settings_get_a_clear_error(pendulum, options):
    problem, samples = pendulum
    p = problem.parameterization
    (option,) = options
    with pytest.raises(ValueError, match=option):  # the error names the option
        probe_from_start(
            p, continuous_objective(p, samples), samples, np.random.default_rng(0), **options
        )
    with pytest.raises(ValueError, match="theta"):
        probe_convexity(
            p, continuous_objective(p, samples), np.zeros(2), samples.x, samples.v,
            np.random.default_rng(0),
        )  # fmt: skip


def test_to_dict_holds_the_figures_lines_and_slice_as_plain_data(pendulum):
    problem, samples = pendulum
    p = problem.parameterization
    objective = continuous_objective(p, samples)
    args = (p, objective, p.initial_parameters(), samples.x, samples.v)
    rng = np.random.default_rng(0)
    probe = probe_convexity(*args, rng, num_lines=2, num_points=5, slice_points=3)
    data = probe.to_dict()
    assert data["loss"] == "continuous" and data["figures"] == probe.figures()
    assert [line["steps"] for line in data["lines"]] == [
        line.steps.tolist() for line in probe.lines
    ]
    assert data["lines"][1]["losses"] == probe.lines[1].losses.tolist()
    assert data["lines"][0]["fit"] == probe.lines[0].coefficients.tolist()
    assert data["slice"]["grid"] == probe.slice.a.tolist()
    assert data["slice"]["losses"] == probe.slice.losses.tolist()
    assert data["slice"]["relative_residual"] == probe.slice.relative_residual
    flat = probe_convexity(
        *args, np.random.default_rng(0), num_lines=1, num_points=5, slice_points=0
    )
    assert flat.to_dict()["slice"] is None
