"""
Train one grid point of ``grid.py`` to its budget, resuming exactly from its last checkpoint.

    python -m zoo_scripts.grid_point --env Swimmer-v4 --variant exp-adaptive --seed 0 -n 50000 -f logs/grid

The run is built by rl-zoo3's ``ExperimentManager`` from ``hyperparams/<algo>.yml`` plus the
variant's arguments, in the fixed folder ``<folder>/<env>/<variant>/seed<seed>/<algo>/<env>_1``.
Every ``--checkpoint-freq`` env steps the model (with its controller state), the replay buffer,
the random generators and the training and evaluation envs (``zoo_scripts.run_state``) are saved in
``checkpoint/``, which a new checkpoint replaces as a whole (a kill at any moment leaves one complete
checkpoint); a rerun loads them and continues with ``reset_num_timesteps=False``, appending to
the same monitor CSV, ``evaluations.npz`` and tensorboard run, and trains and evaluates exactly as
the run that did not stop. (A checkpoint without ``run_state.pkl``, written before it existed,
resumes with fresh envs and generators: the same updates, other episodes.)

``kill -USR1 <pid>`` asks a running grid point for a checkpoint now: it writes one at its next
rollout start, as the periodic ones (and prints ``Checkpoint at <steps> steps, asked for``), then
trains on. Before stopping a machine whose disk is kept, ``pkill -USR1 -f zoo_scripts.grid_point``
bounds what the stop loses to the steps of one rollout instead of up to ``--checkpoint-freq``.
(On a run started before this existed, SIGUSR1's default action ends the process; a rerun resumes it
from its last checkpoint.) Ctrl-C (SIGINT) writes that checkpoint and stops the run there, with exit
status 130 and no final model (``kill -9`` stops it at once). Both signals are taken from the
process's first statements on, before the seconds of imports.

Every ``--trace-freq`` env steps the run also appends to its trace (``trace.json``, saved with each
checkpoint and at the end): the env step, the CPU seconds the run has taken to get there (the
processes before a resume count up to their checkpoint), alpha, and with an alpha controller its
epoch, ``V`` and whether ``V`` was in the band; and every training episode's end step and return. Each
process that trains the run (the first and every resume) adds the env step it starts at and the CPU it runs on
(:func:`machine`): torch's kernels may round otherwise on another CPU, so a run resumed elsewhere is a valid run
of its seed but not the path the uninterrupted one would take. It also adds the commit of the code it runs, the
label the learning archive gives the run.
"""

import signal
from types import FrameType


class Flag:
    """
    A flag that a signal handler may set: a plain attribute, where :class:`threading.Event` takes a lock that a
    handler run inside the main thread's own ``set()`` or ``clear()`` would wait on for ever.
    """

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def clear(self) -> None:
        self._set = False

    def is_set(self) -> bool:
        return self._set


#: Set by SIGUSR1 (and SIGINT): the next rollout start writes a checkpoint
ASKED = Flag()
#: Set by the first SIGINT: after that checkpoint the run stops, with exit status :data:`INTERRUPTED`
STOPPING = Flag()


def interrupted(signum: int, frame: FrameType | None) -> None:
    """
    SIGINT's handler: a checkpoint at the next rollout start, then stop. A second SIGINT changes nothing (a
    terminal's Ctrl-C reaches a runner's worker and its training process, and the worker relays it): ``kill -9``
    stops at once.
    """
    STOPPING.set()
    ASKED.set()


if __name__ == "__main__":  # before the imports below (seconds of torch and SB3), so that no signal there ends it
    signal.signal(signal.SIGUSR1, lambda signum, frame: ASKED.set())
    signal.signal(signal.SIGINT, interrupted)

import argparse
import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

from zoo_scripts.grid import VARIANTS, run_dir
from zoo_scripts.run_state import RUN_STATE, restore_run_state, save_run_state
from zoo_scripts.runner import INTERRUPTED, checkpoint_swap, code_commit, complete_checkpoint


def machine() -> dict[str, str]:
    """
    The CPU this process trains on: its model name (with family and model number where ``/proc/cpuinfo`` gives
    them: "AMD EPYC" names several generations), torch's CPU kernel level (``AVX2``, ``AVX512``, ...) and version.
    """
    fields: dict[str, str] = {}
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if not line.strip():
                break  # the first processor's block is enough
            fields.setdefault(key.strip(), value.strip())
    cpu = fields.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in fields and "model" in fields:
        cpu += f" (family {fields['cpu family']}, model {fields['model']})"
    return dict(cpu=cpu, capability=th.backends.cpu.get_cpu_capability(), torch=th.__version__)


class RunTrace(BaseCallback):
    """
    The run's cost, temperature and training episodes over env steps.

    ``records``: one every ``trace_freq`` env steps, at the end of a rollout (``step``, ``cpu_seconds``,
    ``alpha``; with an alpha controller also its ``epoch``, ``V`` and ``in_band``). ``train_episodes``:
    the env step at which each training episode ended and its return (Monitor's, unscaled), from every
    env. ``processes``: for each process that trained the run, the env step it started at, its
    :func:`machine` and the commit of its code (:func:`~zoo_scripts.runner.code_commit`). ``saved`` is the
    trace of the processes before (up to their checkpoint); CPU seconds continue from its last record.
    """

    def __init__(self, trace_freq: int, saved: dict[str, Any] | None = None):
        super().__init__()
        saved = saved or {}
        self.trace_freq = trace_freq
        self.records: list[dict[str, Any]] = list(saved.get("records", []))
        episodes = saved.get("train_episodes", {})
        self.end_steps: list[int] = list(episodes.get("end_step", []))
        self.returns: list[float] = list(episodes.get("returns", []))
        self.processes: list[dict[str, Any]] = list(saved.get("processes", []))
        self.cpu_before = self.records[-1]["cpu_seconds"] if self.records else 0.0
        self.cpu_start = time.process_time()

    def _on_training_start(self) -> None:
        self.processes.append(dict(step=int(self.num_timesteps), **machine(), commit=code_commit()))

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            if "episode" in info:
                self.end_steps.append(int(self.num_timesteps))
                self.returns.append(round(float(info["episode"]["r"]), 3))
        return True

    def _on_rollout_end(self) -> None:
        last = self.records[-1]["step"] if self.records else 0
        if self.num_timesteps // self.trace_freq > last // self.trace_freq:
            self.records.append(self.record())

    def cpu_seconds(self) -> float:
        return round(self.cpu_before + time.process_time() - self.cpu_start, 2)

    def record(self) -> dict[str, Any]:
        from sb3_dsac.callbacks.target import alpha_target

        target = alpha_target(self.model)
        record: dict[str, Any] = dict(step=self.num_timesteps, cpu_seconds=self.cpu_seconds(), alpha=target.alpha)
        state = target.controller_state
        if isinstance(state, dict) and state.get("epoch"):
            config = state["config"]
            variance = float(state["variance"])
            in_band = config.get("v_low", -np.inf) <= variance <= config.get("v_high", np.inf)
            record.update(epoch=int(state["epoch"]), V=variance, in_band=bool(in_band))
        return record

    def save(self, path: Path) -> None:
        """Write the trace, with a record of this step (its CPU seconds) last, atomically."""
        records = self.records
        if not records or records[-1]["step"] != self.num_timesteps:
            records = [*records, self.record()]
        episodes = dict(end_step=self.end_steps, returns=self.returns)
        trace = dict(records=records, train_episodes=episodes, processes=self.processes)
        path.with_suffix(".tmp").write_text(json.dumps(trace) + "\n")
        os.replace(path.with_suffix(".tmp"), path)


class ExactCheckpoint(BaseCallback):
    """
    Saves model, replay buffer and the run's state (its random generators, its training envs and
    ``evaluation``'s env) every ``save_freq`` env steps, at the start of a rollout: after the previous
    ``train()``, so a resumed run repeats no update and skips none. The run's trace goes with them.

    The checkpoint is replaced as a whole: its files are written into ``<folder>_new`` and flushed to
    disk (fsync, so that a machine switched off right after a save keeps it), then the previous
    checkpoint is renamed to ``<folder>_old``, ``<folder>_new`` to ``<folder>`` and ``<folder>_old``
    removed. A process killed at any point leaves one complete checkpoint, the previous or the new one,
    never a model of one step next to a replay buffer of another; :func:`finish_interrupted_save`
    tidies up before a resume. The checkpoint also keeps the run's evaluations as of its step (written from
    ``evaluation``'s lists, not read from the run's ``evaluations.npz``, which a kill may have left half-written;
    empty before the first evaluation) and its ``best_model.zip`` (:func:`run_files`), which a resume puts back:
    a process that trained on after it may have left them half-written, or holding a later evaluation's model.

    ``asked``, when given, asks for a checkpoint out of turn: set (by a signal handler, say), it
    makes the next rollout start save one and is cleared. ``stopping``, when set with it, ends training
    after that checkpoint (``stopped``): at the rollout's first step, which the checkpoint does not hold, so
    a rerun resumes exactly as after a kill.
    """

    def __init__(
        self,
        folder: Path,
        save_freq: int,
        trace: RunTrace,
        evaluation: EvalCallback,
        asked: Flag | None = None,
        stopping: Flag | None = None,
    ):
        super().__init__()
        self.folder, self.save_freq, self.last, self.trace, self.evaluation = folder, save_freq, 0, trace, evaluation
        self.asked, self.stopping = asked, stopping
        #: Whether training stopped at an asked-for checkpoint instead of its budget
        self.stopped = False

    def _on_step(self) -> bool:
        return not self.stopped

    def _on_rollout_start(self) -> None:
        if self.asked is not None and self.asked.is_set():
            self.asked.clear()
            self.save()
            self.stopped = self.stopping is not None and self.stopping.is_set()
            print(f"Checkpoint at {self.num_timesteps} steps, asked for" + (", then stop" if self.stopped else ""), flush=True)
        elif self.num_timesteps - self.last >= self.save_freq:
            self.save()

    def save(self) -> None:
        self.last = self.num_timesteps
        new, old = checkpoint_swap(self.folder)
        shutil.rmtree(new, ignore_errors=True)  # what a process killed while writing it left
        new.mkdir(parents=True)
        self.model.save(new / "model.zip")
        self.model.save_replay_buffer(new / "replay_buffer.pkl")
        self.trace.save(new / "trace.json")
        save_run_state(new / RUN_STATE, self.model, self.evaluation.eval_env)
        for name, path in run_files(self.evaluation).items():
            if name == "evaluations.npz":
                save_evaluations(self.evaluation, new / name)
            elif path.is_file():
                shutil.copyfile(path, new / name)
        for path in (*new.iterdir(), new):
            fsync(path)
        if self.folder.exists():
            os.rename(self.folder, old)
        os.rename(new, self.folder)
        fsync(self.folder.parent)  # the renames
        shutil.rmtree(old, ignore_errors=True)


def run_files(evaluation: EvalCallback) -> dict[str, Path]:
    """
    The run's files that a checkpoint keeps a copy of, by their name in the checkpoint: where ``evaluation`` writes
    ``evaluations.npz`` and ``best_model.zip`` (the run's folder, under rl-zoo3).
    """
    paths = {}
    if evaluation.log_path is not None:
        paths["evaluations.npz"] = Path(f"{evaluation.log_path}.npz")
    if evaluation.best_model_save_path is not None:
        paths["best_model.zip"] = Path(evaluation.best_model_save_path) / "best_model.zip"
    return paths


def save_evaluations(evaluation: EvalCallback, path: Path) -> None:
    """Write ``evaluation``'s evaluations so far to ``path``, as ``EvalCallback`` writes its ``evaluations.npz``."""
    successes = dict(successes=evaluation.evaluations_successes) if evaluation.evaluations_successes else {}
    np.savez(
        path,
        timesteps=evaluation.evaluations_timesteps,
        results=evaluation.evaluations_results,
        ep_lengths=evaluation.evaluations_length,
        **successes,
    )


def fsync(path: Path) -> None:
    """Flush a file's, or a folder's entries', writes to disk."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def restore_run_files(checkpoint: Path, evaluation: EvalCallback, num_timesteps: int) -> None:
    """
    Put back the run's evaluations up to the checkpoint and its best model as of then (:func:`run_files`), in
    ``evaluation`` and in the run's files: ``evaluations.npz`` is rewritten from the restored lists, so a checkpoint
    that comes before the next evaluation keeps them as they are. A checkpoint without its copies (written before
    it kept them) reads the evaluations from the run's file and keeps its best model, except one from after the
    checkpoint (or one that cannot be read), which it removes: its evaluation is taken again.
    """
    from sb3_dsac.dsac.dsac import saved_settings

    paths = run_files(evaluation)
    if "evaluations.npz" in paths:
        saved, run = checkpoint / "evaluations.npz", paths["evaluations.npz"]
        source = saved if saved.is_file() else run
        if source.is_file():
            restore_evaluations(evaluation, source, num_timesteps)
        if evaluation.evaluations_timesteps:  # the run's file as the lists now are, replaced whole
            partial = run.with_suffix(".partial.npz")
            save_evaluations(evaluation, partial)
            os.replace(partial, run)
        else:  # none before the checkpoint
            run.unlink(missing_ok=True)
    if "best_model.zip" in paths:
        best, saved = paths["best_model.zip"], checkpoint / "best_model.zip"
        if saved.is_file():
            shutil.copyfile(saved, best)
        elif best.is_file() and saved_settings(best).get("num_timesteps", math.inf) > num_timesteps:
            best.unlink()


def finish_interrupted_save(checkpoint: Path) -> None:
    """
    Leave ``checkpoint`` holding the run's last complete checkpoint (or nothing) after a kill during
    :meth:`ExactCheckpoint.save`: killed between its two renames, the new checkpoint (complete: the
    renames follow the writes) takes its place; killed while writing it, the previous one stays.
    """
    found = complete_checkpoint(checkpoint)
    if found is not None and found != checkpoint:
        os.rename(found, checkpoint)
    for folder in checkpoint_swap(checkpoint):
        shutil.rmtree(folder, ignore_errors=True)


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
    parser.add_argument("--trace-freq", type=int, default=1000, help="env steps between the trace's records")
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
    finish_interrupted_save(checkpoint)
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
    exact = resuming and (checkpoint / RUN_STATE).is_file()
    if resuming:
        env = model.get_env()
        model = ALGOS[spec["algo"]].load(
            checkpoint / "model.zip", env=env, tensorboard_log=model.tensorboard_log, force_reset=not exact
        )  # an exact resume keeps the saved last observation: its envs are put back where they were
        model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
        evaluation.n_calls = model.num_timesteps // model.n_envs  # it evaluates every eval_freq calls of step()
        restore_run_files(checkpoint, evaluation, model.num_timesteps)
        print(f"Resuming {args.env} {args.variant} seed {args.seed} at {model.num_timesteps} steps", flush=True)
        if not exact:
            print(
                f"{checkpoint} has no {RUN_STATE} (written before checkpoints kept it): the run goes on with fresh "
                "envs and random generators, not exactly as it would have without the stop",
                flush=True,
            )
    remaining = args.n_timesteps - model.num_timesteps
    saved_trace = checkpoint / "trace.json"
    trace = RunTrace(args.trace_freq, json.loads(saved_trace.read_text()) if resuming and saved_trace.is_file() else None)
    saver = ExactCheckpoint(checkpoint, args.checkpoint_freq, trace, evaluation, ASKED, STOPPING)
    saver.last = model.num_timesteps
    resume = [restore_run_state(checkpoint / RUN_STATE, model, evaluation.eval_env)] if exact else []
    callbacks = [*manager.callbacks, trace, *resume, saver]  # the gSDE noise back before a checkpoint is saved
    model.learn(remaining, callback=callbacks, reset_num_timesteps=not resuming, tb_log_name=spec["algo"].upper())
    if saver.stopped:
        print(f"Stopped at {saver.last} steps on SIGINT: a rerun resumes from this checkpoint", flush=True)
        sys.exit(INTERRUPTED)
    trace.save(save_path / "trace.json")
    manager.save_trained_model(model)


def restore_evaluations(evaluation: EvalCallback, path: Path, num_timesteps: int) -> None:
    """
    Put back a resumed run's evaluations up to its checkpoint (the later ones are redone) and the best mean return
    among them, so that ``best_model.zip`` is replaced only by a better evaluation, as without the interruption.
    """
    saved = np.load(path)
    keep = saved["timesteps"] <= num_timesteps
    evaluation.evaluations_timesteps = saved["timesteps"][keep].tolist()
    evaluation.evaluations_results = saved["results"][keep].tolist()
    evaluation.evaluations_length = saved["ep_lengths"][keep].tolist()
    if "successes" in saved.files:  # envs that report is_success
        evaluation.evaluations_successes = saved["successes"][keep].tolist()
    if keep.any():
        means = saved["results"][keep].mean(axis=1)
        evaluation.best_mean_reward, evaluation.last_mean_reward = float(means.max()), float(means[-1])


if __name__ == "__main__":
    main()
