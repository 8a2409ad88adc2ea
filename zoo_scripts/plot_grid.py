"""
Figures and the score table of a grid run by ``grid.py``.

    python zoo_scripts/plot_grid.py -f logs/grid [more grid folders] -o docs/results

Writes, for every env in the grid folder:

- ``critic_loss_<env>.png`` (the paper's Figure 1): ``train/critic_loss`` from tensorboard over the
  first ``--critic-steps`` env steps, mean over seeds, one line per variant;
- ``returns_<env>.png`` (Figures 2 and 3): evaluation return against env steps, mean +/- std over
  seeds, smoothed by a moving average over ``--smooth`` evaluations;
- ``scores.md``: the final score of every (env, variant), mean +/- std over seeds.

Final score (one metric for all rows): the mean return of a seed's last evaluation
(``evaluations.npz``, ``results[-1].mean()``), then the mean and population std over seeds.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from zoo_scripts.tb_scalars import run_scalars


def runs(folder: Path) -> dict[str, dict[str, list[Path]]]:
    """``{env: {variant: [run folder of each seed]}}`` of the finished grid points."""
    found: dict[str, dict[str, list[Path]]] = {}
    for final in sorted(folder.glob("*/*/seed*/*/*_1/*.zip")):
        run = final.parent
        if final.stem != run.name.rsplit("_", 1)[0]:
            continue  # best_model.zip and the like
        env_id, variant = run.parents[3].name, run.parents[2].name
        found.setdefault(env_id, {}).setdefault(variant, []).append(run)
    return found


def final_score(run: Path) -> float:
    return float(np.load(run / "evaluations.npz")["results"][-1].mean())


def score_table(found: dict[str, dict[str, list[Path]]]) -> str:
    lines = ["| env | variant | seeds | final score (mean +/- std over seeds) |", "|---|---|---|---|"]
    for env_id, variants in found.items():
        for variant, seed_runs in sorted(variants.items(), key=lambda item: -np.mean([final_score(r) for r in item[1]])):
            scores = np.array([final_score(run) for run in seed_runs])
            lines.append(f"| {env_id} | {variant} | {len(scores)} | {scores.mean():.1f} +/- {scores.std():.1f} |")
    return "\n".join(lines) + "\n"


def save_figure(
    fig: plt.Figure, ax: plt.Axes, ylabel: str, title: str, output: Path, xlabel: str | None = "env steps"
) -> None:
    """Label, lay out, write the PNG and free the figure."""
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(output, dpi=90)
    plt.close(fig)


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    window = max(1, min(window, len(values)))
    return np.convolve(values, np.ones(window) / window, mode="valid")


def plot_returns(env_id: str, variants: dict[str, list[Path]], smooth: int, output: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for variant, seed_runs in sorted(variants.items()):
        evaluations = [np.load(run / "evaluations.npz") for run in seed_runs]
        length = min(len(e["timesteps"]) for e in evaluations)
        steps = evaluations[0]["timesteps"][:length]
        returns = np.stack([e["results"][:length].mean(axis=1) for e in evaluations])
        mean, std = moving_average(returns.mean(0), smooth), moving_average(returns.std(0), smooth)
        steps = steps[len(steps) - len(mean) :]
        ax.plot(steps, mean, label=f"{variant} ({len(seed_runs)} seeds)")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    save_figure(fig, ax, "evaluation return", f"{env_id}: mean +/- std over seeds, moving average {smooth}", output)


def critic_losses(run: Path, max_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """
    ``train/critic_loss`` of a run up to ``max_steps`` from its tensorboard events (steps, values), a resumed
    run's steps once each (:func:`~zoo_scripts.tb_scalars.run_scalars`).
    """
    losses = run_scalars(run.parents[1] / "tb", ["train/critic_loss"]).get("train/critic_loss", {})
    steps = sorted(step for step in losses if step <= max_steps)
    return np.array(steps), np.array([losses[step] for step in steps])


def plot_critic_loss(env_id: str, variants: dict[str, list[Path]], max_steps: int, output: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for variant, seed_runs in sorted(variants.items()):
        curves = [critic_losses(run, max_steps) for run in seed_runs]
        curves = [c for c in curves if len(c[0])]
        if not curves:
            continue
        length = min(len(steps) for steps, _ in curves)
        ax.plot(curves[0][0][:length], np.mean([values[:length] for _, values in curves], axis=0), label=variant)
    save_figure(
        fig, ax, "train/critic_loss (mean over seeds)", f"{env_id}: critic loss over the first {max_steps:g} steps", output
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-f", "--folder", nargs="+", default=["logs/grid"], help="one or more grid folders")
    parser.add_argument("-o", "--output", default="docs/results")
    parser.add_argument("--smooth", type=int, default=10)
    parser.add_argument("--critic-steps", type=float, default=1e5)
    args = parser.parse_args(argv)
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    found: dict[str, dict[str, list[Path]]] = {}
    for folder in args.folder:
        for env_id, variants in runs(Path(folder)).items():
            for variant, seed_runs in variants.items():
                found.setdefault(env_id, {}).setdefault(variant, []).extend(seed_runs)
    if not found:
        raise SystemExit(f"no finished grid point under {args.folder}")
    for env_id, variants in found.items():
        plot_returns(env_id, variants, args.smooth, output / f"returns_{env_id}.png")
        plot_critic_loss(env_id, variants, int(args.critic_steps), output / f"critic_loss_{env_id}.png")
    (output / "scores.md").write_text(score_table(found))
    print((output / "scores.md").read_text())


if __name__ == "__main__":
    main()
