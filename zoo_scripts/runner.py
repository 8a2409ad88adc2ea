"""
The experiment runner of ``zoo_scripts/grid.py`` and ``benchmarks/learning.py``: a run, its folder, status,
lock and launch, and workers that take runs from an Optuna storage used as a work queue.

A :class:`Run` is one ``python -m zoo_scripts.grid_point`` process that trains one point (a grid's env,
variant and seed, or a protocol's row and seed) in its rl-zoo3 run folder
``<point folder>/<algo>/<env>_1/``. It is finished when its final model ``<env>.zip`` is there (or its
archive record is), part-way when it has a checkpoint (``checkpoint/model.zip``, see :func:`complete_checkpoint`:
grid_point resumes from it), to do otherwise. The point folder holds its log and ``run.lock``, which the worker that
trains the run holds (and hands to the training process) for as long as it trains it: a run is never trained by two
processes at once, whatever the queue says.

The queue is an Optuna study: every run to do is enqueued once as a trial (its key in ``fixed_params``),
and each worker takes the next waiting trial through ``study.ask``, which pops it atomically (on SQLite with
:func:`write_locked_transactions`). With an RDB storage (``sqlite:///...``, ``postgresql+psycopg://...``) the
worker records a heartbeat as soon as it holds a run and every ``heartbeat_interval`` seconds after (see
:func:`heartbeat`); a trial without a heartbeat for ``grace_period`` seconds (its worker was killed, its node
died) is failed by the next worker that looks and queued again (Optuna's ``RetryHeartbeatStaleTrialCallback``),
and the worker that takes it resumes the run from its last checkpoint. A worker that finds no waiting run while
runs are still running waits for them, so the surviving workers finish a killed worker's run.

A journal file (``--storage <file>.log``) has no heartbeats: a killed worker's trial stays RUNNING, the
other workers finish the waiting runs and exit, and the next start of the command that queues (without
``--join``) fails that trial and queues its run again (its ``run.lock`` keeps it from being trained twice if
that worker was in fact still running). Without ``--storage`` the queue lives in memory, in the one
process whose threads are its workers: a killed worker is that process, and the next start queues every
unfinished run again from the run folders.

Ctrl-C stops the workers cleanly: each running run writes a checkpoint and stops, and the next start resumes it.
"""

import argparse
import errno
import fcntl
import json
import os
import signal
import socket
import subprocess
import threading
import time
import warnings
import zipfile
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna

ROOT = Path(__file__).resolve().parent.parent
WAITING, RUNNING = optuna.trial.TrialState.WAITING, optuna.trial.TrialState.RUNNING
#: The study attribute that names what queued the study's runs and with which settings
QUEUE_ATTR = "runs"


def with_repository_on_path() -> dict[str, str]:
    """The environment with this repository first on ``PYTHONPATH``, so that ``-m zoo_scripts.<name>`` runs from any folder."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))


def code_commit() -> str:
    """
    The commit of this checkout's code (its short hash, ``+modified`` where tracked files differ from it), the
    label of the runs it trains; ``unknown`` outside a git checkout.
    """
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0 or not head.stdout.strip():
        return "unknown"
    modified = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "HEAD", "--"], capture_output=True)
    return head.stdout.strip() + ("+modified" if modified.returncode else "")


def checkpoint_swap(checkpoint: Path) -> tuple[Path, Path]:
    """
    Where grid_point writes a run's next checkpoint (``<checkpoint>_new``) and where it moves the previous one
    (``<checkpoint>_old``) while the new one takes its place.
    """
    return checkpoint.with_name(checkpoint.name + "_new"), checkpoint.with_name(checkpoint.name + "_old")


def complete_checkpoint(checkpoint: Path) -> Path | None:
    """
    The folder with a run's last complete checkpoint: ``checkpoint`` when it holds a ``model.zip``; after a kill
    between the two renames of grid_point's swap (``checkpoint`` moved to ``<checkpoint>_old``), the new one,
    complete since the swap starts only after its last write; None without one.
    """
    if checkpoint.exists():
        return checkpoint if (checkpoint / "model.zip").is_file() else None
    new, old = checkpoint_swap(checkpoint)
    if not old.exists():
        return None  # never saved, or killed while writing the first checkpoint
    return new if new.exists() else old


@dataclass(frozen=True)
class Run:
    """One training run: its queue key, its rl-zoo3 run folder, and the ``zoo_scripts.grid_point`` command that trains it."""

    #: The run's name in the queue, ``|``-separated (``<env>|<variant>|<seed>``, ``<protocol>|<row>|<seed>``)
    key: str
    #: The rl-zoo3 run folder, ``<point folder>/<algo>/<env>_1``
    folder: Path
    env_id: str
    n_timesteps: int
    command: tuple[str, ...]
    #: The log's file name in the point folder
    log_name: str = "grid_point.log"
    #: A file whose presence also marks the run finished (the learning benchmark's archive), or None
    archive: Path | None = None

    @property
    def point_folder(self) -> Path:
        return self.folder.parents[1]

    @property
    def log(self) -> Path:
        return self.point_folder / self.log_name

    @property
    def final_model(self) -> Path:
        return self.folder / f"{self.env_id}.zip"

    @property
    def trained(self) -> bool:
        """
        Its final model is there, a whole zip: a process killed while rl-zoo3 wrote it leaves a truncated one, and
        the run resumes from its checkpoint.
        """
        return zipfile.is_zipfile(self.final_model)

    @property
    def finished(self) -> bool:
        """The run ended (:attr:`trained`) or its record is archived."""
        return self.trained or (self.archive is not None and self.archive.is_file())

    def checkpoint_step(self) -> int | None:
        """The env step of the run's last checkpoint (``num_timesteps`` in its ``model.zip``), None without one."""
        found = complete_checkpoint(self.folder / "checkpoint")
        if found is None:
            return None
        with zipfile.ZipFile(found / "model.zip") as archive:
            return int(json.loads(archive.read("data"))["num_timesteps"])

    def status(self) -> str:
        """
        ``finished``, ``part-way: ...`` (how far it got, its last evaluation's mean return, where it resumes) or
        ``to do``.
        """
        if self.finished:
            return "finished"
        if not (self.folder / "evaluations.npz").is_file():
            return "to do"
        evaluations = np.load(self.folder / "evaluations.npz")
        evaluated, last = int(evaluations["timesteps"][-1]), float(np.mean(evaluations["results"][-1]))
        checkpoint = self.checkpoint_step()
        resumes = f"resumes from its checkpoint at {checkpoint:,}" if checkpoint is not None else "restarts (no checkpoint)"
        return f"part-way: evaluated to {evaluated:,} of {self.n_timesteps:,} steps (return {last:.1f} there), {resumes}"

    @contextmanager
    def lock(self, poll: float = 5.0) -> Iterator[int]:
        """
        Hold the run's ``run.lock`` (an exclusive ``flock``), waiting while another process holds it; yields its
        descriptor, which :meth:`launch` hands to the training process so that the lock outlives a killed worker
        for as long as that process trains. The file names its last holder (pid and host).
        """
        self.point_folder.mkdir(parents=True, exist_ok=True)
        descriptor = os.open(self.point_folder / "run.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            told = False
            while True:
                try:
                    fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if not told:
                        holder = os.pread(descriptor, 200, 0).decode().strip()
                        print(f"{self.key}: another process trains it ({holder}); waiting for it", flush=True)
                        told = True
                    time.sleep(poll)
                except OSError as error:
                    if error.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                        raise
                    raise OSError(
                        error.errno,
                        f"{self.key}: the file system of {self.point_folder} takes no flock locks ({error.strerror}), "
                        "which keep two workers off one run; put the archive (-f) on a local or lock-capable file system",
                    ) from error
            os.ftruncate(descriptor, 0)
            os.pwrite(descriptor, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0)
            yield descriptor
        finally:
            os.close(descriptor)

    def launch(self, lock: int | None = None, stop: threading.Event | None = None, poll: float = 1.0) -> int:
        """
        Train the run to its budget in a fresh interpreter, appending to its log; the exit status. When ``stop`` is
        set while it trains (the worker was interrupted), the process gets a SIGINT, on which grid_point writes a
        checkpoint and exits with :data:`INTERRUPTED`.
        """
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "a") as output:
            process = subprocess.Popen(
                self.command,
                stdout=output,
                stderr=subprocess.STDOUT,
                env=with_repository_on_path(),
                pass_fds=() if lock is None else (lock,),
            )
            asked = False
            while True:
                try:
                    return process.wait(timeout=poll)
                except subprocess.TimeoutExpired:
                    if stop is not None and stop.is_set() and not asked:
                        process.send_signal(signal.SIGINT)  # a terminal's Ctrl-C sent it one too: grid_point takes the first
                        asked = True


class QueueError(SystemExit):
    """A storage or study that cannot serve as this queue: the message names the problem."""


class RunFailed(Exception):
    """A run's training process exited with an error."""


#: grid_point's exit status after a SIGINT (128 + 2, a shell's): it wrote a checkpoint and stopped before its budget
INTERRUPTED = 130


class RunInterrupted(Exception):
    """A run's training process stopped on a SIGINT (Ctrl-C, or its worker's), with a checkpoint to resume from."""


def add_queue_arguments(parser: argparse.ArgumentParser, study_name: str) -> None:
    """The queue's command-line options (``--storage``, ``--study-name``, ``--join``, heartbeat), shared by its users."""
    parser.add_argument(
        "--storage", default=None, help="shared Optuna storage: an SQLAlchemy URL or a journal .log file (default: in memory)"
    )
    parser.add_argument("--study-name", default=study_name, help="the queue's study in --storage")
    parser.add_argument("--join", action="store_true", help="only take runs from the shared queue (other machines)")
    parser.add_argument("--heartbeat-interval", type=int, default=60, help="RDB storages: seconds between heartbeats")
    parser.add_argument(
        "--grace-period", type=int, default=180, help="RDB storages: seconds without a heartbeat before a run is queued again"
    )


def open_queue(args: argparse.Namespace) -> optuna.Study:
    """The study of ``args.storage`` (created if new); a :class:`QueueError` naming the problem if it cannot be opened."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    # The workers record their trials' heartbeats themselves, as study.optimize does
    warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")
    if args.heartbeat_interval < 1:
        raise QueueError(f"--heartbeat-interval must be at least 1 second, got {args.heartbeat_interval}")
    if args.grace_period <= args.heartbeat_interval:
        raise QueueError(
            f"--grace-period must be longer than --heartbeat-interval ({args.heartbeat_interval} s), got"
            f" {args.grace_period}: a running run would be queued again between two of its heartbeats"
        )
    storage: Any
    if args.storage is None:
        if args.join:
            raise QueueError("--join takes runs from a shared queue: give its --storage")
        storage = optuna.storages.InMemoryStorage()
    elif args.storage.endswith(".log"):
        Path(args.storage).parent.mkdir(parents=True, exist_ok=True)
        storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(args.storage))
    else:
        storage = rdb_storage(args.storage, args.heartbeat_interval, args.grace_period)
    return optuna.create_study(storage=storage, study_name=args.study_name, load_if_exists=True)


def rdb_storage(url: str, heartbeat_interval: int, grace_period: int) -> optuna.storages.RDBStorage:
    """An RDB storage with heartbeats whose stale trials are queued again; connecting gives up after 10 seconds."""
    import sqlalchemy

    try:
        parsed = sqlalchemy.engine.make_url(url)
    except sqlalchemy.exc.ArgumentError as error:
        raise QueueError(f"--storage {url!r} is neither an SQLAlchemy URL nor a journal .log file: {error}") from None
    shown = parsed.render_as_string(hide_password=True)
    engine_kwargs = {} if parsed.get_backend_name() == "sqlite" else dict(connect_args=dict(connect_timeout=10))
    # Optuna 4.9 renamed RetryFailedTrialCallback (which queues a stale trial's copy again)
    retry = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None) or optuna.storages.RetryFailedTrialCallback
    try:
        storage = optuna.storages.RDBStorage(
            url,
            engine_kwargs=engine_kwargs,
            heartbeat_interval=heartbeat_interval,
            grace_period=grace_period,
            heartbeat_stale_trial_callback=retry(),
        )
    except (sqlalchemy.exc.SQLAlchemyError, ImportError) as error:
        cause = str(getattr(error, "orig", None) or error).strip().splitlines()
        raise QueueError(f"cannot open the storage {shown}: {cause[0] if cause else type(error).__name__}") from None
    if parsed.get_backend_name() == "sqlite":
        write_locked_transactions(storage.engine)
    return storage


def write_locked_transactions(engine: Any) -> None:
    """
    Make every transaction of an SQLite ``engine`` take the database's write lock when it begins (``BEGIN
    IMMEDIATE``, SQLAlchemy's recipe for pysqlite). SQLite ignores the ``SELECT ... FOR UPDATE`` with which
    Optuna pops a waiting trial, and pysqlite begins a transaction only at its first write, so two workers could
    both read a trial as waiting and both take it; with the lock taken first the second one reads it running.
    """
    import sqlalchemy

    @sqlalchemy.event.listens_for(engine, "connect")
    def no_implicit_begin(connection: Any, record: Any) -> None:
        connection.isolation_level = None  # pysqlite emits no BEGIN of its own

    @sqlalchemy.event.listens_for(engine, "begin")
    def begin_immediate(connection: Any) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE")

    engine.dispose()  # the connections opened before (creating the tables) are reopened with the listeners


def queued_key(study: optuna.Study, number: int) -> str | None:
    """The run key that trial ``number`` was queued with, None for a trial that no run was queued as."""
    trial = next(t for t in study.get_trials(deepcopy=False) if t.number == number)
    return trial.system_attrs.get("fixed_params", {}).get("point")


def heals(study: optuna.Study) -> bool:
    """Whether the study's storage records heartbeats (then stale trials are failed and queued again)."""
    from optuna.storages._heartbeat import is_heartbeat_enabled  # what study.optimize asks before it fails stale trials

    return is_heartbeat_enabled(study._storage)


def enqueue(study: optuna.Study, runs: list[Run], settings: dict[str, Any]) -> int:
    """
    Enqueue every run that is not finished and not waiting or running in the study, after checking that the
    study is this queue's (its runs were queued with the same ``settings``); the number queued. Run by the
    command that queues, not by joining workers. On a storage without heartbeats the RUNNING trials are taken as
    lost (their workers were killed) and queued again.
    """
    check_study(study, settings)
    study.set_user_attr(QUEUE_ATTR, settings)
    if heals(study):
        optuna.storages.fail_stale_trials(study)
    else:
        for trial in study.get_trials(deepcopy=False, states=(RUNNING,)):
            study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
            print(f"{queued_key(study, trial.number)}: left running by a worker that is gone; marked failed", flush=True)
    trials = study.get_trials(deepcopy=False, states=(WAITING, RUNNING))
    active = {t.system_attrs.get("fixed_params", {}).get("point") for t in trials}
    todo = [run for run in runs if run.key not in active and not run.finished]
    for run in todo:
        study.enqueue_trial({"point": run.key})
    return len(todo)


def check_study(study: optuna.Study, settings: dict[str, Any]) -> None:
    """A :class:`QueueError` if the study holds other trials than this queue's runs (another grid's, a tuning study's)."""
    queued = study.user_attrs.get(QUEUE_ATTR)
    if queued is None and study.get_trials(deepcopy=False):
        raise QueueError(
            f"study {study.study_name!r} holds trials that are not queued runs (a tuning study?): give another --study-name"
        )
    if queued is not None and queued != settings:
        differ = sorted(k for k in {*queued, *settings} if queued.get(k) != settings.get(k))
        theirs = ", ".join(f"{k}={queued.get(k)!r}" for k in differ)
        ours = ", ".join(f"{k}={settings.get(k)!r}" for k in differ)
        raise QueueError(
            f"study {study.study_name!r} holds the runs of another grid ({theirs}; this one: {ours}):"
            " give another --study-name, or the same settings"
        )


@contextmanager
def heartbeat(study: optuna.Study, trial_id: int) -> Iterator[None]:
    """
    Record the trial's heartbeat now and every ``heartbeat_interval`` seconds until the block ends (on a storage
    with heartbeats; otherwise nothing). As study.optimize's heartbeat thread, except that a beat the database
    refused (a dropped connection, a locked SQLite file) is retried at the next one: Optuna's thread ends on the
    first error, and the queue would give up a run that trains on.
    """
    if not heals(study):
        yield
        return
    storage, done = study._storage, threading.Event()
    storage.record_heartbeat(trial_id)  # at once: a RUNNING trial without any heartbeat is never found stale

    def beat() -> None:
        while not done.wait(storage.get_heartbeat_interval()):
            try:
                storage.record_heartbeat(trial_id)
            except Exception as error:  # the next beat tries again
                print(f"trial {trial_id}: heartbeat not recorded ({type(error).__name__}: {error}); retrying", flush=True)

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


def work(
    study: optuna.Study,
    resolve: Callable[[str], Run],
    on_finished: Callable[[Run], None] | None = None,
    poll: float = 5.0,
    stop: threading.Event | None = None,
) -> list[str]:
    """
    One worker: take waiting runs and train each to its end (resuming from its checkpoint) until no run is
    waiting and, on a storage with heartbeats, none is running elsewhere either (a running one may go stale and
    come back to the queue). A finished run is not trained again. Once ``stop`` is set the worker takes no other
    run, and its running one is asked to write a checkpoint and stop (its trial fails, so that the next start of
    the queueing command queues it again). Returns the keys of the runs that failed.
    """
    study = optuna.load_study(study_name=study.study_name, storage=study._storage)  # this thread's own
    failed: list[str] = []
    while stop is None or not stop.is_set():
        if heals(study):
            optuna.storages.fail_stale_trials(study)
        if not study.get_trials(deepcopy=False, states=(WAITING,)):
            if heals(study) and study.get_trials(deepcopy=False, states=(RUNNING,)):
                time.sleep(poll)
                continue
            return failed
        trial = study.ask()  # pops the next waiting trial (atomically: on SQLite see rdb_storage)
        state = optuna.trial.TrialState.FAIL
        try:
            with heartbeat(study, trial._trial_id):
                key = queued_key(study, trial.number)
                if key is None:  # another worker took the last waiting run first: this trial holds none
                    state = optuna.trial.TrialState.PRUNED
                    continue
                trial.set_user_attr("point", key)
                try:
                    train(resolve(key), poll, on_finished, stop)
                    state = optuna.trial.TrialState.COMPLETE
                except RunFailed as error:
                    print(error, flush=True)
                    failed.append(key)
                except RunInterrupted as error:
                    print(error, flush=True)
                if next(t for t in study.get_trials(deepcopy=False) if t.number == trial.number).state != RUNNING:
                    # The queue gave this trial up while the run trained (no heartbeat for a grace period: an
                    # unreachable database, a suspended node) and queued the run again; its lock kept the next
                    # worker off it until now
                    print(f"{key}: the queue gave it up while it trained; the worker that took it finds it done", flush=True)
        finally:  # also when the worker itself fails: the trial never stays RUNNING behind it
            value = 0.0 if state == optuna.trial.TrialState.COMPLETE else None
            study.tell(trial, value, state=state, skip_if_finished=True)
    return failed


def train(run: Run, poll: float, on_finished: Callable[[Run], None] | None, stop: threading.Event | None = None) -> None:
    """
    Train a run to its end under its lock, unless it is finished; a :class:`RunFailed` if its process fails, a
    :class:`RunInterrupted` if it stopped at a checkpoint on a SIGINT.
    """
    with run.lock(poll) as lock:
        if run.finished:
            print(f"{run.key}: finished already", flush=True)
            return
        resumes = run.checkpoint_step()
        print(f"{run.key}: training" + (f", resuming at {resumes:,} steps" if resumes else ""), flush=True)
        code = run.launch(lock, stop)
    if code in (INTERRUPTED, -signal.SIGINT):  # -SIGINT: stopped before grid_point could take the signal
        raise RunInterrupted(f"{run.key}: interrupted; the next start resumes it from its last checkpoint")
    if code != 0:
        raise RunFailed(f"{run.key}: failed (exit status {code}, see {run.log})")
    if on_finished is not None:
        on_finished(run)
    print(f"{run.key}: finished", flush=True)


@contextmanager
def taking_sigint() -> Iterator[None]:
    """
    SIGINT raises ``KeyboardInterrupt`` inside the block, also where the process started with it ignored (Python
    keeps an inherited SIG_IGN, as a non-interactive shell's ``&`` sets it); the handler before is put back after.
    Only the main thread takes signals: elsewhere the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run_queue(
    args: argparse.Namespace,
    runs: list[Run],
    settings: dict[str, Any],
    resolve: Callable[[str], Run],
    on_finished: Callable[[Run], None] | None = None,
) -> list[str]:
    """
    Queue ``runs`` (unless ``args.join``) and train queued runs on ``args.workers`` local workers (threads, each
    running one training process at a time; none: only queue); ``resolve`` makes the run of a queued key (which an
    earlier call may have queued). Returns the keys of the runs that failed.

    Ctrl-C (a SIGINT) stops the workers: each asks its training process for a checkpoint and waits for it to stop
    (grid_point writes it at its next rollout start), then exits with status :data:`INTERRUPTED`. (A terminal's
    Ctrl-C reaches the training processes too; the worker's SIGINT is for a ``kill -INT`` of the worker alone.)
    The workers take SIGINT even where their process was started with it ignored, as a non-interactive shell starts
    a background job (``nohup ... &``, a batch script's ``&``).
    """
    study = open_queue(args)
    if args.join:
        check_study(study, settings)
    else:
        print(f"{enqueue(study, runs, settings)} runs queued", flush=True)
    if args.workers < 1:
        return []
    stop = threading.Event()
    # Waiting workers look for stale runs as often as heartbeats beat (at least every 5 seconds)
    poll = float(min(args.heartbeat_interval, 5))
    with taking_sigint(), ThreadPoolExecutor(args.workers) as pool:
        futures = [pool.submit(work, study, resolve, on_finished, poll, stop) for _ in range(args.workers)]
        try:
            results = [future.result() for future in futures]
        except KeyboardInterrupt:
            stop.set()
            print("Interrupted: the running runs write a checkpoint and stop; the next start resumes them", flush=True)
            while True:
                try:
                    wait(futures)
                    break
                except KeyboardInterrupt:
                    print("Still waiting for the runs' checkpoints (kill -9 the training processes to drop them)", flush=True)
            raise SystemExit(INTERRUPTED) from None
    return [key for failed in results for key in failed]
