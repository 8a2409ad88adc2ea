"""The experiment grid: run folders, skipping, exact resume, and workers sharing one queue."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
from stable_baselines3.common.save_util import load_from_zip_file

from tests.grid_runs import assert_same_run, outcome, run_folder
from zoo_scripts.runner import complete_checkpoint

ROOT = Path(__file__).resolve().parent.parent
GRID = [sys.executable, "-m", "zoo_scripts.grid", "--variants", "dsac-t", "exp-adaptive", "--seeds", "0", "1",
        "--envs", "Pendulum-v1", "-n", "400", "--eval-freq", "100", "--eval-episodes", "1", "--checkpoint-freq", "150",
        "-params", "learning_starts:50", "policy_kwargs:dict(net_arch=[32])"]  # fmt: skip
#: gSDE, its noise matrices drawn anew at every rollout start (SB3's default sde_sample_freq), kept for 16 steps of the
#: VecEnv; and drawn every 4 steps as well, right after that draw and the rollout start where a checkpoint is taken
GSDE = dict(use_sde=True, train_freq=16)
GSDE_EVERY_4 = dict(use_sde=True, train_freq=16, sde_sample_freq=4)
POINTS = [("dsac-t", 0), ("dsac-t", 1), ("exp-adaptive", 0), ("exp-adaptive", 1)]


def grid(folder: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [*GRID, "-f", str(folder), *extra], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def finish(process: subprocess.Popen) -> str:
    output = process.communicate(timeout=600)[0]
    assert process.returncode == 0, output[-3000:]
    return output


def test_grid_runs_each_point_once_skips_finished_ones_and_resumes_an_interrupted_one(tmp_path):
    output = finish(grid(tmp_path, "--workers", "2"))
    assert "4 runs queued" in output and "4 of 4 grid points finished" in output
    for variant, seed in POINTS:
        run = run_folder(tmp_path, variant, seed)
        assert (run / "Pendulum-v1.zip").is_file() and (run / "0.monitor.csv").is_file()
        assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [100, 200, 300, 400]
        assert list((tmp_path / "Pendulum-v1" / variant / f"seed{seed}" / "tb").rglob("events.out.tfevents.*"))
    assert not (tmp_path / "Pendulum-v1" / "dsac-t" / "seed0" / "dsac" / "Pendulum-v1_2").exists()
    data, _, _ = load_from_zip_file(run_folder(tmp_path, "exp-adaptive", 1) / "Pendulum-v1.zip")
    assert data["alpha_controller"]["kind"] == "exponential_adaptive" and data["alpha_controller_state"]["epoch"] >= 0

    # A second invocation has nothing to do
    assert "0 runs queued" in finish(grid(tmp_path, "--workers", "2"))

    # Interrupted after its checkpoint at 300 steps: the final model is gone, the rerun resumes. Killed, too,
    # between the renames of a checkpoint's swap: the 300-step checkpoint waits in checkpoint_new, the one before
    # in checkpoint_old (here a model that cannot load), and the rerun takes the new one
    run = run_folder(tmp_path, "exp-adaptive", 0)
    uninterrupted = outcome(run)
    (run / "Pendulum-v1.zip").unlink()
    (run / "checkpoint").rename(run / "checkpoint_new")
    (run / "checkpoint_old").mkdir()
    (run / "checkpoint_old" / "model.zip").write_bytes(b"the checkpoint before")
    assert complete_checkpoint(run / "checkpoint") == run / "checkpoint_new"
    output = finish(grid(tmp_path, "--workers", "2"))
    assert "1 runs queued" in output
    assert not (run / "checkpoint_new").exists() and not (run / "checkpoint_old").exists()
    log = (run.parent.parent / "grid_point.log").read_text()
    assert "Resuming Pendulum-v1 exp-adaptive seed 0 at 300 steps" in log
    resumed = outcome(run)
    assert resumed["steps"] == (400, 350)  # as without the interruption: 250 updates before the checkpoint, 100 after
    assert_same_run(resumed, uninterrupted)  # ... and exactly as without it, evaluations and final networks

    # Figures and the score table from these run folders
    from zoo_scripts import plot_grid

    plot_grid.main(["-f", str(tmp_path), "-o", str(tmp_path / "results"), "--smooth", "2"])
    for name in ("returns_Pendulum-v1.png", "critic_loss_Pendulum-v1.png"):
        assert (tmp_path / "results" / name).stat().st_size > 10_000
    from zoo_scripts import plot_q_bias

    plot_q_bias.main(["-f", str(tmp_path), "-o", str(tmp_path / "results"), "--episodes", "1"])
    assert (tmp_path / "results" / "q_bias_Pendulum-v1.png").stat().st_size > 10_000
    rows = [line for line in (tmp_path / "results" / "q_bias.md").read_text().splitlines() if line.startswith("| Pendulum-v1")]
    assert len(rows) == 2 and all(np.isfinite(float(row.split("|")[4].split("+/-")[0])) for row in rows)
    table = (tmp_path / "results" / "scores.md").read_text()
    for variant in ("dsac-t", "exp-adaptive"):
        finals = np.array(
            [np.load(run_folder(tmp_path, variant, s) / "evaluations.npz")["results"][-1].mean() for s in (0, 1)]
        )
        assert f"| Pendulum-v1 | {variant} | 2 | {finals.mean():.1f} +/- {finals.std():.1f} |" in table

    # A later call on the same folder with another set of points (here a new variant) runs them
    output = finish(grid(tmp_path, "--workers", "2", "--variants", "lin-decay", "--seeds", "0"))
    assert "1 runs queued" in output and "1 of 1 grid points finished" in output
    assert (run_folder(tmp_path, "lin-decay", 0) / "Pendulum-v1.zip").is_file()


def test_a_resumed_runs_critic_loss_curve_has_each_step_once_from_the_process_that_trained_last(tmp_path):
    from stable_baselines3.common.logger import configure

    from zoo_scripts import plot_grid

    run = run_folder(tmp_path, "dsac-t", 0)
    run.mkdir(parents=True)
    # the first process logged up to 900 and was killed; the second resumed at its checkpoint at 600
    for process, (steps, loss) in enumerate(((range(100, 1000, 100), 1.0), (range(600, 1200, 100), 2.0)), start=1):
        logger = configure(str(run.parents[1] / "tb" / "Pendulum-v1" / f"DSAC_{process}"), ["tensorboard"])
        for step in steps:
            logger.record("train/critic_loss", loss)
            logger.dump(step)
        logger.close()
    steps, losses = plot_grid.critic_losses(run, max_steps=1000)
    assert steps.tolist() == list(range(100, 1100, 100))
    assert losses.tolist() == [1.0] * 5 + [2.0] * 5


def test_two_workers_on_one_store_run_each_point_exactly_once(tmp_path):
    store = str(tmp_path / "queue.log")
    shared = ["--storage", store, "--study-name", "shared"]
    assert "4 runs queued" in finish(grid(tmp_path, *shared, "--workers", "0"))
    workers = [grid(tmp_path, *shared, "--join", "--workers", "1") for _ in range(2)]
    for worker in workers:
        finish(worker)
    for variant, seed in POINTS:
        log = (tmp_path / "Pendulum-v1" / variant / f"seed{seed}" / "grid_point.log").read_text()
        assert log.count("Saving to") == 1, (variant, seed)
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(store))
    complete = [
        t
        for t in optuna.load_study(storage=storage, study_name="shared").trials
        if t.state == optuna.trial.TrialState.COMPLETE
    ]
    assert sorted(t.user_attrs["point"] for t in complete) == sorted(f"Pendulum-v1|{v}|{s}" for v, s in POINTS)


def test_plot_controllers_keeps_each_variants_epochs_and_draws_from_them(tmp_path):
    from zoo_scripts import plot_controllers

    args = ["--env", "Pendulum-v1", "--timesteps", "2200", "--variants", "exp-adaptive", "--folder", str(tmp_path)]
    plot_controllers.main([*args, "--output", str(tmp_path / "first.png")])
    saved = tmp_path / "exp-adaptive" / "epochs_Pendulum-v1_seed0_2200.json"
    data = json.loads(saved.read_text())
    rows, state = data["rows"], data["state"]
    # The start, then the epoch at 2 101 steps: epochs run every 1 000 steps from the first train() at 101, and
    # the one at 1 101 only measures the reference of the relative scale
    assert [row[0] for row in rows] == [0, 2101]
    assert state["kind"] == "ExponentialAdaptiveAlpha" and state["reference"] > 0
    assert (state["config"]["variance_source"], state["config"]["variance_scale"]) == ("critic_loss", "relative")
    assert rows[-1][2] > 0.0 and rows[-1][1] == state["alpha"]
    models = sorted(tmp_path.rglob("Pendulum-v1.zip"))
    mtimes = [path.stat().st_mtime for path in models]
    plot_controllers.main([*args, "--output", str(tmp_path / "second.png")])  # only draws: nothing trains again
    assert [path.stat().st_mtime for path in sorted(tmp_path.rglob("Pendulum-v1.zip"))] == mtimes
    assert (tmp_path / "first.png").stat().st_size > 10_000 and (tmp_path / "second.png").is_file()


def test_plot_controllers_variance_scale_replaces_only_the_adaptive_scale_and_keeps_its_own_file(tmp_path):
    from zoo_scripts import plot_controllers
    from zoo_scripts.grid import VARIANTS

    adaptive = plot_controllers.variant_params("exp-adaptive", "peak")["alpha_controller"]
    assert adaptive == {**VARIANTS["exp-adaptive"]["params"]["alpha_controller"], "variance_scale": "peak"}
    assert VARIANTS["exp-adaptive"]["params"]["alpha_controller"]["variance_scale"] == "relative"  # grid untouched
    assert plot_controllers.variant_params("exp-decay", "peak") == VARIANTS["exp-decay"]["params"]  # reads no V

    args = ["--env", "Pendulum-v1", "--timesteps", "2200", "--variants", "exp-adaptive", "--folder", str(tmp_path)]
    plot_controllers.main([*args, "--variance-scale", "peak", "--output", str(tmp_path / "peak.png")])
    state = json.loads((tmp_path / "exp-adaptive" / "epochs_Pendulum-v1_seed0_2200_peak.json").read_text())["state"]
    # The peak scale measures no reference epoch: the epochs at 1 101 and 2 101 both adapt alpha
    assert state["config"]["variance_scale"] == "peak" and state["epoch"] == 2
    assert not (tmp_path / "exp-adaptive" / "epochs_Pendulum-v1_seed0_2200.json").exists()
    # A variant that reads no V is the same run on any scale: its one file is read, nothing trains
    decay = tmp_path / "exp-decay" / "epochs_Pendulum-v1_seed0_2200.json"
    decay.parent.mkdir()
    decay.write_text(json.dumps({"rows": [[0, 0.2, None, False]], "state": {"kind": "ExponentialDecayAlpha"}}))
    assert plot_controllers.recorded("Pendulum-v1", "exp-decay", 2200, 0, str(tmp_path), "peak")[1]["kind"] == (
        "ExponentialDecayAlpha"
    )


class Killed(Exception):
    """Stands for a SIGKILL at one point of a checkpoint's save: nothing after it runs."""


def test_a_run_killed_anywhere_in_a_checkpoints_save_keeps_one_complete_checkpoint(tmp_path, monkeypatch):
    import pickle
    import shutil

    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_dsac import DSAC
    from zoo_scripts import grid_point

    model = DSAC("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=16, policy_kwargs=dict(net_arch=[16]), seed=0)
    evaluation = EvalCallback(make_vec_env("Pendulum-v1", n_envs=1, seed=5), eval_freq=10**9)
    folder = tmp_path / "checkpoint"
    trace = grid_point.RunTrace(100)
    saver = grid_point.ExactCheckpoint(folder, 100, trace, evaluation)
    model.learn(150, callback=[evaluation, trace, saver])  # saves at 100

    def steps(checkpoint: Path) -> tuple[int, int, int]:
        """The env step of a checkpoint's model, run state and replay buffer."""
        state = pickle.loads((checkpoint / "run_state.pkl").read_bytes())
        buffer = pickle.loads((checkpoint / "replay_buffer.pkl").read_bytes())
        return load_from_zip_file(checkpoint / "model.zip")[0]["num_timesteps"], state["num_timesteps"], buffer.pos

    assert steps(folder) == (100, 100, 100)

    def save_killed_at(module, name: str, call: int = 1) -> None:
        """``saver.save()``, killed at the ``call``-th call of ``module.name``."""
        original, calls = getattr(module, name), []

        def killed(*args, **kwargs):
            calls.append(args)
            if len(calls) == call:
                raise Killed(name)
            return original(*args, **kwargs)

        monkeypatch.setattr(module, name, killed)
        with pytest.raises(Killed):
            saver.save()
        monkeypatch.undo()

    # Killed while writing the new checkpoint: the previous one stays, the partial one goes
    save_killed_at(grid_point, "save_run_state")
    assert (tmp_path / "checkpoint_new" / "model.zip").is_file()
    assert grid_point.complete_checkpoint(folder) == folder
    grid_point.finish_interrupted_save(folder)
    assert steps(folder) == (100, 100, 100) and not (tmp_path / "checkpoint_new").exists()

    # Killed between the renames: the new checkpoint, complete, takes the place of the previous one
    model.learn(50, callback=[evaluation, trace, saver], reset_num_timesteps=False)
    save_killed_at(os, "rename", call=2)
    assert not folder.exists() and steps(tmp_path / "checkpoint_old") == (100, 100, 100)
    assert grid_point.complete_checkpoint(folder) == tmp_path / "checkpoint_new"
    grid_point.finish_interrupted_save(folder)
    assert steps(folder) == (200, 200, 200) and not (tmp_path / "checkpoint_old").exists()

    # Killed while removing the previous one: the new one is in place, the rest goes
    model.learn(50, callback=[evaluation, trace, saver], reset_num_timesteps=False)
    save_killed_at(shutil, "rmtree", call=2)
    assert (tmp_path / "checkpoint_old").exists() and grid_point.complete_checkpoint(folder) == folder
    grid_point.finish_interrupted_save(folder)
    assert steps(folder) == (250, 250, 250)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["checkpoint"]


@pytest.mark.parametrize(
    "algo, n_envs, sde",
    [("dsac", 1, {}), ("dsac", 2, {}), ("sac", 1, {}), ("dsac", 2, GSDE), ("dsac", 1, GSDE_EVERY_4)],
    ids=["dsac", "2-envs", "sac", "gsde", "gsde-every-4"],
)
def test_sigusr1_asks_a_running_grid_point_for_a_checkpoint_that_resumes_exactly(tmp_path, algo, n_envs, sde):
    """
    ``kill -USR1``: a checkpoint at the next rollout start, far from any periodic one, and training goes on. With
    several envs (the paper protocols run 6), for SB3's SAC (the learning benchmark's baseline rows) and with
    gSDE (whose noise matrices SB3 draws just before the checkpoint) too.
    """
    import signal

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    overrides = dict(learning_starts=50, policy_kwargs="dict(net_arch=[32])", n_envs=n_envs, **sde)
    command = [
        sys.executable, "-m", "zoo_scripts.grid_point", "--env", "Pendulum-v1", "--variant", algo, "--algo", algo,
        "--seed", "0", "-f", str(tmp_path), "-n", "1600", "--eval-freq", "400", "--eval-episodes", "1",
        "--checkpoint-freq", str(10**6), "--hyperparams-json", json.dumps(overrides),
    ]  # fmt: skip
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in process.stdout:  # training has begun once the first evaluation is printed
        lines.append(line)
        if line.startswith("Eval num_timesteps=400"):
            process.send_signal(signal.SIGUSR1)
            break
    lines += process.communicate(timeout=600)[0].splitlines()
    assert process.returncode == 0, "".join(lines)[-3000:]
    asked = [int(line.split()[2]) for line in lines if line.startswith("Checkpoint at")]
    assert len(asked) == 1 and 400 <= asked[0] < 1600, asked  # without the signal: no checkpoint before 10**6 steps

    run = tmp_path / "Pendulum-v1" / algo / "seed0" / algo / "Pendulum-v1_1"
    assert load_from_zip_file(run / "checkpoint" / "model.zip")[0]["num_timesteps"] == asked[0]
    uninterrupted = outcome(run)
    assert uninterrupted["steps"][0] == 1600  # the run trained on to its budget after the checkpoint
    episodes = monitor_episodes(run)
    assert len(episodes) == 8  # 1600 steps of 200-step episodes, over the envs
    # As if the process had been stopped after its checkpoint, where it trained on: no final model, its later episodes
    # in the Monitor log, a later evaluation's model as the best, and evaluations.npz killed while being written
    os.replace(run / "Pendulum-v1.zip", run / "best_model.zip")  # a model of 1600 steps
    (run / "evaluations.npz").write_bytes((run / "evaluations.npz").read_bytes()[:100])
    rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stdout[-3000:]
    assert f"Resuming Pendulum-v1 {algo} seed 0 at {asked[0]} steps" in rerun.stdout
    assert_same_run(outcome(run), uninterrupted)
    evaluations = np.load(run / "evaluations.npz")
    best = evaluations["timesteps"][np.argmax(evaluations["results"].mean(axis=1))]  # the first best, as EvalCallback
    assert load_from_zip_file(run / "best_model.zip")[0]["num_timesteps"] == best
    assert monitor_episodes(run) == episodes  # each episode logged once, as without the stop


def monitor_episodes(run: Path) -> list[tuple[str, str, str]]:
    """(env, return, length) of each episode in the run's Monitor logs (one per env), in order."""
    episodes = []
    for log in sorted(run.glob("*.monitor.csv")):
        lines = log.read_text().splitlines()
        assert lines[0].startswith("#") and lines[1].startswith("r,l,t")
        episodes += [(log.name, *line.split(",")[:2]) for line in lines[2:]]
    return episodes


def test_a_resumed_run_keeps_its_evaluations_to_the_checkpoint_and_their_best_return(tmp_path):
    """Without the best return, the first evaluation after a resume replaced ``best_model.zip`` however it scored."""
    import gymnasium as gym
    from stable_baselines3.common.callbacks import EvalCallback

    from zoo_scripts.grid_point import restore_evaluations

    results = np.array([[-900.0, -700.0], [-300.0, -100.0], [-500.0, -500.0], [-50.0, -50.0]])
    np.savez(tmp_path / "evaluations.npz", timesteps=[100, 200, 300, 400], results=results, ep_lengths=np.ones((4, 2)))
    evaluation = EvalCallback(gym.make("Pendulum-v1"), eval_freq=100)
    restore_evaluations(evaluation, tmp_path / "evaluations.npz", num_timesteps=350)  # the checkpoint's step
    assert evaluation.evaluations_timesteps == [100, 200, 300]
    assert evaluation.evaluations_results == results[:3].tolist() and len(evaluation.evaluations_length) == 3
    assert evaluation.best_mean_reward == -200.0 and evaluation.last_mean_reward == -500.0
    fresh = EvalCallback(gym.make("Pendulum-v1"), eval_freq=100)
    restore_evaluations(fresh, tmp_path / "evaluations.npz", num_timesteps=50)  # before the first evaluation
    assert fresh.evaluations_timesteps == [] and fresh.best_mean_reward == -np.inf


def test_ctrl_c_stops_a_grid_at_a_checkpoint_that_the_next_start_resumes_exactly(tmp_path):
    """
    A SIGINT to the grid alone (``kill -INT``; a terminal's Ctrl-C sends it to the training process too): its worker
    relays it, the running point writes a checkpoint and stops without a final model, no other point starts, and
    the next start resumes that point and trains it as the run that never stopped. The grid starts with SIGINT
    ignored, as a non-interactive shell starts a background job (``nohup ... &``), and takes it all the same.
    """
    import re
    import signal
    import time

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    point = [sys.executable, "-m", "zoo_scripts.grid", "--variants", "dsac-t", "--envs", "Pendulum-v1", "-n", "1000",
             "--eval-freq", "200", "--eval-episodes", "1", "--checkpoint-freq", str(10**6), "--workers", "1",
             "-params", "learning_starts:50", "policy_kwargs:dict(net_arch=[32])"]  # fmt: skip
    command = [*point, "--seeds", "0", "1", "-f", str(tmp_path / "grid")]
    process = subprocess.Popen(  # SIGINT ignored, as a non-interactive shell's & starts it
        command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # fmt: skip
    log = tmp_path / "grid" / "Pendulum-v1" / "dsac-t" / "seed0" / "grid_point.log"
    deadline = time.monotonic() + 300
    while not (log.is_file() and "Eval num_timesteps=200" in log.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    output = process.communicate(timeout=300)[0]
    assert process.returncode == 130, output[-3000:]
    assert "Pendulum-v1|dsac-t|0: interrupted" in output and "the running runs write a checkpoint and stop" in output
    stopped = int(re.search(r"Stopped at (\d+) steps on SIGINT", log.read_text()).group(1))
    run = run_folder(tmp_path / "grid", "dsac-t", 0)
    assert 200 <= stopped < 1000 and not (run / "Pendulum-v1.zip").exists()
    assert load_from_zip_file(run / "checkpoint" / "model.zip")[0]["num_timesteps"] == stopped
    assert not (tmp_path / "grid" / "Pendulum-v1" / "dsac-t" / "seed1").exists()  # the worker took no other run

    rerun = [*point, "--seeds", "0", "-f", str(tmp_path / "grid")]
    output = finish(subprocess.Popen(rerun, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    assert "1 runs queued" in output and "1 of 1 grid points finished" in output
    assert f"Resuming Pendulum-v1 dsac-t seed 0 at {stopped} steps" in log.read_text()
    finish(
        subprocess.Popen([*point, "--seeds", "0", "-f", str(tmp_path / "alone")], env=env, stdout=subprocess.PIPE, text=True)
    )
    assert_same_run(outcome(run), outcome(run_folder(tmp_path / "alone", "dsac-t", 0)))


def test_a_grid_point_takes_ctrl_c_from_before_its_imports_and_stops_at_a_checkpoint(tmp_path):
    """Its handlers are installed before torch is imported: a Ctrl-C in the seconds of start-up ended it before."""
    import re
    import signal
    import time

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    command = [
        sys.executable, "-m", "zoo_scripts.grid_point", "--env", "Pendulum-v1", "--variant", "dsac-t", "--seed", "0",
        "-f", str(tmp_path), "-n", "400", "--eval-freq", "100", "--eval-episodes", "1",
        "-params", "learning_starts:50", "policy_kwargs:dict(net_arch=[32])",
    ]  # fmt: skip
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    usr1, deadline = 1 << (signal.SIGUSR1 - 1), time.monotonic() + 60
    while time.monotonic() < deadline:
        caught = int(re.search(r"SigCgt:\s*([0-9a-f]+)", open(f"/proc/{process.pid}/status").read()).group(1), 16)
        if caught & usr1:
            break
        time.sleep(0.002)
    assert caught & usr1 and "libtorch" not in open(f"/proc/{process.pid}/maps").read()
    process.send_signal(signal.SIGINT)
    output = process.communicate(timeout=300)[0]
    assert process.returncode == 130 and "Stopped at 0 steps on SIGINT" in output, output[-3000:]
    run = run_folder(tmp_path, "dsac-t", 0)
    assert not (run / "Pendulum-v1.zip").exists() and (run / "checkpoint" / "model.zip").is_file()
    rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0 and "Resuming Pendulum-v1 dsac-t seed 0 at 0 steps" in rerun.stdout, rerun.stdout[-3000:]
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [100, 200, 300, 400]


def test_a_checkpoint_without_copies_of_the_run_files_drops_only_a_best_model_from_after_it_or_unreadable(tmp_path):
    """Checkpoints written before they kept evaluations.npz and best_model.zip: the run's own files serve."""
    import gymnasium as gym
    from stable_baselines3.common.callbacks import EvalCallback

    from sb3_dsac import DSAC
    from zoo_scripts.grid_point import restore_run_files

    folder = str(tmp_path)
    evaluation = EvalCallback(gym.make("Pendulum-v1"), eval_freq=100, log_path=folder, best_model_save_path=folder)
    (tmp_path / "checkpoint").mkdir()
    np.savez(tmp_path / "evaluations.npz", timesteps=[100, 200, 300], results=[[-3.0], [-1.0], [-2.0]], ep_lengths=[[1]] * 3)
    model = DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]))
    model.num_timesteps = 200
    model.save(tmp_path / "best_model.zip")
    restore_run_files(tmp_path / "checkpoint", evaluation, num_timesteps=250)
    assert evaluation.evaluations_timesteps == [100, 200] and evaluation.best_mean_reward == -1.0
    assert (tmp_path / "best_model.zip").is_file()  # from the evaluation at 200: before the checkpoint, kept
    restore_run_files(tmp_path / "checkpoint", evaluation, num_timesteps=150)
    assert evaluation.evaluations_timesteps == [100] and not (tmp_path / "best_model.zip").exists()
    (tmp_path / "best_model.zip").write_bytes(b"PK\x03\x04 cut short")  # killed while it was written
    restore_run_files(tmp_path / "checkpoint", evaluation, num_timesteps=250)
    assert not (tmp_path / "best_model.zip").exists()  # no step to read: its evaluation is taken again


def test_a_checkpoint_keeps_the_evaluations_so_far_and_a_resume_writes_them_over_a_half_written_file(tmp_path):
    """
    A kill while EvalCallback wrote ``evaluations.npz`` left it cut short: the checkpoint's copy comes from the
    callback's lists, and a resume puts it back on disk, so that a checkpoint asked for before the next evaluation
    does not keep the broken file (every later resume failed on it). Before the first evaluation the copy is empty,
    and a later process's file is not read.
    """
    import gymnasium as gym
    from stable_baselines3.common.callbacks import EvalCallback

    from zoo_scripts.grid_point import restore_run_files, save_evaluations

    def callback() -> EvalCallback:
        return EvalCallback(gym.make("Pendulum-v1"), eval_freq=100, log_path=str(tmp_path))

    checkpoint, run_file = tmp_path / "checkpoint", tmp_path / "evaluations.npz"
    checkpoint.mkdir()
    evaluation = callback()
    evaluation.evaluations_timesteps = [100, 200, 300]
    evaluation.evaluations_results, evaluation.evaluations_length = [[-3.0], [-1.0], [-2.0]], [[200]] * 3
    save_evaluations(evaluation, run_file)
    run_file.write_bytes(run_file.read_bytes()[:100])  # killed while it was written
    save_evaluations(evaluation, checkpoint / "evaluations.npz")
    resumed = callback()
    restore_run_files(checkpoint, resumed, num_timesteps=350)
    assert resumed.evaluations_timesteps == [100, 200, 300] and resumed.best_mean_reward == -1.0
    assert np.load(run_file)["timesteps"].tolist() == [100, 200, 300]  # what the next checkpoint would copy

    save_evaluations(callback(), checkpoint / "evaluations.npz")  # a checkpoint before the first evaluation
    run_file.write_bytes(b"PK\x03\x04 cut short")
    resumed = callback()
    restore_run_files(checkpoint, resumed, num_timesteps=50)
    assert resumed.evaluations_timesteps == [] and resumed.best_mean_reward == -np.inf and not run_file.exists()
