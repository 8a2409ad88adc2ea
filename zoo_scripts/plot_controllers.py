"""
What each alpha controller does on a short Pendulum-v1 run: alpha and the measured variance V per epoch.

    python zoo_scripts/plot_controllers.py --timesteps 5000 --output docs/images/controllers.png

Every controller runs on the same seed with DSAC (``--reward-scale``, default 0.2 as the paper's
Table 2), ``variance_source`` as given (default: the predicted return variance). The DSAC-T baseline
(dual temperature update) is drawn for reference. One row per controller: alpha (left axis) and
V with the band [V_low, V_high] (right axis, log scale).
"""

import argparse
import os
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dsac import DSAC
from sb3_dsac.callbacks import (
    AlphaController,
    ExponentialAdaptiveAlpha,
    ExponentialDecayAlpha,
    LinearAdaptiveAlpha,
    LinearDecayAlpha,
    MultiplicativeAlpha,
)


class EpochRecorder(BaseCallback):
    """Records ``(timestep, alpha, V)`` at each of the controller's epochs, or alpha every ``every`` steps."""

    def __init__(self, controller: AlphaController | None, every: int = 250):
        super().__init__()
        self.controller = controller
        self.every = every
        self.rows: list[tuple[int, float, float]] = []
        self._last_epoch = 0

    def _on_step(self) -> bool:
        if self.controller is None and self.num_timesteps % self.every == 0:
            variance = np.mean(list(self.model.update_stats.return_variance)[-self.every :] or [np.nan])
            self.rows.append((self.num_timesteps, self.model.ent_coef_value, float(variance)))
        return True

    def _on_rollout_end(self) -> None:
        if self.controller is not None and self.controller.state["epoch"] != self._last_epoch:
            self._last_epoch = self.controller.state["epoch"]
            self.rows.append((self.num_timesteps, self.controller.state["alpha"], self.controller.state["variance"]))


def controllers(source: str, epoch_length: int) -> dict[str, AlphaController | None]:
    common: dict[str, Any] = dict(variance_source=source, epoch_length=epoch_length, window=epoch_length, initial_alpha=0.2)
    return {
        "DSAC-T baseline (dual update)": None,
        "linear decay (eq. 17)": LinearDecayAlpha(gamma_decay=0.01, **common),
        "exponential decay (eq. 18)": ExponentialDecayAlpha(decay_rate=0.02, **common),
        "linear adaptive (eq. 19)": LinearAdaptiveAlpha(beta=0.05, **common),
        "exponential adaptive (eq. 20)": ExponentialAdaptiveAlpha(beta=0.5, **common),
        "multiplicative (Algorithm 1)": MultiplicativeAlpha(beta_decay=0.9, beta_inc=1.1, **common),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=5000)
    parser.add_argument("--epoch-length", type=int, default=250)
    parser.add_argument("--variance-source", default="return", choices=["return", "reward", "critic_loss"])
    parser.add_argument("--reward-scale", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default="docs/images/controllers.png")
    args = parser.parse_args()
    th.set_num_threads(1)

    runs = controllers(args.variance_source, args.epoch_length)
    fig, axes = plt.subplots(len(runs), 1, figsize=(8, 2.2 * len(runs)), sharex=True)
    for ax, (name, controller) in zip(axes, runs.items(), strict=True):
        model = DSAC(
            "MlpPolicy",
            "Pendulum-v1",
            learning_rate=1e-3,
            reward_scale=args.reward_scale,
            seed=args.seed,
            policy_kwargs=dict(net_arch=[64, 64]),
        )
        recorder = EpochRecorder(controller, every=args.epoch_length)
        callbacks = [recorder] if controller is None else [controller, recorder]
        model.learn(args.timesteps, callback=callbacks)
        steps, alphas, variances = np.array(recorder.rows).T
        ax.plot(steps, alphas, color="tab:blue", marker=".", label="alpha")
        ax.set_ylabel("alpha", color="tab:blue")
        ax.set_title(name, fontsize=10)
        twin = ax.twinx()
        twin.plot(steps, variances, color="tab:red", marker=".", label="V")
        low, high = (0.05, 0.5) if controller is None else (controller.v_low, controller.v_high)
        twin.axhspan(low, high, color="tab:green", alpha=0.15, label="[V_low, V_high]")
        twin.set_yscale("log")
        finite = variances[np.isfinite(variances)]
        twin.set_ylim(min(low, finite.min()) / 2, max(high, finite.max()) * 2)
        twin.set_ylabel("V", color="tab:red", rotation=0, labelpad=12)
        print(f"{name}: final alpha {alphas[-1]:.4g}, final V {variances[-1]:.4g}", flush=True)
    axes[-1].set_xlabel("env steps")
    fig.suptitle(f"Alpha controllers, Pendulum-v1, V = {args.variance_source} variance, reward scale {args.reward_scale:g}")
    fig.tight_layout()
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)
    fig.savefig(args.output, dpi=90)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
