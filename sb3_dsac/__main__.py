"""
Train DSAC on one environment and print its evaluation return.

    python -m sb3_dsac --env Pendulum-v1 --timesteps 6000

``--seed`` seeds the model and the evaluation env (with ``seed + 1``), so a rerun prints the same return.
"""

import argparse
import math
from collections.abc import Callable

import gymnasium as gym
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_dsac import DSAC
from sb3_dsac.dsac.dsac import UnsupportedSpaceError


def _positive(kind: Callable[[str], float]) -> Callable[[str], float]:
    """An argparse type: ``kind(text)`` if it is finite and > 0, else an error saying so."""

    def parse(text: str) -> float:
        value = kind(text)
        if not 0 < value < math.inf:  # NaN fails both
            raise argparse.ArgumentTypeError(f"must be {'finite and ' if kind is float else ''}> 0, got {text}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in "invalid int value"
    return parse


#: The largest --seed: numpy seeds are < 2**32, and the evaluation env takes seed + 1
MAX_SEED = 2**32 - 2


def seed(text: str) -> int:
    """An argparse type: an int in ``[0, MAX_SEED]``, else an error saying so."""
    value = int(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_SEED}], got {text}")
    return value


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dsac", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="Pendulum-v1", help="gymnasium environment id (continuous actions)")
    parser.add_argument("--timesteps", type=_positive(int), default=6000, help="env steps to train")
    parser.add_argument(
        "--learning-rate", type=_positive(float), default=1e-3, help="the Pendulum-v1 preset's (DSAC's default: 3e-4)"
    )
    parser.add_argument("--seed", type=seed, default=0)
    parser.add_argument("--eval-episodes", type=_positive(int), default=10)
    parser.add_argument("--threads", type=_positive(int), default=1, help="torch threads (1 is fastest on small machines)")
    parser.add_argument("--save", default=None, help="where to save the trained model (.zip)")
    args = parser.parse_args(argv)

    try:
        env, eval_env = gym.make(args.env), Monitor(gym.make(args.env))
    except gym.error.Error as error:
        parser.error(f"argument --env: {error}")
    th.set_num_threads(args.threads)
    try:
        model = DSAC("MlpPolicy", env, learning_rate=args.learning_rate, seed=args.seed, verbose=0)
    except UnsupportedSpaceError as error:
        parser.error(f"argument --env: {args.env}: {error}")
    model.learn(args.timesteps, progress_bar=True)
    if args.save:
        model.save(args.save)
    eval_env.reset(seed=args.seed + 1)  # the episodes that follow continue this seeded generator
    mean_return, std_return = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)
    print(f"{args.env}: evaluation return {mean_return:.1f} +/- {std_return:.1f} over {args.eval_episodes} episodes")


if __name__ == "__main__":
    main()
