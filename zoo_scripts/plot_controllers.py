"""
What each alpha controller does on one env with its rl-zoo3 preset: alpha, V and the band per epoch.

    python -m zoo_scripts.plot_controllers --env Swimmer-v4 --timesteps 60000 --output docs/images/controllers.png

Every variant of ``zoo_scripts.grid`` (the DSAC-T baseline and the paper's four controllers, as
the grid and ``hyperparams/dsac.yml`` configure them: the Table 2 set on Swimmer and Humanoid, the
adaptive rules on the grid's ``ADAPTIVE_SIGNAL``) trains on the same seed. One row per
variant: alpha (left axis) and the controller's ``V`` with the band ``[V_low, V_high]`` (right axis,
log scale); the baseline row shows its learned alpha. Each row's title gives the share of epochs
in the band and the longest run of epochs at a clamp. Each variant's epochs are kept in
``<folder>/<variant>/epochs_<env>_seed<seed>_<timesteps>.json``: variants can train in parallel
calls (one ``--variants`` each) and a last call with all of them only draws. ``--variance-scale``
replaces the adaptive variants' scale of ``V`` (the grid's ``ADAPTIVE_SIGNAL``) and names their files
``..._<timesteps>_<scale>.json`` (the baseline and the decays, which read no ``V``, keep theirs):

    python -m zoo_scripts.plot_controllers --env Humanoid-v4 --variants exp-adaptive --variance-scale peak
"""

import argparse
import json
import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dsac.callbacks import alpha as alpha_module
from sb3_dsac.callbacks.alpha import VARIANCE_SCALES
from zoo_scripts.grid import PAPER_VARIANTS, VARIANTS


class EpochRecorder(BaseCallback):
    """``(env step, alpha, V, at a clamp)`` at each of the model's controller epochs, or alpha every ``every`` steps."""

    def __init__(self, every: int):
        super().__init__()
        self.every = every
        self.rows: list[tuple[int, float, float, bool]] = []
        self._last_epoch = 0

    def _on_training_start(self) -> None:
        self.rows.append((self.num_timesteps, self.model.ent_coef_value, float("nan"), False))

    def _on_step(self) -> bool:
        if self.model.alpha_controller is None and self.num_timesteps % self.every == 0:
            self.rows.append((self.num_timesteps, self.model.ent_coef_value, float("nan"), False))
        return True

    def _on_rollout_end(self) -> None:
        state = self.model.alpha_controller_state
        if state and state["epoch"] != self._last_epoch:
            self._last_epoch = state["epoch"]
            self.rows.append((self.num_timesteps, state["alpha"], state["variance"], state["epochs_at_clamp"] > 0))


def variant_params(variant: str, variance_scale: str | None) -> dict[str, Any]:
    """The grid's DSAC arguments of ``variant``; with ``variance_scale``, an adaptive controller's scale of ``V`` replaced."""
    params = dict(VARIANTS[variant]["params"])
    controller = params.get("alpha_controller")
    if variance_scale is not None and controller is not None and "variance_scale" in controller:
        params["alpha_controller"] = {**controller, "variance_scale": variance_scale}
    return params


def train(
    env_id: str, variant: str, timesteps: int, seed: int, folder: str, every: int, variance_scale: str | None = None
) -> tuple[Any, EpochRecorder]:
    """One variant through rl-zoo3's ExperimentManager, as the grid builds it."""
    from rl_zoo3.exp_manager import ExperimentManager

    manager = ExperimentManager(
        argparse.Namespace(algo="dsac", env=env_id, seed=seed), "dsac", env_id, os.path.join(folder, variant),
        n_timesteps=timesteps, hyperparams=variant_params(variant, variance_scale), seed=seed, verbose=0,
    )  # fmt: skip
    model, _ = manager.setup_experiment()
    recorder = EpochRecorder(every)
    model.learn(timesteps, callback=recorder)
    return model, recorder


def recorded(
    env_id: str, variant: str, timesteps: int, seed: int, folder: str, variance_scale: str | None = None
) -> tuple[list[list[Any]], dict[str, Any]]:
    """
    The epochs of one variant and its controller's final state (``{}`` for the baseline): read from
    ``<folder>/<variant>/epochs_<env>_seed<seed>_<timesteps>.json`` when an earlier call wrote it (so
    variants can train in parallel processes and one last call draws them all), else trained and written.
    A ``variance_scale`` that changes the variant's arguments adds ``_<scale>`` to the name; a variant
    that reads no ``V`` keeps its one file.
    """
    changed = variant_params(variant, variance_scale) != VARIANTS[variant]["params"]
    suffix = f"_{variance_scale}" if changed else ""
    path = Path(folder) / variant / f"epochs_{env_id}_seed{seed}_{timesteps}{suffix}.json"
    if path.exists():
        saved = json.loads(path.read_text())
        return saved["rows"], saved["state"]
    model, recorder = train(env_id, variant, timesteps, seed, folder, every=1000, variance_scale=variance_scale)
    state = {key: value for key, value in (model.alpha_controller_state or {}).items() if key not in ("signal", "return_mean")}
    model.env.close()
    rows = [list(row) for row in recorder.rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"rows": rows, "state": state}, default=float))
    return rows, state


def longest_run(flags: np.ndarray) -> int:
    longest = current = 0
    for flag in flags:
        current = current + 1 if flag else 0
        longest = max(longest, current)
    return longest


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Swimmer-v4")
    parser.add_argument("--timesteps", type=int, default=60_000)
    parser.add_argument("--variants", nargs="+", default=PAPER_VARIANTS, choices=PAPER_VARIANTS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--folder", default="logs/controllers", help="rl-zoo3 run folders")
    parser.add_argument("--output", default="docs/images/controllers.png")
    parser.add_argument(
        "--variance-scale", choices=VARIANCE_SCALES, default=None,
        help="the adaptive variants' scale of V instead of the grid's (ADAPTIVE_SIGNAL)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    from sb3_dsac.zoo import register_rl_zoo3

    register_rl_zoo3()
    runs = {
        variant: recorded(args.env, variant, args.timesteps, args.seed, args.folder, args.variance_scale)
        for variant in args.variants
    }
    fig, axes = plt.subplots(len(args.variants), 1, figsize=(9, 2.3 * len(args.variants)), sharex=True, squeeze=False)
    for ax, variant in zip(axes[:, 0], args.variants, strict=True):
        rows, state = runs[variant]
        steps, alphas, variances, clamped = (np.array(column, dtype=float) for column in zip(*rows, strict=True))
        ax.plot(steps, alphas, color="tab:blue", marker=".", label="alpha")
        ax.set_ylabel("alpha", color="tab:blue")
        ax.set_yscale("log")
        ax.set_ylim(alphas.min() / 2, alphas.max() * 2)  # a clamp line shows only where alpha reaches it
        title = variant
        config = state.get("config")
        if config is not None:
            for clamp in (config["alpha_min"], config["alpha_max"]):
                ax.axhline(clamp, color="tab:blue", linestyle=":", linewidth=0.8)
            if getattr(alpha_module, state["kind"]).uses_variance:
                low, high = config["v_low"], config["v_high"]
                twin = ax.twinx()
                twin.plot(steps, variances, color="tab:red", marker=".", label="V")
                twin.axhspan(low, high, color="tab:green", alpha=0.15, label="[V_low, V_high]")
                twin.set_yscale("log")
                finite = variances[np.isfinite(variances)]
                if finite.size:
                    twin.set_ylim(min(low, finite.min()) / 2, max(high, finite.max()) * 2)
                twin.set_ylabel("V", color="tab:red", rotation=0, labelpad=12)
                in_band = np.mean((finite >= low) & (finite <= high)) if finite.size else 0.0
                signal = f"V: {config['variance_source']}, {config['variance_scale']}"
                title += f" ({signal}): {100 * in_band:.0f} % of epochs in the band"
            title += f", longest run at a clamp {longest_run(clamped)} epochs"
        ax.set_title(title, fontsize=9)
        print(f"{title}; final alpha {alphas[-1]:.4g}", flush=True)
    axes[-1, 0].set_xlabel("env steps")
    fig.suptitle(f"Alpha controllers on {args.env} with the rl-zoo3 preset (seed {args.seed})")
    fig.tight_layout()
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)
    fig.savefig(args.output, dpi=90)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
