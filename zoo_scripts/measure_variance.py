"""
The typical values of ``V`` for each signal of the alpha controllers, on one env, early and late.

    python -m zoo_scripts.measure_variance --env Swimmer-v4 -n 60000 -o logs/variance

Trains DSAC with the env's rl-zoo3 preset (``hyperparams/dsac.yml``) as the DSAC-T baseline (no
controller: alpha follows the dual update) and, at every epoch of ``--epoch-length`` env steps
after learning starts, computes ``V`` of each source over the last ``--window`` values exactly as
the controllers do (:func:`sb3_dsac.callbacks.window_variance`: eq. 21 for ``"reward"`` and
``"critic_loss"``, the window mean for ``"return"``), in absolute units, relative to the first
epoch (``variance_scale="relative"``), and over the window's mean square (``V / mean(X^2)``, in
[0, 1]; for ``"return"``: ``mean(sigma^2) / (mean(sigma^2) + mean(mu)^2)``), a candidate scale.
Writes ``variance_<env>.json`` (every epoch) and prints a markdown table of the medians over the
first and the last ``--span`` epochs.
"""

import argparse
import json
from collections import deque
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dsac.callbacks import VARIANCE_SOURCES, window_second_moment, window_variance


class SignalRecorder(BaseCallback):
    """``V`` of every source at each epoch after learning starts (the model's dual update untouched)."""

    def __init__(self, window: int, epoch_length: int) -> None:
        super().__init__()
        self.window, self.epoch_length = window, epoch_length
        self.signals = {source: deque(maxlen=window) for source in VARIANCE_SOURCES}
        self.q_means: deque[float] = deque(maxlen=window)
        self.epochs: list[dict[str, float]] = []
        self.seen_updates, self.epoch_start = 0, None

    def _on_step(self) -> bool:
        rewards = self.model.reward_scale * np.asarray(self.locals["rewards"], dtype=np.float64)
        self.signals["reward"].extend(rewards.ravel().tolist())
        return True

    def _on_rollout_end(self) -> None:
        stats, n_new = self.model.update_stats, self.model._n_updates - self.seen_updates
        self.seen_updates = self.model._n_updates
        for signal, history in (
            (self.signals["return"], stats.return_variance),
            (self.signals["critic_loss"], stats.critic_loss),
            (self.q_means, stats.q_mean),
        ):
            signal.extend(list(history)[-n_new:] if n_new > 0 else [])
        if self.model.num_timesteps <= self.model.learning_starts:
            return
        if self.epoch_start is None:
            self.epoch_start = self.model.num_timesteps
        if self.model.num_timesteps - self.epoch_start < self.epoch_length:
            return
        self.epoch_start = self.model.num_timesteps
        row = {"step": self.model.num_timesteps, "alpha": self.model.ent_coef_value}
        for source, values in self.signals.items():
            row[source] = window_variance(source, values)
            mean_square = window_second_moment(source, values, self.q_means)
            row[f"{source}_over_mean_square"] = row[source] / max(mean_square, 1e-12)
        self.epochs.append(row)


def table(env_id: str, epochs: list[dict[str, float]], span: int) -> str:
    """Medians of ``V`` over the first and the last ``span`` epochs, absolute and relative to the first epoch."""
    first, last = epochs[:span], epochs[-span:]
    lines = [
        f"{env_id}: early = epochs ending at {first[0]['step']:,}-{first[-1]['step']:,} env steps, "
        f"late = {last[0]['step']:,}-{last[-1]['step']:,}; relative = divided by the first epoch's V.",
        "",
        "| env | source | V early | V late | relative, early | relative, late | V / mean square, early "
        "| V / mean square, late |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for source in VARIANCE_SOURCES:
        reference = epochs[0][source]
        early = float(np.median([e[source] for e in first]))
        late = float(np.median([e[source] for e in last]))
        ms_early = float(np.median([e[f"{source}_over_mean_square"] for e in first]))
        ms_late = float(np.median([e[f"{source}_over_mean_square"] for e in last]))
        lines.append(
            f"| {env_id} | {source} | {early:.4g} | {late:.4g} | {early / reference:.3g} | {late / reference:.3g} "
            f"| {ms_early:.3g} | {ms_late:.3g} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True)
    parser.add_argument("-n", "--n-timesteps", type=int, required=True)
    parser.add_argument("--window", type=int, default=1000)
    parser.add_argument("--epoch-length", type=int, default=1000)
    parser.add_argument("--span", type=int, default=5, help="epochs summarised at the start and at the end")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--output", default="logs/variance")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_dsac.zoo import register_rl_zoo3

    register_rl_zoo3()
    output = Path(args.output)
    manager = ExperimentManager(
        argparse.Namespace(algo="dsac", env=args.env, seed=args.seed), "dsac", args.env, str(output / "runs"),
        n_timesteps=args.n_timesteps, hyperparams={"callback": None}, seed=args.seed, verbose=0,
    )  # fmt: skip
    model, _ = manager.setup_experiment()
    recorder = SignalRecorder(args.window, args.epoch_length)
    model.learn(args.n_timesteps, callback=recorder)
    output.mkdir(parents=True, exist_ok=True)
    (output / f"variance_{args.env}.json").write_text(json.dumps(recorder.epochs, indent=1))
    print(table(args.env, recorder.epochs, args.span))


if __name__ == "__main__":
    main()
