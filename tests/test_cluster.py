"""
The runner's queue on a real PostgreSQL server, as on a cluster (``docs/guides/cluster.md``): worker processes
that share one study, one of them killed outright; rl-zoo3's tuning from two workers; bad storages and studies.

The server is a throwaway one: ``initdb`` in a temporary folder, run as an unprivileged user, on a free port of
127.0.0.1. Without PostgreSQL's server binaries the tests skip, unless ``CI`` is set (then they fail).
"""

import json
import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_dsac.zoo import convert_dsac_params
from tests.grid_runs import assert_same_run, outcome, run_folder
from zoo_scripts.runner import with_repository_on_path

#: A grid of four short runs (checkpoints every 100 steps) whose workers beat every second and give a run up after 3
GRID = [sys.executable, "-m", "zoo_scripts.grid", "--variants", "dsac-t", "exp-adaptive", "--seeds", "0", "1",
        "--envs", "Pendulum-v1", "-n", "400", "--eval-freq", "100", "--eval-episodes", "1", "--checkpoint-freq", "100",
        "-params", "learning_starts:50", "policy_kwargs:dict(net_arch=[32])",
        "--heartbeat-interval", "1", "--grace-period", "3"]  # fmt: skip
POINTS = [("dsac-t", 0), ("dsac-t", 1), ("exp-adaptive", 0), ("exp-adaptive", 1)]


def server_binaries() -> Path | None:
    """The folder of ``initdb`` and ``pg_ctl``: on ``PATH``, else Debian's newest ``/usr/lib/postgresql/<version>/bin``."""
    found = shutil.which("pg_ctl")
    if found and shutil.which("initdb"):
        return Path(found).resolve().parent
    versions = sorted(Path("/usr/lib/postgresql").glob("*/bin/pg_ctl"), key=lambda p: int(p.parts[-3].split(".")[0]))
    return versions[-1].parent if versions else None


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def postgres():
    """A PostgreSQL server of its own: yields the SQLAlchemy URL of its ``postgres`` database (user ``runs``)."""
    binaries = server_binaries()
    if binaries is None:
        message = "PostgreSQL's server binaries (initdb, pg_ctl) are not installed (Debian: apt-get install postgresql)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    folder = Path(tempfile.mkdtemp(prefix="sb3-dsac-postgres-"))
    # The server refuses to run as root: as root, run it as the postgres user (or nobody)
    user: dict[str, int] = {}
    if os.geteuid() == 0:
        entry = next(pwd.getpwnam(name) for name in ("postgres", "nobody") if name in {e.pw_name for e in pwd.getpwall()})
        user = dict(user=entry.pw_uid, group=entry.pw_gid)
        os.chown(folder, entry.pw_uid, entry.pw_gid)
    (folder / "password").write_text("secret\n")
    port, data = free_port(), folder / "data"
    run = dict(check=True, capture_output=True, text=True, cwd=folder, **user)
    subprocess.run([binaries / "initdb", "-D", data, "-U", "runs", "--pwfile", folder / "password",
                    "--auth=scram-sha-256", "--no-locale", "-E", "UTF8", "--no-sync"], **run)  # fmt: skip
    options = f"-p {port} -k {folder} -c listen_addresses=127.0.0.1 -c fsync=off"
    subprocess.run([binaries / "pg_ctl", "-D", data, "-l", folder / "server.log", "-w", "-o", options, "start"], **run)
    try:
        yield f"postgresql+psycopg://runs:secret@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([binaries / "pg_ctl", "-D", data, "-m", "immediate", "stop"], **{**run, "check": False})
        shutil.rmtree(folder, ignore_errors=True)


def call(command: list[str], **kwargs) -> subprocess.CompletedProcess:
    """Run a command with this checkout first on the path; its output as text."""
    return subprocess.run(command, capture_output=True, text=True, env=with_repository_on_path(), **kwargs)


def start(command: list[str], output: Path, **kwargs) -> subprocess.Popen:
    """A process of its own session (killing its group kills it and its training process, as a node's death does)."""
    with open(output, "w") as log:
        return subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, env=with_repository_on_path(), start_new_session=True, **kwargs
        )


def test_three_workers_on_postgresql_finish_a_killed_workers_run_from_its_checkpoint(tmp_path, postgres):
    shared = ["-f", str(tmp_path / "grid"), "--storage", postgres, "--study-name", "killed"]
    queued = call([*GRID, *shared, "--workers", "0"])
    assert queued.returncode == 0 and "4 runs queued" in queued.stdout, queued.stdout + queued.stderr
    workers = [start([*GRID, *shared, "--join", "--workers", "1"], tmp_path / f"worker{i}.log") for i in range(3)]
    # Kill the worker (and its training process) that holds a run past its first checkpoint but not finished
    deadline, victim = time.monotonic() + 300, None
    while victim is None and time.monotonic() < deadline:
        for variant, seed in POINTS:
            run = run_folder(tmp_path / "grid", variant, seed)
            lock = run.parents[1] / "run.lock"
            if (run / "checkpoint" / "model.zip").is_file() and not (run / "Pendulum-v1.zip").is_file() and lock.is_file():
                holder = int(lock.read_text().split()[0])
                victim = next(((w, variant, seed) for w in workers if w.pid == holder), None)
                if victim:
                    break
        time.sleep(0.1)
    assert victim is not None, "no worker was part-way through a run"
    killed, variant, seed = victim
    os.killpg(killed.pid, signal.SIGKILL)
    killed_at, killed_clock = time.monotonic(), time.time()
    deadline = killed_at + 300  # for the survivors to finish, however long the search for a victim took
    log = run_folder(tmp_path / "grid", variant, seed).parents[1] / "grid_point.log"
    resumed_at = None
    while any(w.poll() is None for w in workers if w is not killed) and time.monotonic() < deadline:
        if resumed_at is None and "Resuming" in log.read_text():
            resumed_at = time.monotonic()
        time.sleep(0.2)
    resumed_at = resumed_at or (time.monotonic() if "Resuming" in log.read_text() else None)
    for worker in workers:
        worker.wait(timeout=60)
    for index, worker in enumerate(workers):
        assert worker is killed or worker.returncode == 0, (tmp_path / f"worker{index}.log").read_text()[-3000:]

    # Every run ended exactly once with its final model and every evaluation; the killed one resumed once
    for point in POINTS:
        run = run_folder(tmp_path / "grid", *point)
        text = (run.parents[1] / "grid_point.log").read_text()
        assert (run / "Pendulum-v1.zip").is_file() and text.count("Saving to") == 1, point
        assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [100, 200, 300, 400]
        assert text.count("Resuming") == (point == (variant, seed)), point
    resumed_step = int(re.search(r"Resuming Pendulum-v1 \S+ seed \d at (\d+) steps", log.read_text()).group(1))
    assert resumed_step in (100, 200, 300)
    study = optuna.load_study(storage=postgres, study_name="killed")
    complete = [t.user_attrs["point"] for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert sorted(complete) == sorted(f"Pendulum-v1|{v}|{s}" for v, s in POINTS)  # each once: no duplicate
    stale = [t for t in study.trials if t.state == optuna.trial.TrialState.FAIL]
    assert [t.user_attrs["point"] for t in stale] == [f"Pendulum-v1|{variant}|{seed}"]
    assert resumed_at is not None and resumed_at - killed_at < 120

    # The resumed run trained exactly as the same run uninterrupted: every evaluation (before the checkpoint and
    # after it), the same steps and updates, the same final networks
    alone = tmp_path / "alone"
    point = ["--variants", variant, "--seeds", str(seed), "-f", str(alone), "--workers", "1"]
    assert call([*GRID, *point]).returncode == 0
    assert_same_run(outcome(run_folder(tmp_path / "grid", variant, seed)), outcome(run_folder(alone, variant, seed)))
    requeued = stale[0].datetime_complete.timestamp() - killed_clock  # when a survivor failed the trial, to queue it again
    figures = dict(queued=4, killed=1, resumed=1, finished=len(complete), duplicates=len(complete) - len(set(complete)),
                   resumed_from_step=resumed_step, seconds_from_kill_to_requeue=round(requeued, 1),
                   seconds_from_kill_to_resume=round(resumed_at - killed_at, 1))  # fmt: skip
    print("killed-worker figures:", json.dumps(figures))


def tuning(storage: str, study: str, n_trials: int, log_path: str) -> list[str]:
    # The policy_kwargs do not reach the trials: the sampled net_arch replaces them (as for --algo sac)
    return [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "dsac", "--env", "Pendulum-v1", "-n", "300", "-f", "logs",
        "-optimize", "--n-trials", str(n_trials), "--n-jobs", "1", "--sampler", "random", "--pruner", "median",
        "--storage", storage, "--study-name", study, "--eval-episodes", "1", "--n-evaluations", "2",
        "--optimization-log-path", log_path, "--num-threads", "1", "-params", "learning_starts:50",
        "policy_kwargs:dict(net_arch=[32])", "--no-optim-plots",
    ]  # fmt: skip


def test_two_rl_zoo3_tuning_workers_share_one_postgresql_study_and_its_best_trial_replays(tmp_path, postgres):
    # The schema and the study first, as Optuna advises before starting parallel workers
    optuna.create_study(storage=postgres, study_name="tuning", direction="maximize")
    workers = [start(tuning(postgres, "tuning", 2, f"opt{i}"), tmp_path / f"tuner{i}.log", cwd=tmp_path) for i in range(2)]
    for i, worker in enumerate(workers):
        assert worker.wait(timeout=600) == 0, (tmp_path / f"tuner{i}.log").read_text()[-3000:]
    study = optuna.load_study(storage=postgres, study_name="tuning")
    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    assert sorted(t.number for t in study.trials) == [0, 1, 2, 3] and all(t.state in done for t in study.trials)

    best = study.best_trial
    replay = [sys.executable, "-m", "rl_zoo3.train", "--algo", "dsac", "--env", "Pendulum-v1", "-n", "120",
              "-f", "replay", "--num-threads", "1", "--storage", postgres, "--study-name", "tuning",
              "--trial-id", str(best.number)]  # fmt: skip
    output = call(replay, cwd=tmp_path)
    assert output.returncode == 0 and "Loading from Optuna study" in output.stdout, output.stderr[-3000:]
    data = load_from_zip_file(tmp_path / "replay" / "dsac" / "Pendulum-v1_1" / "Pendulum-v1.zip")[0]
    expected = convert_dsac_params(best.params)
    assert data["alpha_controller"] == expected["alpha_controller"]
    assert data["learning_rate"](1.0) == pytest.approx(best.params["learning_rate"])
    assert data["batch_size"] == 2 ** best.params["batch_size_pow"]


def queue_only(folder: Path, storage: str, study: str, *extra: str) -> tuple[subprocess.CompletedProcess, float]:
    began = time.monotonic()
    command = [*GRID, "-f", str(folder), "--storage", storage, "--study-name", study, "--workers", "0", *extra]
    result = call(command, timeout=120)
    return result, time.monotonic() - began


def test_an_unreachable_server_a_wrong_password_and_another_grids_study_fail_at_once_and_write_nothing(tmp_path, postgres):
    closed = re.sub(r":\d+/", f":{free_port()}/", postgres)
    wrong = postgres.replace(":secret@", ":wrong@")
    for url, problem in ((closed, "Connection refused"), (wrong, 'password authentication failed for user "runs"')):
        result, seconds = queue_only(tmp_path / "grid", url, "bad")
        assert result.returncode != 0 and seconds < 30
        assert "cannot open the storage" in result.stderr and problem in result.stderr, result.stderr
        assert "secret" not in result.stderr and "wrong" not in result.stderr  # the password is not shown
        assert "Traceback" not in result.stderr
    assert not (tmp_path / "grid").exists()

    # A study that holds the points of a grid with other settings (here -n 400 against 300)
    assert queue_only(tmp_path / "grid", postgres, "other")[0].returncode == 0
    trials = len(optuna.load_study(storage=postgres, study_name="other").trials)
    result, seconds = queue_only(tmp_path / "grid2", postgres, "other", "-n", "300")
    assert result.returncode != 0 and seconds < 30
    assert "study 'other' holds the runs of another grid (n_timesteps=400; this one: n_timesteps=300)" in result.stderr
    assert len(optuna.load_study(storage=postgres, study_name="other").trials) == trials
    assert not (tmp_path / "grid2").exists()
    # ... and a tuning study is not a queue either
    optuna.create_study(storage=postgres, study_name="a-tuning-study").optimize(lambda trial: 0.0, n_trials=1)
    result, _ = queue_only(tmp_path / "grid3", postgres, "a-tuning-study")
    assert result.returncode != 0 and "holds trials that are not queued runs" in result.stderr
    assert not (tmp_path / "grid3").exists()
