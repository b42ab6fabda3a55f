"""The project's REINFORCE against Stable-Baselines3 PPO through the Gymnasium adapter, on
the same task (the double pendulum, the paper's 5-step rollouts) with the same number of
transitions, scored on the same held-out set. Prints one ``name: value`` per line; also
run by ``bench/scale.py --compare``.

    python bench/sb3_comparison.py            # the paper's REINFORCE budget (125,000 steps)
    python bench/sb3_comparison.py --quick    # a tiny budget, to check the script runs

Both run in this one process, serially. The project's learner: its REINFORCE with the
config's defaults (500 epochs x 50 rollouts x 5 steps). SB3: PPO with its default
hyper-parameters (MLP 64x64, 10 epochs per update, Adam 3e-4, ``gamma=0.99``) except
n_steps = 2500 and minibatches of 100 (so that its updates end at 125,000 steps), on ``LinearizationEnv`` (action: the correction Delta u, scaled by
``ACTION_SCALE``), for as many environment steps as REINFORCE logged transitions. SB3's
held-out loss: its deterministic policy's Delta u(x, v) applied through the nominal
training diagram (u = u_m + Delta u) for one step from each held-out (x, v), divided by the
nominal controller's loss, as ``normalised_loss`` is for the project's learner.
"""

import argparse
import time

import numpy as np

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import Evaluator, heldout_requests
from fbl_drake.experiments.train_job import build_problem, format_figures, make_learner
from fbl_drake.learning.rollout_requests import RolloutRequests

#: Input units of an action of 1: the ideal correction's 99th percentile on the held-out
#: set is (23.6, 8.6) N m for the double pendulum at half its masses and lengths.
ACTION_SCALE = 30.0
QUICK = [
    "reinforce.epochs=3",
    "reinforce.rollouts_per_epoch=10",
    "evaluation.num_samples=50",
    "basis.num_functions=20",
]


def compare(quick: bool = False) -> dict[str, float]:
    """Train both, return the figures (``own_*``, ``sb3_*``)."""
    from stable_baselines3 import PPO

    from fbl_drake.envs import LinearizationEnv

    config = load_config(overrides=(QUICK if quick else []) + ["learner=reinforce"])
    problem = build_problem(config)
    evaluator = Evaluator(problem, config.evaluation)
    nominal = evaluator.mean_loss("nominal")

    learner = make_learner(config, problem)
    start = time.perf_counter()
    learner.learn()
    own_wall = time.perf_counter() - start
    transitions = sum(int(h["transitions"]) for h in learner.history)
    own_loss = evaluator.mean_loss("learned", learner.theta) / nominal

    env = LinearizationEnv(problem, action_scale=ACTION_SCALE)
    # n_steps 2500 (500 episodes) instead of 2048 so that PPO's rollouts end exactly at
    # the paper's 125,000 transitions; minibatches of 100 (25 per epoch).
    settings = {"n_steps": 50, "batch_size": 25, "n_epochs": 1} if quick else {}
    if not quick:
        settings = {"n_steps": 2500, "batch_size": 100}
    model = PPO("MlpPolicy", env, seed=config.seed, device="cpu", gamma=0.99, **settings)
    start = time.perf_counter()
    model.learn(total_timesteps=transitions)
    sb3_wall = time.perf_counter() - start
    sb3_steps = int(model.num_timesteps)

    held = heldout_requests(problem, config.evaluation)
    observations = np.concatenate([held.x0, held.v[:, 0]], axis=1).astype(np.float32)
    actions, _ = model.predict(observations, deterministic=True)
    delta_u = ACTION_SCALE * np.clip(actions.astype(float), -1.0, 1.0)
    requests = RolloutRequests(held.x0, held.v, delta_u[:, None, :])
    sb3_batch = problem.make_worker("nominal").collect(None, requests)
    sb3_loss = float(np.mean(sb3_batch.loss)) / nominal
    return {
        "compare_transitions": transitions,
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
    args = parser.parse_args()
    for name, value in compare(quick=args.quick).items():
        print(format_figures({name: value}), flush=True)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
