"""
Overestimation of every grid point's final model, per variant (the paper's claim, measured).

    python zoo_scripts/plot_q_bias.py -f logs/grid -o docs/results --episodes 5

Loads each finished point's final model, rolls out its policy for ``--episodes`` episodes with
:class:`sb3_dsac.callbacks.QBiasCallback` (``Q - G`` at every visited pair, in the critic's
reward-scaled units; positive = overestimation) and draws, per env, the mean over seeds of each
variant's mean bias with the std over seeds. ``q_bias.md`` lists the numbers.
"""

import argparse
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

from zoo_scripts.plot_grid import runs, save_figure


def model_bias(run: Path, env_id: str, episodes: int, seed: int) -> float:
    from rl_zoo3.utils import ALGOS

    from sb3_dsac.callbacks import QBiasCallback
    from sb3_dsac.zoo import register_rl_zoo3

    register_rl_zoo3()
    algo = run.parent.name
    model = ALGOS[algo].load(run / f"{env_id}.zip", device="cpu")
    model.set_logger(configure(None, []))
    env = gym.make(env_id)
    env.reset(seed=seed)
    th.manual_seed(seed)
    meter = QBiasCallback(env, n_episodes=episodes)
    meter.init_callback(model)
    return float(meter.evaluate().mean())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-f", "--folder", nargs="+", default=["logs/grid"])
    parser.add_argument("-o", "--output", default="docs/results")
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    lines = ["| env | variant | seeds | q_bias of the final model (mean +/- std over seeds) |", "|---|---|---|---|"]
    for folder in args.folder:
        for env_id, variants in runs(Path(folder)).items():
            names, means, stds = [], [], []
            for variant, seed_runs in sorted(variants.items()):
                biases = np.array([model_bias(run, env_id, args.episodes, seed) for seed, run in enumerate(seed_runs)])
                names.append(variant)
                means.append(biases.mean())
                stds.append(biases.std())
                lines.append(f"| {env_id} | {variant} | {len(biases)} | {biases.mean():.2f} +/- {biases.std():.2f} |")
            fig, ax = plt.subplots(figsize=(7, 3.5))
            ax.bar(names, means, yerr=stds, capsize=4, color="tab:purple", alpha=0.7)
            ax.axhline(0.0, color="black", linewidth=0.8)
            ax.tick_params(axis="x", labelsize=8)
            title = f"{env_id}: overestimation of the final policies (mean +/- std over seeds)"
            save_figure(fig, ax, "Q - G (critic units)", title, output / f"q_bias_{env_id}.png", xlabel=None)
    (output / "q_bias.md").write_text("\n".join(lines) + "\n")
    print((output / "q_bias.md").read_text())


if __name__ == "__main__":
    main()
