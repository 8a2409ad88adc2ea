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

A worker killed outright leaves its trial RUNNING in the store: delete that trial (or the whole
store: it only holds the queue) before restarting. Work is shared through an Optuna storage used as
a queue: every grid point is enqueued once as a trial, and each worker takes the next waiting one.
Locally (the default) the storage is a journal file in the grid folder and ``--workers`` threads
(default: the number of cores) each run one point at a time. On several machines, with one shared
``--storage`` (an SQLAlchemy URL or a journal ``.log`` file on a shared disk), a shared ``--folder``
and one ``--study-name``: run the command once to queue the grid (``--workers 0`` queues without
training), then the same command with ``--join`` on every machine. Optuna hands each waiting trial
to exactly one worker.
"""

import argparse
import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import optuna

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


def is_finished(folder: str, env_id: str, variant: str, seed: int) -> bool:
    return (run_dir(folder, env_id, variant, seed) / f"{env_id}.zip").is_file()


def grid_points(args: argparse.Namespace) -> list[str]:
    return [f"{env}|{variant}|{seed}" for env in args.envs for variant in args.variants for seed in args.seeds]


def run_point(point: str, args: argparse.Namespace) -> None:
    """Train one grid point to its budget in a fresh interpreter (``zoo_scripts/grid_point.py``)."""
    env_id, variant, seed = point.split("|")
    if is_finished(args.folder, env_id, variant, int(seed)):
        return
    command = [
        sys.executable, "-m", "zoo_scripts.grid_point", "--env", env_id, "--variant", variant,
        "--seed", seed, "-n", str(args.n_timesteps), "-f", args.folder, "--eval-freq", str(args.eval_freq),
        "--eval-episodes", str(args.eval_episodes), "--checkpoint-freq", str(args.checkpoint_freq),
    ]  # fmt: skip
    if args.params:
        command += ["-params", *args.params]
    log = point_dir(args.folder, env_id, variant, int(seed)) / "grid_point.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as output:
        subprocess.run(command, check=True, stdout=output, stderr=subprocess.STDOUT, env=with_repository_on_path())


def with_repository_on_path() -> dict[str, str]:
    """The environment with this repository first on ``PYTHONPATH``, so that ``-m zoo_scripts.<name>`` runs from any folder."""
    root = str(Path(__file__).resolve().parent.parent)
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))


def open_study(args: argparse.Namespace) -> optuna.Study:
    storage: Any = args.storage or str(Path(args.folder) / "grid.log")
    if storage.endswith(".log"):
        Path(storage).parent.mkdir(parents=True, exist_ok=True)
        storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    return optuna.create_study(storage=storage, study_name=args.study_name, load_if_exists=True)


def enqueue_unfinished(study: optuna.Study, points: list[str], folder: str) -> int:
    """
    Enqueue every point that has no final model and is not waiting or running in the store
    (a point whose final model was deleted, or whose worker failed, is queued again).
    Run by one process at a time: the coordinator, not the joining workers.
    """
    active = (optuna.trial.TrialState.WAITING, optuna.trial.TrialState.RUNNING)
    queued = {t.system_attrs.get("fixed_params", {}).get("point") for t in study.get_trials(deepcopy=False, states=active)}
    todo = [p for p in points if p not in queued and not is_finished(folder, *split(p))]
    for point in todo:
        study.enqueue_trial({"point": point})
    return len(todo)


def split(point: str) -> tuple[str, str, int]:
    env_id, variant, seed = point.split("|")
    return env_id, variant, int(seed)


def worker(study: optuna.Study, args: argparse.Namespace) -> None:
    """Take waiting grid points until none is left."""
    while study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,)):
        trial = study.ask()
        frozen = next(t for t in study.get_trials(deepcopy=False) if t.number == trial.number)
        if "fixed_params" not in frozen.system_attrs:  # another worker took the last one first
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
            return
        # The queued point itself, not a suggest_categorical over this call's points: a grid folder
        # that earlier calls filled with other variants, seeds or envs keeps working
        point = frozen.system_attrs["fixed_params"]["point"]
        trial.set_user_attr("point", point)
        try:
            run_point(point, args)
        except BaseException:
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
            raise
        study.tell(trial, 0.0)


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
    parser.add_argument("--storage", default=None, help="shared Optuna storage; default: a journal file in the folder")
    parser.add_argument("--study-name", default="grid")
    parser.add_argument("--join", action="store_true", help="only take points from the shared queue (other machines)")
    args = parser.parse_args(argv)

    points = grid_points(args)
    study = open_study(args)
    if not args.join:
        print(f"{enqueue_unfinished(study, points, args.folder)} grid points queued", flush=True)
    threads = [threading.Thread(target=worker, args=(study, args)) for _ in range(args.workers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    missing = [p for p in points if not is_finished(args.folder, *split(p))]
    print(f"{len(points) - len(missing)} of {len(points)} grid points finished" + (f"; missing: {missing}" if missing else ""))


if __name__ == "__main__":
    main()
