"""The runner's queue: waiting workers, stale runs queued again, run locks, finished runs left alone, failures."""

import argparse
import json
import sys
import threading
import time

import numpy as np
import optuna
import pytest

from zoo_scripts.runner import Run, enqueue, open_queue, work

RUNNING, WAITING = optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.WAITING
#: A stand-in for grid_point: writes the run's final model
TRAIN = "import pathlib, sys; p = pathlib.Path(sys.argv[1]); p.parent.mkdir(parents=True); p.write_text('model');"


def fake_run(folder, name: str, exit_code: int = 0) -> Run:
    run_folder = folder / name / "seed0" / "algo" / "Env-v0_1"
    code = (TRAIN if exit_code == 0 else "import sys;") + f" print('trained', flush=True); sys.exit({exit_code})"
    return Run(f"Env-v0|{name}|0", run_folder, "Env-v0", 100, (sys.executable, "-c", code, str(run_folder / "Env-v0.zip")))


def queue(storage: str | None, study_name: str = "queue", **kwargs) -> argparse.Namespace:
    defaults = dict(storage=storage, study_name=study_name, join=False, heartbeat_interval=1, grace_period=1, workers=1)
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
        run.final_model.parent.mkdir(parents=True)
        run.final_model.write_text("the other process's model")
    worker.join(timeout=30)
    assert run.final_model.read_text() == "the other process's model" and not run.log.exists()  # not trained again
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
    run = fake_run(tmp_path, "slow")
    run = Run(
        run.key,
        run.folder,
        run.env_id,
        run.n_timesteps,
        (sys.executable, "-c", "import time; time.sleep(3);" + TRAIN, *run.command[3:]),
    )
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
    assert run.final_model.read_text() == "model" and run.log.read_text().count("python") == 0
