"""Learning from a narrow distribution, as on a robot: the running Gram matrix's costs and
trust from coverage, on the arm in process. Prints one ``name: value`` per line.

    python bench/online.py           # 2,000 transitions, p = 1,968 (about a minute or two)
    python bench/online.py --quick   # a tiny budget (degree-1 basis), to check the script runs

Costs (one BLAS thread): ``eigvalsh_s`` of G (a report), ``cholesky_s`` the first D-gain
after a change of G (the factor of G + eps I and one candidate), ``d_gain_ms`` and
``e_score_ms`` per candidate of ``--k`` rows once psi is known, ``e_subspace_s`` the first
E-score after a change of G (its 80 eigenvectors and one candidate), ``leverage_us`` per
point (its design included), ``add_ms_per_transition`` (psi and the rank-k update of G).

Trust: least squares (one round of ``--transitions`` one-step rollouts, the library's
settings) on a narrow distribution, X shrunk to ``--width`` of its width around its centre
and V to radius ``--v-radius``; then the held-out mean one-step loss over X x V (the
evaluation set of the main job) of the nominal law, of the fitted law, and of the fitted
law blended toward the nominal by w(h) (``TrustedCorrection``, h the leverage under the
fit's Gram matrix at its chosen ridge), for several (h0, h1) in multiples of p / N; the
same over a held-out set of the narrow distribution (``narrow_``: where the data are).
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np

from fbl_drake.analysis import RunningGram
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import heldout_requests
from fbl_drake.experiments.train_job import build_problem, format_figures
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.recursive_least_squares import TrustedCorrection
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.plants import StateBox

#: (h0, h1) of the blend in multiples of p / N.
BLENDS = ((10.0, 100.0), (2.0, 20.0), (5.0, 50.0), (20.0, 200.0))


def emit(name: str, value) -> None:
    print(format_figures({name: value}), flush=True)


def best_of(f, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return min(times)


def narrow_box(box: StateBox, width: float) -> StateBox:
    low, high = np.asarray(box.low), np.asarray(box.high)
    centre, half = (low + high) / 2, width * (high - low) / 2
    return StateBox(tuple(centre - half), tuple(centre + half))


def cost_figures(running: RunningGram, problem, rng, k: int) -> None:
    """The running Gram matrix's costs at its current G."""
    p = problem.parameterization
    emit("dimension", running.num_design)
    emit("eigvalsh_s", best_of(lambda: np.linalg.eigvalsh(running.gram)))
    x = problem.state_box.sample(rng, k)
    v = problem.virtual_input_radius * rng.uniform(-1, 1, (k, p.num_outputs)) / 3
    design = p.design(x, v)
    gram, n = running.gram, running.num_samples

    def first(score: str) -> None:  # a fresh copy's first score: its factor or vectors
        getattr(RunningGram.from_gram(p, gram, n), score)(design)

    emit("cholesky_s", best_of(lambda: first("d_gain")))
    emit("d_gain_ms", 1e3 * best_of(lambda: running.d_gain(design), 10))
    emit("e_subspace_s", best_of(lambda: first("e_score"), 1))
    emit("e_score_ms", 1e3 * best_of(lambda: running.e_score(design), 10))
    xs = problem.state_box.sample(rng, 1000)
    vs = rng.uniform(-1, 1, (1000, p.num_outputs))
    emit("leverage_us", 1e6 * best_of(lambda: running.leverage(xs, vs)) / 1000)
    fresh = RunningGram(p)
    emit("add_ms_per_transition", 1e3 * best_of(lambda: fresh.add(xs[:300], vs[:300])) / 300)


def blended_loss(problem, worker, requests, theta, trusted) -> tuple[float, float]:
    """Mean held-out loss of u_m + w(h) Delta u, and the mean weight: the blend enters as
    the exploration noise (w(h) - 1) Delta u of the one step."""
    x0, v0 = requests.x0, requests.v[:, 0]
    weights = trusted.weights(x0, v0)
    delta = problem.parameterization.correction(theta, x0, v0)
    noise = ((weights - 1.0)[:, None] * delta)[:, None, :]
    blended = RolloutRequests(x0, requests.v, noise)
    return float(np.mean(worker.collect(theta, blended).loss)), float(np.mean(weights))


def trust_figures(config, args) -> None:
    problem = build_problem(config)
    narrow = build_problem(config)  # the same basis (its features standardised on X)
    narrow.state_box = narrow_box(problem.state_box, args.width)
    narrow.virtual_input_radius = args.v_radius
    ls_config = LeastSquaresConfig(rounds=1, rollouts_per_round=args.transitions, incremental=True)
    learner = LeastSquares(narrow, ls_config, seed=config.seed)
    learner.learn()
    equations = learner.normal_equations
    emit("transitions", equations.num_rows)
    emit("ridge", learner.ridge)
    coverage = RunningGram.from_gram(
        problem.parameterization, equations.gram, equations.num_rows, ridge=learner.ridge
    )
    figures = coverage.report()
    emit("narrow_gram_rank", figures.rank)
    emit("narrow_gram_condition_range", figures.range_condition_number)
    stored = {name: rows[:500] for name, rows in learner.stored_transitions().items()}
    a, _ = learner.relabel_transitions(stored["x"], stored["x_next"], stored["u"])
    own = coverage.leverage(stored["x"], a)
    emit("average_leverage_p_over_n", coverage.num_design / coverage.num_samples)
    emit("training_leverage_median", float(np.median(own)))
    nominal_worker, worker = problem.make_worker("nominal"), problem.make_worker("learned")
    # Over X x V (the main job's held-out set), and over the narrow distribution itself.
    for where, source in (("", problem), ("narrow_", narrow)):
        requests = heldout_requests(source, config.evaluation)
        nominal = float(np.mean(nominal_worker.collect(None, requests).loss))
        learned = float(np.mean(worker.collect(learner.theta, requests).loss))
        emit(f"{where}heldout_loss_nominal", nominal)
        emit(f"{where}heldout_loss_learned", learned)
        emit(f"{where}heldout_normalised_learned", learned / nominal)
        h = coverage.leverage(requests.x0, requests.v[:, 0])
        emit(f"{where}heldout_leverage_median", float(np.median(h)))
        emit(f"{where}heldout_leverage_min", float(np.min(h)))
        for low, high in BLENDS:
            trusted = TrustedCorrection(
                lambda x, v: problem.parameterization.correction(learner.theta, x, v),
                coverage,
                low,
                high,
            )
            loss, mean_weight = blended_loss(problem, worker, requests, learner.theta, trusted)
            name = f"blend_{low:g}_{high:g}"
            emit(f"{where}heldout_normalised_{name}", loss / nominal)
            emit(f"{where}mean_weight_{name}", mean_weight)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tiny budget (smoke test)")
    parser.add_argument("--transitions", type=int, default=2000)
    parser.add_argument("--width", type=float, default=0.2, help="share of X's width")
    parser.add_argument("--v-radius", type=float, default=1.0, help="radius of the narrow V")
    parser.add_argument("--k", type=int, default=40, help="rows of a candidate batch")
    parser.add_argument("-o", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    overrides = ["system=arm", "learner=least-squares"]
    if args.quick:
        overrides += ["basis.degree=1", "basis.num_state_samples=200", "evaluation.num_samples=50"]
        args.transitions = min(args.transitions, 200)
    config = load_config(None, overrides + args.overrides)
    problem = build_problem(config)
    rng = np.random.default_rng(0)
    running = RunningGram(problem.parameterization)
    x = problem.state_box.sample(rng, 3 * problem.parameterization.num_design)
    v = rng.uniform(-1, 1, (len(x), problem.num_outputs))
    running.add(x, v)
    cost_figures(running, problem, rng, args.k)
    trust_figures(config, args)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
