"""Cost of one PPO update and of one MLP correction call at the paper's quadrotor sizes
(50 rollouts x 25 steps = 1,250 transitions, 14 states, 4 inputs, 2 x 64 tanh), on
synthetic data: no plant is simulated. Prints one ``name: value`` per line, wall and CPU
times (``*_cpu_*``: this process's CPU time, the cost on an idle core of a shared machine).

    python bench/ppo_update.py            # 20 updates, 20,000 correction calls
    python bench/ppo_update.py --quick    # a few of each, to check the script runs
    python bench/ppo_update.py -o minibatch_size=625 -o optimisation_epochs=5
    python bench/ppo_update.py -o dtype=float32   # the policy's update in float32
"""

# ruff: noqa: E402
import os

# One BLAS thread unless set, as in training (bench/quadrotor.py): with OpenBLAS's default
# threads the batched numpy forward of the behaviour correction cost 20 ms of an update.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time
import timeit

import numpy as np
import torch
import yaml
from reference_loop import ReferenceLoop

from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.mlp_correction import MlpCorrection
from fbl_drake.experiments.train_job import format_figures
from fbl_drake.learning.ppo import ActorCritic, PPOConfig
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import sample_unit_ball

NUM_STATES, ANGLES, NUM_INPUTS = 14, (3, 4, 5), 4
ROLLOUTS, STEPS = 50, 25


def emit(name: str, value: float | int) -> None:
    print(format_figures({name: value}), flush=True)


def synthetic_batch(rng: np.random.Generator, sigma: float) -> RolloutBatch:
    """A batch of the paper's size; two rollouts diverge half-way."""
    R, N, n, q = ROLLOUTS, STEPS, NUM_STATES, NUM_INPUTS
    x = rng.uniform(-1.0, 1.0, (R, N + 1, n))
    u_hat = rng.standard_normal((R, N, q))
    u = u_hat + sigma * rng.standard_normal((R, N, q))
    loss = rng.exponential(0.1, (R, N))
    valid = np.ones((R, N), bool)
    scored = valid.copy()
    diverged = np.zeros(R, bool)
    for r in (3, 17):
        diverged[r], valid[r, N // 2 :], scored[r, N // 2 + 1 :] = True, False, False
        loss[r, N // 2] = 100.0
    return RolloutBatch(
        x=x,
        v=sample_unit_ball(rng, (R, N), q),
        u_hat=u_hat,
        u=u,
        loss=loss,
        valid=valid,
        scored=scored,
        diverged=diverged,
        regularized=np.zeros((R, N), bool),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few repetitions only")
    parser.add_argument(
        "-o",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a PPOConfig setting (e.g. -o minibatch_size=625)",
    )
    args = parser.parse_args()
    reference_loop = ReferenceLoop(emit=emit).start()
    settings = {}
    for item in args.overrides:
        key, _, value = item.partition("=")
        settings[key] = yaml.safe_load(value)
    config = PPOConfig(**settings)
    updates, calls = (3, 500) if args.quick else (20, 20000)

    rng = np.random.default_rng(0)
    features = AngleFeatures(NUM_STATES, ANGLES, rng.uniform(-1.0, 1.0, (4096, NUM_STATES)))
    correction = MlpCorrection(features, NUM_INPUTS, (64, 64), rng)
    theta = correction.initial_parameters()
    actor_critic = ActorCritic(correction, theta, features, config, rng)
    batch = synthetic_batch(rng, config.sigma)

    # Wall time and this process's CPU time: on a shared machine the CPU time is what an
    # update costs on an idle core (the update runs on one torch thread).
    wall, cpu = [], []
    for _ in range(updates + 1):
        start, start_cpu = time.perf_counter(), time.process_time()
        theta_new, metrics = actor_critic.update(batch, theta, theta, config.sigma, rng)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    wall, cpu = wall[1:], cpu[1:]  # the first warms up
    emit("ppo_update.transitions", int(batch.scored.sum()))
    emit("ppo_update.optimiser_steps", int(metrics["optimiser_steps"]))
    emit("ppo_update.ms_median", 1e3 * float(np.median(wall)))
    emit("ppo_update.ms_min", 1e3 * float(np.min(wall)))
    emit("ppo_update.cpu_ms_median", 1e3 * float(np.median(cpu)))
    emit("ppo_update.paper_budget_update_cpu_s", 2500 * float(np.median(cpu)))

    x, v = rng.uniform(-1.0, 1.0, NUM_STATES), sample_unit_ball(rng, (), NUM_INPUTS)
    x_t, v_t, theta_t = torch.from_numpy(x), torch.from_numpy(v), torch.from_numpy(theta)
    scope = {"c": correction, "theta": theta, "x": x, "v": v, "torch": torch}
    scope.update({"theta_t": theta_t, "x_t": x_t, "v_t": v_t})
    number = max(calls // 10, 1)
    for name, statement in (
        ("mlp_correction.numpy_us_per_call", "c.correction(theta, x, v)"),
        (
            "mlp_correction.torch_us_per_call",
            "with torch.no_grad(): c.correction_torch(theta_t, x_t, v_t)",
        ),
    ):
        for suffix, timer in (("", time.perf_counter), ("_cpu", time.process_time)):
            runs = timeit.repeat(statement, timer=timer, globals=scope, number=number, repeat=10)
            emit(name.replace("_us_", f"{suffix}_us_"), 1e6 * min(runs) / number)
    reference_loop.finish()


if __name__ == "__main__":
    main()
