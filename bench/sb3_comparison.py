"""The project's learner against Stable-Baselines3 PPO through the Gymnasium adapter, on
the same task with the same number of transitions, scored on the same held-out set. Prints
one ``name: value`` per line; the double pendulum's is also run by ``bench/scale.py
--compare``.

    python bench/sb3_comparison.py                       # double pendulum, REINFORCE's budget
    python bench/sb3_comparison.py --system quadrotor    # the quadrotor, PPO against PPO
    python bench/sb3_comparison.py --quick               # a tiny budget, to check it runs

Both run in this one process, serially; ``--workers N`` runs both on N cores instead: the
project's learner collects on N worker processes (its batches are the serial ones exactly,
so its l-bar does not change) and SB3 steps N copies of the environment in a
``SubprocVecEnv`` (each rollout of ``n_steps`` split over them; its environments' seeds
differ from the serial run's, so its l-bar does).

- ``double-pendulum``: the project's REINFORCE on the paper's 150 RBFs (as
  ``bench/double_pendulum.py``) with the config's defaults (500 epochs x 50 rollouts x 5
  steps = 125,000 transitions) against SB3's PPO with its default
  hyper-parameters (MLP 64x64, 10 epochs per update, Adam 3e-4, ``gamma=0.99``) except
  n_steps = 2500 and minibatches of 100 (so that its updates end at 125,000 steps).
- ``quadrotor``: the project's PPO for ``--epochs`` epochs (default 200 of 50 rollouts x
  25 steps, 250,000 transitions; the paper's budget is 2,500) against SB3's PPO with the
  *same* PPO settings (rollout of one epoch, minibatch, optimisation epochs, learning rate,
  gamma, GAE lambda, clip range, gradient clipping), the same policy form and the same
  start: the project's correction is its ``joint`` MLP (one 2 x 64 tanh network of (x, v),
  as SB3's default MlpPolicy on the observation; ``-o basis.mlp_structure=affine`` gives
  the paper's beta(x) + alpha(x) v), and SB3's action scale is the plant's input scale
  times the project's initial sigma, so that both explore with sigma = 1 input unit at the
  start: the same algorithm in two implementations.

SB3 acts on ``LinearizationEnv`` (action: the correction Delta u, scaled per input:
``--sb3-action-scale input`` as above, the quadrotor's default; ``ideal``, the double
pendulum's default, the 99th percentile of the ideal correction |u_ideal - u_nominal| on
the held-out set, which knows the true plant), for as many environment steps as the
project's learner logged transitions. SB3's held-out loss:
its deterministic policy's Delta u(x, v) applied through the nominal training diagram
(u = u_m + Delta u) for one step from each held-out (x, v), divided by the nominal
controller's loss, as ``normalised_loss`` is for the project's learner.
"""

import argparse
import functools
import time
from collections.abc import Sequence

import numpy as np
import torch
from reference_loop import ReferenceLoop

from fbl_drake.cli import add_config_options
from fbl_drake.experiments.config import (
    PAPER_RBF_BASIS,
    load_config,
    process_worker_overrides,
)
from fbl_drake.experiments.evaluation import Evaluator, heldout_requests
from fbl_drake.experiments.train_job import (
    build_problem,
    format_figures,
    make_learner,
)
from fbl_drake.experiments.worker_backends import build_worker
from fbl_drake.learning.learner import torch_threads
from fbl_drake.learning.rollout_requests import RolloutRequests

#: The project's learner on each system.
LEARNER = {"double-pendulum": "reinforce", "quadrotor": "ppo"}
QUICK = {
    "double-pendulum": [
        "learner.epochs=3",
        "learner.rollouts_per_epoch=10",
        "basis.num_functions=20",
    ],
    "quadrotor": ["learner.epochs=2", "learner.rollouts_per_epoch=4", "learner.minibatch_size=50"],
}
#: The bench's settings of the project's learner, before the user's ``-o`` overrides. The
#: double pendulum's REINFORCE runs on the paper's RBFs, as in bench/double_pendulum.py (on
#: the library's default polynomial basis its sigma = 3 noise makes a quarter of the
#: rollouts diverge: normalised 7.3); the quadrotor's PPO on the MLP of (x, v) that SB3's
#: MlpPolicy also is.
SETTINGS = {"double-pendulum": list(PAPER_RBF_BASIS), "quadrotor": ["basis.mlp_structure=joint"]}
#: SB3's action scale on each system (``--sb3-action-scale``).
SB3_SCALE = {"double-pendulum": "ideal", "quadrotor": "input"}
#: The quadrotor's default budget here (epochs of PPO; the paper's is 2,500).
QUADROTOR_EPOCHS = 200


def action_scale(problem, requests: RolloutRequests) -> np.ndarray:
    """Per input, the 99th percentile of the ideal correction |u_ideal - u_nominal| over
    ``requests``' first steps: an action of 1 then reaches what the correction must."""
    ideal, nominal = problem.make_controller("ideal"), problem.make_controller("nominal")
    gaps = [
        np.abs(ideal.CalcControl(x, v) - nominal.CalcControl(x, v))
        for x, v in zip(requests.x0, requests.v[:, 0], strict=True)
    ]
    return np.percentile(np.array(gaps), 99.0, axis=0)


def make_env(config, scale: np.ndarray, problem=None):
    """The adapter on ``problem``, or on ``config``'s problem built here (a SubprocVecEnv
    worker builds its own: pydrake objects do not pickle)."""
    from fbl_drake.envs import LinearizationEnv

    return LinearizationEnv(problem or build_problem(config), action_scale=scale)


def own_config(quick: bool, system: str, epochs: int | None, overrides, workers: int):
    """The project's learner's config: the bench's settings, the quick budget, ``epochs``,
    then the user's ``overrides`` and the worker processes."""
    extra = [f"system={system}", f"learner={LEARNER[system]}"] + SETTINGS[system]
    extra += (QUICK[system] + ["evaluation.num_samples=50"]) if quick else []
    if epochs is None and system == "quadrotor" and not quick:
        epochs = QUADROTOR_EPOCHS
    if epochs is not None:
        extra.append(f"learner.epochs={epochs}")
    return load_config(overrides=[*extra, *overrides, *process_worker_overrides(workers)])


def sb3_action_scale(config, problem, held: RolloutRequests, sb3_scale: str) -> np.ndarray:
    """SB3's action scale per input (``compare``'s ``sb3_scale``)."""
    if sb3_scale == "ideal":
        return action_scale(problem, held)
    if sb3_scale == "input":
        sigma = config.learner.sigma
        return sigma * np.asarray(problem.input_scale, dtype=float)
    raise ValueError(f"sb3_scale must be 'ideal' or 'input', got {sb3_scale!r}")


def sb3_settings(config, problem, quick: bool, system: str, workers: int) -> dict:
    """SB3 PPO's settings, ``n_steps`` per environment of ``workers``."""
    if quick:
        settings = {"n_steps": 50, "batch_size": 25, "n_epochs": 1, "gamma": 0.99}
    elif system == "quadrotor":  # the project's PPO settings, in SB3's names
        ppo = config.learner
        settings = {
            "n_steps": ppo.rollouts_per_epoch * problem.num_steps,
            "batch_size": ppo.minibatch_size,
            "n_epochs": ppo.optimisation_epochs,
            "learning_rate": ppo.learning_rate,
            "gamma": ppo.gamma,
            "gae_lambda": ppo.gae_lambda,
            "clip_range": ppo.clip_range,
            "ent_coef": ppo.entropy_coefficient,
            "max_grad_norm": ppo.max_grad_norm,
        }
    else:
        # n_steps 2500 (500 episodes) instead of 2048 so that PPO's rollouts end exactly
        # at the paper's 125,000 transitions; minibatches of 100 (25 per epoch).
        settings = {"n_steps": 2500, "batch_size": 100, "gamma": 0.99}
    if settings["n_steps"] % workers:
        raise ValueError(f"a rollout of {settings['n_steps']} steps does not split over {workers}")
    settings["n_steps"] //= workers  # per environment: the same rollout size in all
    return settings


def train_own(config, problem) -> tuple:
    """The project's learner trained on ``config``'s workers; returns it and its wall s."""
    with build_worker(config, problem) as worker:  # serial, or `workers` processes
        learner = make_learner(config, problem, worker)
        start = time.perf_counter()
        learner.learn()
        own_wall = time.perf_counter() - start
    return learner, own_wall


def train_sb3(config, problem, scale, settings: dict, workers: int, threads: int, steps: int):
    """SB3's PPO for ``steps`` environment steps on ``workers`` environments and torch's
    ``threads``; returns the model and its wall s."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import SubprocVecEnv

    if workers == 1:
        env = make_env(config, scale, problem)
    else:
        env = SubprocVecEnv(
            [functools.partial(make_env, config, scale)] * workers, start_method="forkserver"
        )
    model = PPO("MlpPolicy", env, seed=config.seed, device="cpu", **settings)
    # A logger that writes nowhere: SB3's default makes an empty /tmp/SB3-<date> folder.
    model.set_logger(Logger(folder=None, output_formats=[]))
    with torch_threads(threads):
        start = time.perf_counter()
        model.learn(total_timesteps=steps)
        sb3_wall = time.perf_counter() - start
    env.close()
    return model, sb3_wall


def sb3_heldout_loss(model, problem, held: RolloutRequests, scale, nominal: float) -> float:
    """SB3's deterministic Delta u(x, v) applied through the nominal training diagram for
    one step from each held-out (x, v), over the nominal's loss."""
    observations = np.concatenate([held.x0, held.v[:, 0]], axis=1).astype(np.float32)
    actions, _ = model.predict(observations, deterministic=True)
    delta_u = scale * np.clip(actions.astype(float), -1.0, 1.0)
    requests = RolloutRequests(held.x0, held.v, delta_u[:, None, :])
    sb3_batch = problem.make_worker("nominal").collect(None, requests)
    return float(np.mean(sb3_batch.loss)) / nominal


def compare(
    quick: bool = False,
    system: str = "double-pendulum",
    epochs: int | None = None,
    overrides: Sequence[str] = (),
    sb3_scale: str | None = None,
    workers: int = 1,
    sb3_torch_threads: int | None = None,
) -> dict[str, float]:
    """Train both, return the figures (``own_*``, ``sb3_*``). ``overrides`` (``KEY=VALUE``)
    change the config after the bench's own settings: on the quadrotor SB3 takes its PPO
    settings from it, so ``ppo.*`` overrides reach both. ``sb3_scale`` is SB3's action
    scale: ``ideal`` (per input, the 99th percentile of the ideal correction, which knows
    the true plant) or ``input`` (the plant's ``input_scale`` times the project's initial
    sigma, what the project's learner starts from); None: the system's ``SB3_SCALE``.
    ``workers``: cores for each (module docstring). ``sb3_torch_threads``: torch's threads
    during SB3's run (None: as the process has them, one per core, what SB3 gets by
    default; the project's learners update on one)."""
    sb3_scale = sb3_scale or SB3_SCALE[system]
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    import stable_baselines3  # noqa: F401  (missing: fail before the project's learner runs)

    config = own_config(quick, system, epochs, overrides, workers)
    problem = build_problem(config)
    evaluator = Evaluator(problem, config.evaluation)
    nominal = evaluator.mean_loss("nominal")
    held = heldout_requests(problem, config.evaluation)
    scale = sb3_action_scale(config, problem, held, sb3_scale)
    learner, own_wall = train_own(config, problem)
    transitions = sum(int(h["transitions"]) for h in learner.history)
    own_loss = evaluator.mean_loss("learned", learner.theta) / nominal
    settings = sb3_settings(config, problem, quick, system, workers)
    threads = torch.get_num_threads() if sb3_torch_threads is None else sb3_torch_threads
    model, sb3_wall = train_sb3(config, problem, scale, settings, workers, threads, transitions)
    sb3_steps = int(model.num_timesteps)
    sb3_loss = sb3_heldout_loss(model, problem, held, scale, nominal)
    return {
        "compare_system": system,
        "compare_learner": LEARNER[system],
        "compare_transitions": transitions,
        "compare_workers": workers,
        "sb3_torch_threads": threads,
        "own_basis": config.basis.kind
        + (f"_{config.basis.mlp_structure}" if config.basis.kind == "mlp" else ""),
        "sb3_action_scale_kind": sb3_scale,
        "sb3_action_scale": " ".join(f"{a:.3g}" for a in scale),
        "own_wall_s": own_wall,
        "own_transitions_per_s": transitions / own_wall,
        "own_normalised_loss": own_loss,
        "sb3_steps": sb3_steps,
        "sb3_wall_s": sb3_wall,
        "sb3_transitions_per_s": sb3_steps / sb3_wall,
        "sb3_normalised_loss": sb3_loss,
        "own_over_sb3_transitions_per_s": (transitions / own_wall) / (sb3_steps / sb3_wall),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", "--smoke", dest="quick", action="store_true", help="tiny budget")
    parser.add_argument("--system", choices=sorted(LEARNER), default="double-pendulum")
    parser.add_argument(
        "--epochs",
        type=int,
        help=f"the project's learner's epochs (quadrotor default {QUADROTOR_EPOCHS})",
    )
    parser.add_argument(
        "--sb3-action-scale",
        choices=("ideal", "input"),
        help="SB3's action scale per input: the 99th percentile of the ideal correction "
        "(knows the true plant; the double pendulum's default) or input_scale x the "
        "project's initial sigma (the quadrotor's default)",
    )
    parser.add_argument(
        "--sb3-torch-threads",
        type=int,
        metavar="N",
        help="torch's threads during SB3's run (default: as the process has them, one per "
        "core; the project's learners update on one)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="cores for each: the project's rollout processes and SB3's SubprocVecEnv "
        "environments (default 1: both serial)",
    )
    add_config_options(parser)
    args = parser.parse_args()
    reference_loop = ReferenceLoop().start()
    if args.config is not None:
        parser.error("--config is not supported here; use -o KEY=VALUE")
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.sb3_torch_threads is not None and args.sb3_torch_threads < 1:
        parser.error(f"--sb3-torch-threads must be >= 1, got {args.sb3_torch_threads}")
    figures = compare(
        args.quick,
        args.system,
        args.epochs,
        args.overrides,
        args.sb3_action_scale,
        args.workers,
        args.sb3_torch_threads,
    )
    for name, value in figures.items():
        print(format_figures({name: value}), flush=True)
    reference_loop.finish()


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
