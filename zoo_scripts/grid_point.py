"""
Train one grid point of ``grid.py`` to its budget, resuming exactly from its last checkpoint.

    python -m zoo_scripts.grid_point --env Swimmer-v4 --variant exp-adaptive --seed 0 -n 50000 -f logs/grid

The run is built by rl-zoo3's ``ExperimentManager`` from ``hyperparams/<algo>.yml`` plus the
variant's arguments, in the fixed folder ``<folder>/<env>/<variant>/seed<seed>/<algo>/<env>_1``.
Every ``--checkpoint-freq`` env steps the model (with its controller state), the replay buffer
and the evaluations so far are saved in ``checkpoint/``; a rerun loads them and continues with
``reset_num_timesteps=False``, appending to the same monitor CSV, ``evaluations.npz`` and
tensorboard run.
"""

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

from zoo_scripts.grid import VARIANTS, run_dir


class ExactCheckpoint(BaseCallback):
    """
    Saves model and replay buffer every ``save_freq`` env steps, atomically, at the start of a
    rollout: after the previous ``train()``, so a resumed run repeats no update and skips none.
    """

    def __init__(self, folder: Path, save_freq: int):
        super().__init__()
        self.folder, self.save_freq, self.last = folder, save_freq, 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.num_timesteps - self.last >= self.save_freq:
            self.save()

    def save(self) -> None:
        self.last = self.num_timesteps
        self.folder.mkdir(parents=True, exist_ok=True)
        self.model.save(self.folder / "model_tmp.zip")
        self.model.save_replay_buffer(self.folder / "buffer_tmp.pkl")
        os.replace(self.folder / "buffer_tmp.pkl", self.folder / "replay_buffer.pkl")
        os.replace(self.folder / "model_tmp.zip", self.folder / "model.zip")  # last: marks a complete checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True)
    parser.add_argument("--variant", required=True, help="a grid.py variant, or any label when --algo is given")
    parser.add_argument("--algo", default=None, help="rl-zoo3 algorithm of a row that is not a grid.py variant")
    parser.add_argument("--hyperparams-json", default="{}", help="hyperparameter overrides as a JSON object")
    parser.add_argument("-conf", "--conf-file", default=None, help="hyperparameter YAML (default: the algorithm's own)")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("-n", "--n-timesteps", type=int, required=True)
    parser.add_argument("-f", "--folder", required=True)
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--checkpoint-freq", type=int, default=50_000)
    parser.add_argument("-params", "--params", nargs="*", default=[])
    args = parser.parse_args()
    th.set_num_threads(1)

    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS, StoreDict

    from sb3_dsac.zoo import register_rl_zoo3

    register_rl_zoo3()
    if args.algo is None and args.variant not in VARIANTS:
        parser.error(f"--variant must be one of {list(VARIANTS)} unless --algo is given, got {args.variant!r}")
    spec = dict(algo=args.algo, params={}) if args.algo else VARIANTS[args.variant]
    namespace = argparse.Namespace(params={})
    if args.params:
        StoreDict(option_strings=[], dest="params")(argparse.ArgumentParser(), namespace, args.params)
    overrides = {**spec["params"], **json.loads(args.hyperparams_json), **namespace.params}
    save_path = run_dir(args.folder, args.env, args.variant, args.seed, algo=spec["algo"])
    checkpoint = save_path / "checkpoint"
    resuming = (checkpoint / "model.zip").is_file()
    if resuming:
        # Monitor appends to the episodes logged so far instead of truncating them
        overrides["monitor_kwargs"] = dict(override_existing=False)
    zoo_args = argparse.Namespace(algo=spec["algo"], env=args.env, seed=args.seed, grid_variant=args.variant)
    manager = ExperimentManager(
        zoo_args,
        spec["algo"],
        args.env,
        str(save_path.parent.parent),
        tensorboard_log=str(save_path.parent.parent / "tb"),
        n_timesteps=args.n_timesteps,
        eval_freq=args.eval_freq,
        n_eval_episodes=args.eval_episodes,
        hyperparams=overrides,
        seed=args.seed,
        config=args.conf_file,
        verbose=1,
    )
    # One run per point folder: always <env>_1, also when resuming
    manager.save_path, manager.params_path = str(save_path), str(save_path / args.env)
    model, _ = manager.setup_experiment()
    evaluation = next(cb for cb in manager.callbacks if isinstance(cb, EvalCallback))
    if resuming:
        env = model.get_env()
        model = ALGOS[spec["algo"]].load(checkpoint / "model.zip", env=env, tensorboard_log=model.tensorboard_log)
        model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
        if (save_path / "evaluations.npz").is_file():
            saved = np.load(save_path / "evaluations.npz")
            keep = saved["timesteps"] <= model.num_timesteps  # the steps after the checkpoint are redone
            evaluation.evaluations_timesteps = saved["timesteps"][keep].tolist()
            evaluation.evaluations_results = saved["results"][keep].tolist()
            evaluation.evaluations_length = saved["ep_lengths"][keep].tolist()
        print(f"Resuming {args.env} {args.variant} seed {args.seed} at {model.num_timesteps} steps", flush=True)
    remaining = args.n_timesteps - model.num_timesteps
    saver = ExactCheckpoint(checkpoint, args.checkpoint_freq)
    saver.last = model.num_timesteps
    model.learn(
        remaining, callback=[*manager.callbacks, saver], reset_num_timesteps=not resuming, tb_log_name=spec["algo"].upper()
    )
    manager.save_trained_model(model)


if __name__ == "__main__":
    main()
