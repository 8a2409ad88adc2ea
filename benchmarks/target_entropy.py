"""
What ``target_entropy="reference"`` changes on an env whose action bounds are not +-1.

    python benchmarks/target_entropy.py --env Humanoid-v4 -n 20000 --every 2000 -o docs/results/target_entropy_humanoid.md

Trains DSAC twice from the same seed, with SB3's target entropy (``"auto"``: ``-dim(A)`` in the
squashed [-1, 1] units) and with the DSAC-T reference's (``"reference"``: ``-dim(A)`` in the
environment's units), and prints, every ``--every`` steps, ``train/ent_coef`` and the policy's
mean log-std over the states in the replay buffer (``log_std`` of the Gaussian before tanh).
"""

import argparse
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dsac import DSAC


class Probe(BaseCallback):
    """Every ``every`` env steps: alpha and the mean log-std of the policy over the buffer's states."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every
        self.rows: list[tuple[int, float, float]] = []

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            buffer = self.model.replay_buffer
            obs = th.as_tensor(buffer.observations[: buffer.size(), 0], dtype=th.float32)[-5000:]
            with th.no_grad():
                _, log_std, _ = self.model.actor.get_action_dist_params(obs)
            self.rows.append((self.num_timesteps, self.model.ent_coef_value, float(log_std.mean())))
        return True


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Humanoid-v4")
    parser.add_argument("-n", "--n-timesteps", type=int, default=20_000)
    parser.add_argument("--every", type=int, default=2000)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--output", default=None, help="markdown file for the table")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    probes = {}
    for target in ("auto", "reference"):
        model = DSAC("MlpPolicy", args.env, target_entropy=target, learning_starts=args.learning_starts, seed=args.seed)
        probes[target] = Probe(args.every)
        model.learn(args.n_timesteps, callback=probes[target], progress_bar=False)
        print(f"{target}: target entropy {model.temperature.target_entropy:.3f}", flush=True)
        probes[target].target_entropy = model.temperature.target_entropy  # type: ignore[attr-defined]
    auto, reference = probes["auto"], probes["reference"]
    lines = [
        f"DSAC (defaults, learning_starts={args.learning_starts}, seed {args.seed}) on {args.env}, "
        f'{args.n_timesteps:,} steps: `target_entropy="auto"` ({auto.target_entropy:.2f} nats, SB3\'s squashed units) '  # type: ignore[attr-defined]
        f'against `"reference"` ({reference.target_entropy:.2f} nats). Command: '  # type: ignore[attr-defined]
        f"`python benchmarks/target_entropy.py --env {args.env} -n {args.n_timesteps} --every {args.every}`.",
        "",
        "| env steps | ent_coef, auto | ent_coef, reference | mean log-std, auto | mean log-std, reference |",
        "|---|---|---|---|---|",
    ]
    for (step, alpha_a, std_a), (_, alpha_r, std_r) in zip(auto.rows, reference.rows, strict=True):
        lines.append(f"| {step:,} | {alpha_a:.4f} | {alpha_r:.4f} | {std_a:.3f} | {std_r:.3f} |")
    table = "\n".join(lines) + "\n"
    print(table)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(table)
    assert np.isfinite([row[1] for row in auto.rows + reference.rows]).all()


if __name__ == "__main__":
    main()
