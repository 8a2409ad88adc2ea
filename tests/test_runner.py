"""The runner's queue: waiting workers, stale runs queued again, run locks, finished runs left alone, failures."""

import argparse
import json
import sys
import threading
import time
import zipfile

import numpy as np
import optuna
import pytest

from zoo_scripts.runner import Run, enqueue, open_queue, work

RUNNING, WAITING = optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.WAITING
#: A stand-in for grid_point: writes the run's final model (a zip holding "model")
TRAIN = (
    "import pathlib, sys, zipfile; p = pathlib.Path(sys.argv[1]); p.parent.mkdir(parents=True, exist_ok=True);"
    " zipfile.ZipFile(p, 'w').writestr('data', 'model');"
)


def fake_run(folder, name: str, exit_code: int = 0, seconds: float = 0.0) -> Run:
    """A run whose stand-in trains for ``seconds``, then writes its final model (or exits with ``exit_code``)."""
    run_folder = folder / name / "seed0" / "algo" / "Env-v0_1"
    code = f"import time; time.sleep({seconds}); " + (TRAIN if exit_code == 0 else "import sys;")
    code += f" print('trained', flush=True); sys.exit({exit_code})"
    return Run(f"Env-v0|{name}|0", run_folder, "Env-v0", 100, (sys.executable, "-c", code, str(run_folder / "Env-v0.zip")))


def model_text(path) -> str:
    """What a final model zip holds (TRAIN's "model")."""
    with zipfile.ZipFile(path) as archive:
        return archive.read("data").decode()


def write_model(path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", text)


def queue(storage: str | None, study_name: str = "queue", **kwargs) -> argparse.Namespace:
    defaults = dict(storage=storage, study_name=study_name, join=False, heartbeat_interval=1, grace_period=2, workers=1)
    return argparse.Namespace(**{**defaults, **kwargs})


def states(study: optuna.Study) -> list[tuple[str, str]]:
    """(run key, state) of every trial, in order."""
    return [(t.system_attrs.get("fixed_params", {}).get("point"), t.state.name) for t in study.trials]


def test_a_worker_waits_for_a_run_another_process_trains_then_finds_it_finished(tmp_path):
    run = fake_run(tmp_path, "locked")
    study = open_queue(queue(None))
    assert enqueue(study, [run], {}) == 1
    with run.lock():
        worker = threading.Thread(target=work, args=(study, {run.key: run}.__getitem__, None, 0.2))
        worker.start()
        time.sleep(1.5)
        assert worker.is_alive() and not run.log.exists()  # waiting: not launched
        write_model(run.final_model, "the other process's model")
    worker.join(timeout=30)
    assert model_text(run.final_model) == "the other process's model" and not run.log.exists()  # not trained again
    assert states(study) == [(run.key, "COMPLETE")]
    assert run.status() == "finished"


def test_a_failed_run_is_reported_and_the_worker_goes_on_with_the_next(tmp_path):
    failing, fine = fake_run(tmp_path, "failing", exit_code=3), fake_run(tmp_path, "fine")
    study = open_queue(queue(None))
    assert enqueue(study, [failing, fine], {}) == 2
    runs = {run.key: run for run in (failing, fine)}
    assert work(study, runs.__getitem__, poll=0.1) == [failing.key]
    assert states(study) == [(failing.key, "FAIL"), (fine.key, "COMPLETE")]
    assert "trained" in failing.log.read_text() and fine.final_model.is_file()
    # A failed run is not queued again by the workers, but by the next start of the queueing command
    assert enqueue(study, [failing, fine], {}) == 1


def test_a_stale_run_on_an_rdb_storage_is_queued_again_and_a_waiting_worker_trains_it(tmp_path):
    run = fake_run(tmp_path, "stale")
    args = queue(f"sqlite:///{tmp_path / 'queue.db'}")
    study = open_queue(args)
    assert enqueue(study, [run], {}) == 1
    # A worker takes the run, beats once and is killed: its trial stays RUNNING without a heartbeat
    taken = study.ask()
    study._storage.record_heartbeat(taken._trial_id)
    assert states(study) == [(run.key, "RUNNING")]
    began = time.monotonic()
    assert work(study, {run.key: run}.__getitem__, poll=0.2) == []  # nothing waiting: it waits, then takes the run
    assert time.monotonic() - began < 30
    assert states(open_queue(args)) == [(run.key, "FAIL"), (run.key, "COMPLETE")]
    assert run.final_model.is_file() and run.log.read_text().count("trained") == 1


def test_a_journal_queue_queues_a_killed_workers_run_again_at_the_next_start(tmp_path):
    run, other = fake_run(tmp_path, "killed"), fake_run(tmp_path, "other")
    args = queue(str(tmp_path / "queue.log"))
    study = open_queue(args)
    assert enqueue(study, [run, other], {"runner": "test"}) == 2
    study.ask()  # a worker took the first run and was killed: no heartbeat on a journal file, it stays RUNNING
    assert work(study, {r.key: r for r in (run, other)}.__getitem__, poll=0.1) == []  # the other run, then exits
    assert states(study) == [(run.key, "RUNNING"), (other.key, "COMPLETE")] and not run.final_model.exists()
    # The next start of the queueing command fails that trial and queues its run again
    study = open_queue(args)
    assert enqueue(study, [run, other], {"runner": "test"}) == 1
    assert work(study, {run.key: run}.__getitem__, poll=0.1) == []
    assert states(study) == [(run.key, "FAIL"), (other.key, "COMPLETE"), (run.key, "COMPLETE")]
    assert run.final_model.is_file()


def test_the_learning_benchmark_trains_archives_and_lists_through_the_runner(tmp_path, monkeypatch, capsys):
    import benchmarks.learning as learning

    tiny = learning.Protocol(
        env="Pendulum-v1", n_timesteps=300, seeds=(0,), eval_freq=100, eval_episodes=1, budgets=(300,), checkpoint_freq=100,
        rows={"dsac": learning.Row("dsac", dict(learning_starts=50, policy_kwargs="dict(net_arch=[32])"))},
    )  # fmt: skip
    monkeypatch.setitem(learning.PROTOCOLS, "tiny", tiny)
    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    learning.main(["run", "--protocols", "tiny", "--workers", "1", "-f", str(folder)])
    out = capsys.readouterr().out
    assert "0 of 1 runs finished; 1 to go on 1 workers" in out and "1 runs queued" in out and "1 of 1 runs finished" in out
    run = learning.run_folder(folder, "tiny", "dsac", 0)
    assert run == folder / "tiny" / "Pendulum-v1" / "dsac" / "seed0" / "dsac" / "Pendulum-v1_1"
    assert (run / "Pendulum-v1.zip").is_file() and (run.parents[1] / "point.log").is_file()
    record = json.loads(learning.archive_file("tiny", "dsac", 0).read_text())
    assert record["timesteps"] == [100, 200, 300]
    assert np.allclose(record["results"], np.load(run / "evaluations.npz")["results"])
    learning.main(["list", "--protocols", "tiny", "-f", str(folder)])
    assert capsys.readouterr().out.startswith("tiny dsac 0 finished (archived, commit ")
    learning.main(["run", "--protocols", "tiny", "--workers", "1", "-f", str(folder)])
    assert "1 of 1 runs finished; 0 to go" in capsys.readouterr().out


def test_join_needs_a_shared_storage():
    with pytest.raises(SystemExit, match="--join takes runs from a shared queue: give its --storage"):
        open_queue(queue(None, join=True))


def test_a_run_the_queue_gave_up_while_it_trained_ends_once(tmp_path):
    run = fake_run(tmp_path, "slow", seconds=3)
    study = open_queue(queue(None))
    enqueue(study, [run], {})
    worker = threading.Thread(target=work, args=(study, {run.key: run}.__getitem__, None, 0.2))
    worker.start()
    time.sleep(1.5)
    # Its heartbeat went stale while it trained: failed, and its run queued again (as RetryHeartbeatStaleTrialCallback does)
    study.tell(0, state=optuna.trial.TrialState.FAIL)
    study.enqueue_trial({"point": run.key})
    worker.join(timeout=30)
    assert states(study) == [(run.key, "FAIL"), (run.key, "COMPLETE")]  # the second one found it finished
    assert model_text(run.final_model) == "model" and run.log.read_text().count("trained") == 1


def test_a_truncated_final_model_is_not_finished_and_its_run_is_queued_again(tmp_path):
    """A kill while rl-zoo3 wrote ``<env>.zip`` leaves part of a zip: the run resumes instead of counting as done."""
    run = fake_run(tmp_path, "truncated")
    write_model(run.final_model, "model " * 1000)
    whole = run.final_model.read_bytes()
    run.final_model.write_bytes(whole[: len(whole) // 2])
    assert not run.finished and run.status() == "to do"
    study = open_queue(queue(None))
    assert enqueue(study, [run], {}) == 1
    assert work(study, {run.key: run}.__getitem__, poll=0.1) == [] and model_text(run.final_model) == "model"
    assert run.finished and enqueue(study, [run], {}) == 0


@pytest.mark.parametrize(
    "interval, grace, message",
    [
        (0, 180, "--heartbeat-interval must be at least 1 second, got 0"),
        (60, 60, r"--grace-period must be longer than --heartbeat-interval \(60 s\), got 60"),
        (60, 30, r"--grace-period must be longer than --heartbeat-interval \(60 s\), got 30"),
    ],
)
def test_heartbeat_settings_that_would_fail_live_runs_are_refused_naming_the_option(tmp_path, interval, grace, message):
    with pytest.raises(SystemExit, match=message):
        open_queue(queue(f"sqlite:///{tmp_path / 'queue.db'}", heartbeat_interval=interval, grace_period=grace))


def test_two_workers_on_one_sqlite_file_never_both_take_a_run(tmp_path):
    """
    SQLite ignores the ``FOR UPDATE`` of Optuna's pop: a worker paused between reading the trial as waiting and
    writing it running let another take the same trial (both pops returned True). With the write lock taken at
    the transaction's start, the second waits for the first and reads the trial running.
    """
    import sqlalchemy

    url = f"sqlite:///{tmp_path / 'queue.db'}"
    first, second = open_queue(queue(url)), open_queue(queue(url))  # two processes' storages: two engines
    enqueue(first, [fake_run(tmp_path, "contended")], {})
    trial_id = first.get_trials(deepcopy=False)[0]._trial_id
    at_update, go_on = threading.Event(), threading.Event()

    @sqlalchemy.event.listens_for(first._storage._backend.engine, "before_cursor_execute")
    def pause_before_the_write(connection, cursor, statement, *args):
        if statement.startswith("UPDATE trials SET state") and not at_update.is_set():
            at_update.set()
            go_on.wait(timeout=30)

    popped: dict[str, bool] = {}

    def pop(name: str, study: optuna.Study) -> None:
        popped[name] = study._storage.set_trial_state_values(trial_id, state=RUNNING)

    workers = [threading.Thread(target=pop, args=("first", first))]
    workers[0].start()
    assert at_update.wait(timeout=30)  # the first has read the trial as waiting
    workers.append(threading.Thread(target=pop, args=("second", second)))
    workers[1].start()
    workers[1].join(timeout=1.0)  # without the lock the second pops the trial now
    go_on.set()
    for worker in workers:
        worker.join(timeout=30)
    assert popped == {"first": True, "second": False}


def test_a_database_error_right_after_a_worker_took_a_run_leaves_no_running_trial_behind(tmp_path, monkeypatch):
    """
    A trial left RUNNING without a heartbeat is never found stale: the other workers would wait for it forever
    and the queueing command would never queue its run again. The worker fails it on its way out.
    """
    import sqlalchemy

    import zoo_scripts.runner as runner

    run = fake_run(tmp_path, "dropped")
    args = queue(f"sqlite:///{tmp_path / 'queue.db'}")
    study = open_queue(args)
    assert enqueue(study, [run], {}) == 1

    def dropped_connection(study: optuna.Study, number: int) -> str:
        raise sqlalchemy.exc.OperationalError("SELECT", {}, Exception("server closed the connection unexpectedly"))

    with monkeypatch.context() as patch:
        patch.setattr(runner, "queued_key", dropped_connection)
        with pytest.raises(sqlalchemy.exc.OperationalError):
            work(study, {run.key: run}.__getitem__, poll=0.1)
    assert states(study) == [(run.key, "FAIL")]
    worker = threading.Thread(target=work, args=(study, {run.key: run}.__getitem__, None, 0.1))
    worker.start()  # another worker does not wait for a running trial: there is none
    worker.join(timeout=30)
    assert not worker.is_alive() and enqueue(study, [run], {}) == 1


def test_a_heartbeat_the_database_refused_once_does_not_give_a_training_run_up(tmp_path, monkeypatch):
    """Optuna's heartbeat thread ends at its first error: the run was queued again after the grace period."""
    run = fake_run(tmp_path, "beating", seconds=5)
    study = open_queue(queue(f"sqlite:///{tmp_path / 'queue.db'}"))
    assert enqueue(study, [run], {}) == 1
    record, calls = study._storage.record_heartbeat, []

    def refused_once(trial_id: int) -> None:
        calls.append(trial_id)
        if len(calls) == 2:
            raise optuna.exceptions.StorageInternalError("An exception is raised during the commit.")
        record(trial_id)

    monkeypatch.setattr(study._storage, "record_heartbeat", refused_once)
    assert work(study, {run.key: run}.__getitem__, poll=0.2) == []
    assert states(study) == [(run.key, "COMPLETE")] and len(calls) >= 4  # beats went on after the refused one


def test_an_archive_on_a_file_system_without_flock_is_refused_naming_the_folder(tmp_path, monkeypatch):
    """Some network file systems answer ``flock`` with ENOLCK: the worker stops with a message, not a bare errno."""
    import errno

    import zoo_scripts.runner as runner

    run = fake_run(tmp_path, "nfs")
    study = open_queue(queue(None))
    assert enqueue(study, [run], {}) == 1

    def no_locks(descriptor: int, operation: int) -> None:
        raise OSError(errno.ENOLCK, "No locks available")

    with monkeypatch.context() as patch:
        patch.setattr(runner.fcntl, "flock", no_locks)
        with pytest.raises(OSError, match=r"Env-v0\|nfs\|0: the file system of .*nfs.* takes no flock locks") as raised:
            work(study, {run.key: run}.__getitem__, poll=0.1)
    assert raised.value.errno == errno.ENOLCK and "-f" in str(raised.value)
    assert states(study) == [(run.key, "FAIL")] and not run.log.exists()  # nothing trained, nothing left RUNNING
