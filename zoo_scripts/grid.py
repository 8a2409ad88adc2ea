"""
The paper's experiment grid: variants x seeds x envs, each an ordinary rl-zoo3 run folder.

    python -m zoo_scripts.grid --variants dsac-t exp-adaptive --seeds 0 1 --envs Swimmer-v4 -n 50000 -f logs/grid

Defaults are the paper's: the five DSAC variants, 4 seeds, Humanoid-v4 and Swimmer-v4, 1.5e6 steps,
the Table 2 settings of ``hyperparams/dsac.yml``; ``sac`` and ``tqc`` join as extra rows with
rl-zoo3's own hyperparameters. Each grid point trains in
``<folder>/<env>/<variant>/seed<seed>/<algo>/<env>_1/`` (monitor CSV, ``evaluations.npz``,
tensorboard, config) through rl-zoo3's ``ExperimentManager``.

Resumable: a point whose final model exists is skipped. A point interrupted mid-run resumes
from its last checkpoint (model with its controller state, replay buffer, evaluations so far,
every ``--checkpoint-freq`` steps) in the same folder, with ``num_timesteps`` continuing.

The points are runs of ``zoo_scripts/runner.py``, shared through an Optuna storage used as a queue:
every unfinished point is enqueued once as a trial, and each worker takes the next waiting one.
Locally (the default) the queue lives in memory and ``--workers`` threads (default: the number of
cores) each run one point at a time. On several machines, with one shared ``--storage`` (an
SQLAlchemy URL such as ``postgresql+psycopg://user:password@host/db``, or a journal ``.log`` file on a
shared disk), a shared ``--folder`` and one ``--study-name``: run the command once to queue the grid
(``--workers 0`` queues without training), then the same command with ``--join`` on every machine.
Optuna hands each waiting trial to exactly one worker. With an RDB storage a worker killed outright
stops its heartbeat, and after ``--grace-period`` seconds another worker queues its point again and
resumes it from its checkpoint; workers with nothing left to take wait for the running points
(``docs/guides/cluster.md``).
"""

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from zoo_scripts.runner import Run, RunFailed, add_queue_arguments, run_queue

#: The signal of the adaptive variants: the critic loss, relative to its first epoch after learning starts (README,
#: "The scale of V"); the decays do not read V.
ADAPTIVE_SIGNAL = dict(variance_source="critic_loss", variance_scale="relative")

#: The paper's five variants, as DSAC arguments on top of the YAML entry (whose callback is dropped),
#: plus SB3 SAC and sb3-contrib TQC with rl-zoo3's own hyperparameters.
VARIANTS: dict[str, dict[str, Any]] = {
    "dsac-t": dict(algo="dsac", params=dict(callback=None)),
    "exp-adaptive": dict(algo="dsac", params=dict(callback=None, alpha_controller=dict(
        kind="exponential_adaptive", beta=1.0, initial_alpha=0.2, **ADAPTIVE_SIGNAL))),
    "exp-decay": dict(algo="dsac", params=dict(callback=None, alpha_controller=dict(
        kind="exponential_decay", decay_rate=1.5e-3, initial_alpha=0.2))),
    "lin-adaptive": dict(algo="dsac", params=dict(callback=None, alpha_controller=dict(
        kind="linear_adaptive", beta=0.1, initial_alpha=0.2, **ADAPTIVE_SIGNAL))),
    "lin-decay": dict(algo="dsac", params=dict(callback=None, alpha_controller=dict(
        kind="linear_decay", gamma_decay=1e-4, initial_alpha=0.2))),
    "sac": dict(algo="sac", params={}),
    "tqc": dict(algo="tqc", params={}),
}  # fmt: skip
PAPER_VARIANTS = ["dsac-t", "exp-adaptive", "exp-decay", "lin-adaptive", "lin-decay"]


def point_dir(folder: str, env_id: str, variant: str, seed: int) -> Path:
    return Path(folder) / env_id / variant / f"seed{seed}"


def run_dir(folder: str, env_id: str, variant: str, seed: int, algo: str | None = None) -> Path:
    """The rl-zoo3 run folder of a grid point (always ``<env>_1``: one run per point folder)."""
    return point_dir(folder, env_id, variant, seed) / (algo or VARIANTS[variant]["algo"]) / f"{env_id}_1"


def grid_points(args: argparse.Namespace) -> list[str]:
    return [f"{env}|{variant}|{seed}" for env in args.envs for variant in args.variants for seed in args.seeds]


def settings(args: argparse.Namespace) -> dict[str, Any]:
    """What every point of the grid is trained with: a study holds the points of one such grid."""
    return dict(
        runner="grid",
        n_timesteps=args.n_timesteps,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq,
        params=list(args.params),
    )


def grid_run(point: str, args: argparse.Namespace) -> Run:
    """The run of one grid point (``<env>|<variant>|<seed>``): ``zoo_scripts/grid_point.py`` with the grid's settings."""
    env_id, variant, seed = point.split("|")
    if variant not in VARIANTS:
        raise RunFailed(f"{point}: {variant!r} is not a grid variant ({list(VARIANTS)})")
    command = [
        sys.executable, "-m", "zoo_scripts.grid_point", "--env", env_id, "--variant", variant,
        "--seed", seed, "-n", str(args.n_timesteps), "-f", args.folder, "--eval-freq", str(args.eval_freq),
        "--eval-episodes", str(args.eval_episodes), "--checkpoint-freq", str(args.checkpoint_freq),
    ]  # fmt: skip
    if args.params:
        command += ["-params", *args.params]
    return Run(point, run_dir(args.folder, env_id, variant, int(seed)), env_id, args.n_timesteps, tuple(command))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", nargs="+", default=PAPER_VARIANTS, choices=list(VARIANTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--envs", nargs="+", default=["Humanoid-v4", "Swimmer-v4"])
    parser.add_argument("-n", "--n-timesteps", type=int, default=1_500_000)
    parser.add_argument("-f", "--folder", default="logs/grid")
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--checkpoint-freq", type=int, default=50_000)
    parser.add_argument("-params", "--params", nargs="+", default=[], help="rl-zoo3 style key:value overrides for every point")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local worker threads (0: only queue)")
    add_queue_arguments(parser, study_name="grid")
    args = parser.parse_args(argv)

    runs = [grid_run(point, args) for point in grid_points(args)]
    failed = run_queue(args, runs, settings(args), resolve=lambda point: grid_run(point, args))
    if args.workers < 1:
        return
    missing = [run.key for run in runs if not run.finished]
    print(f"{len(runs) - len(missing)} of {len(runs)} grid points finished" + (f"; missing: {missing}" if missing else ""))
    if failed:
        raise SystemExit(f"failed: {failed} (see their grid_point.log)")


if __name__ == "__main__":
    main()
