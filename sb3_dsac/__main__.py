"""
Train DSAC on one environment and print its evaluation return.

    python -m sb3_dsac --env Pendulum-v1 --timesteps 6000
"""

import argparse

import gymnasium as gym
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_dsac import DSAC


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1", help="gymnasium environment id")
    parser.add_argument("--timesteps", type=int, default=6000, help="env steps to train")
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest on small machines)")
    parser.add_argument("--save", default=None, help="where to save the trained model (.zip)")
    args = parser.parse_args()

    th.set_num_threads(args.threads)
    model = DSAC("MlpPolicy", args.env, learning_rate=args.learning_rate, seed=args.seed, verbose=0)
    model.learn(args.timesteps, progress_bar=True)
    if args.save:
        model.save(args.save)
    mean_return, std_return = evaluate_policy(
        model, Monitor(gym.make(args.env)), n_eval_episodes=args.eval_episodes, deterministic=True
    )
    print(f"{args.env}: evaluation return {mean_return:.1f} +/- {std_return:.1f} over {args.eval_episodes} episodes")


if __name__ == "__main__":
    main()
