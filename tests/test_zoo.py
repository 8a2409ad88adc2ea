"""rl-zoo3 and Optuna, for real: the bare commands in subprocesses, tiny budgets."""

import argparse
import os
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from torch import nn

from sb3_dsac import DSAC
from sb3_dsac.zoo import convert_dsac_params, default_config_path, register_rl_zoo3

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--num-threads", "1", "-params", "policy_kwargs:dict(net_arch=[32, 32])", "learning_starts:50"]


def run(
    args: list[str], cwd: Path, extra_env: dict[str, str] | None = None, check: bool = True
) -> subprocess.CompletedProcess:
    """Run ``python <args>`` with this checkout first on the path (the installed start-up hook still runs)."""
    env = {key: value for key, value in os.environ.items() if key != "SB3_DSAC_NO_ZOO_REGISTRATION"}
    env.update(PYTHONPATH=str(ROOT), MUJOCO_GL="egl", **(extra_env or {}))
    result = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    if check and result.returncode != 0:
        hint = ""
        if "invalid choice: 'dsac'" in result.stderr:
            hint = (
                "\nrl-zoo3 does not know dsac: the start-up hook sb3_dsac_zoo.pth is not in site-packages (an editable"
                " install made before editable installs put it there: docs/guide/install.md); pip install -e '.[tests]'\n"
            )
        raise AssertionError(f"{args} exited {result.returncode}{hint}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return result


def saved_data(model_zip: Path) -> dict:
    """The JSON ``data`` of an SB3 zip, decoded the way SB3 does."""
    from stable_baselines3.common.save_util import json_to_data

    with zipfile.ZipFile(model_zip) as archive:
        return json_to_data(archive.read("data").decode())


def test_bare_train_writes_the_model_and_enjoy_runs_it(tmp_path):
    run(["-m", "rl_zoo3.train", "--algo", "dsac", "--env", "Pendulum-v1", "-n", "300", "-f", "logs", *TINY], tmp_path)
    model_zip = tmp_path / "logs" / "dsac" / "Pendulum-v1_1" / "Pendulum-v1.zip"
    assert model_zip.is_file()
    data = saved_data(model_zip)
    assert data["num_timesteps"] == 300 and data["critic_type"] == "gaussian"
    # The default hyperparameters came from this package's hyperparams/dsac.yml
    config = yaml.load(
        (tmp_path / "logs" / "dsac" / "Pendulum-v1_1" / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader
    )
    assert dict(config)["learning_rate"] == 1e-3

    result = run(
        ["-m", "rl_zoo3.enjoy", "--algo", "dsac", "--env", "Pendulum-v1", "-f", "logs", "-n", "200", "--no-render"], tmp_path
    )
    assert "Mean reward" in result.stdout or "Atari Episode Score" in result.stdout or "Episode Reward" in result.stdout


def test_record_video_writes_an_mp4(tmp_path):
    no_updates = ["--num-threads", "1", "-params", "n_envs:1", "buffer_size:1000"]
    run(["-m", "rl_zoo3.train", "--algo", "dsac", "--env", "Swimmer-v4", "-n", "100", "-f", "logs", *no_updates], tmp_path)
    run(
        ["-m", "rl_zoo3.record_video", "--algo", "dsac", "--env", "Swimmer-v4", "-f", "logs", "-n", "20", "-o", "video"],
        tmp_path,
    )
    videos = list((tmp_path / "video").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_enjoy_and_record_video_wrappers_work_without_the_start_up_hook(tmp_path):
    off = {"SB3_DSAC_NO_ZOO_REGISTRATION": "1"}
    no_updates = ["--num-threads", "1", "-params", "n_envs:1", "buffer_size:1000"]
    run(
        ["-m", "sb3_dsac.train", "--algo", "dsac", "--env", "Swimmer-v4", "-n", "100", "-f", "logs", *no_updates],
        tmp_path,
        off,
    )
    # --algo left out: the wrappers' default is dsac (rl-zoo3's is ppo, whose logs/ppo do not exist)
    enjoy = ["-m", "sb3_dsac.enjoy", "--env", "Swimmer-v4", "-f", "logs", "-n", "1000", "--no-render"]
    result = run(enjoy, tmp_path, off)
    assert "Episode Reward" in result.stdout or "Mean reward" in result.stdout, result.stdout[-2000:]
    video = ["-m", "sb3_dsac.record_video", "--algo", "dsac", "--env", "Swimmer-v4", "-f", "logs", "-n", "20", "-o", "video"]
    run(video, tmp_path, off)
    videos = list((tmp_path / "video").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_registration_is_all_or_nothing(monkeypatch):
    # As on an rl-zoo3 whose ExperimentManager takes other arguments: nothing is registered
    from rl_zoo3 import exp_manager, hyperparams_opt, utils

    for registry in (utils.ALGOS, hyperparams_opt.HYPERPARAMS_SAMPLER, hyperparams_opt.HYPERPARAMS_CONVERTER):
        monkeypatch.delitem(registry, "dsac", raising=False)
    monkeypatch.setattr(exp_manager.ExperimentManager, "__init__", lambda self, settings: None)
    with pytest.raises(
        TypeError, match=r"ExperimentManager.__init__\(self, settings\) has no \(args, algo, ..., config=...\) signature"
    ):
        register_rl_zoo3()
    assert "dsac" not in utils.ALGOS and "dsac" not in hyperparams_opt.HYPERPARAMS_SAMPLER
    assert "dsac" not in hyperparams_opt.HYPERPARAMS_CONVERTER


def test_the_wrapper_works_without_the_start_up_hook_and_plain_rl_zoo3_still_works(tmp_path):
    off = {"SB3_DSAC_NO_ZOO_REGISTRATION": "1"}
    refused = run(["-m", "rl_zoo3.train", "--algo", "dsac", "--env", "Pendulum-v1", "-n", "100"], tmp_path, off, check=False)
    assert refused.returncode != 0 and "invalid choice: 'dsac'" in refused.stderr
    run(["-m", "sb3_dsac.train", "--env", "Pendulum-v1", "-n", "150", "-f", "logs", *TINY], tmp_path, off)  # --algo dsac
    assert (tmp_path / "logs" / "dsac" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()
    # Other algorithms are untouched, with the hook on
    run(["-m", "rl_zoo3.train", "--algo", "sac", "--env", "Pendulum-v1", "-n", "120", "-f", "logs", *TINY], tmp_path)
    assert (tmp_path / "logs" / "sac" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()


@pytest.mark.parametrize("switch", [None, "", "0"])
def test_the_start_up_hook_registers_dsac_after_a_find_spec_lookup_of_rl_zoo3(tmp_path, switch):
    """``importlib.util.find_spec("rl_zoo3")`` (an "is it installed?" check) must not use the hook up."""
    code = (
        "import importlib.util, _sb3_dsac_zoo_hook; assert importlib.util.find_spec('rl_zoo3') is not None; "
        "import rl_zoo3.utils as zoo; print('dsac' in zoo.ALGOS)"
    )
    extra = {} if switch is None else {"SB3_DSAC_NO_ZOO_REGISTRATION": switch}
    assert run(["-c", code], tmp_path, extra).stdout.split() == ["True"]


def optimize(tmp_path: Path, storage: str, study: str, n_trials: int, log_path: str) -> list[str]:
    # TINY's policy_kwargs do not reach the trials: the sampled net_arch replaces them (as for --algo sac)
    return [
        "-m", "rl_zoo3.train", "--algo", "dsac", "--env", "Pendulum-v1", "-n", "400", "-f", "logs",
        "-optimize", "--n-trials", str(n_trials), "--n-jobs", "1", "--sampler", "random", "--pruner", "median",
        "--storage", storage, "--study-name", study, "--eval-episodes", "1", "--n-evaluations", "2",
        "--optimization-log-path", log_path, *TINY,
    ]  # fmt: skip


def test_optimize_on_a_journal_storage_samples_and_uses_the_controller(tmp_path):
    storage = str(tmp_path / "study.log")
    # A YAML-style controller of 50-step epochs: the sampled controller keeps its epoch length, so it adjusts
    # alpha within the trial's 400 steps (at the class default of 1000 env steps it would never step)
    yaml_controller = "callback:[{'sb3_dsac.callbacks.ExponentialAdaptiveAlpha': dict(epoch_length=50)}]"
    run([*optimize(tmp_path, storage, "dsac-journal", 2, "opt"), yaml_controller], tmp_path)
    study = optuna.load_study(storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage)),
                              study_name="dsac-journal")  # fmt: skip
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 2
    for trial in complete:
        assert {"beta", "v_low", "v_high_fraction", "controller"} <= trial.params.keys()
        band = convert_dsac_params(trial.params)["alpha_controller"]
        assert 1e-3 <= band["v_low"] < band["v_high"] <= 20.0
        # The trial's model ran the sampled controller: its saved state records the controller's arguments
        data = saved_data(tmp_path / "opt" / f"trial_{trial.number}" / "best_model.zip")
        assert data["alpha_controller"] == convert_dsac_params(trial.params)["alpha_controller"]
        state = data["alpha_controller_state"]
        assert (
            state["kind"]
            == {"linear_adaptive": "LinearAdaptiveAlpha", "exponential_adaptive": "ExponentialAdaptiveAlpha"}[
                trial.params["controller"]
            ]
        )
        for name in ("beta", "v_low", "v_high"):
            assert state["config"][name] == pytest.approx(band[name])
        assert state["config"]["epoch_length"] == 50
        # It adjusted alpha: epochs were counted, V measured, and alpha is the rule's, not the start value
        assert state["epoch"] >= 1 and np.isfinite(state["variance"]) and state["alpha"] is not None
        assert DSAC.load(tmp_path / "opt" / f"trial_{trial.number}" / "best_model.zip").temperature.frozen


def test_trial_id_replays_a_stored_trial_and_two_workers_share_a_study(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    # Create the schema once, as Optuna advises before starting parallel workers on a fresh SQLite file
    optuna.create_study(storage=storage, study_name="shared", direction="maximize")
    # Two workers on one storage and study name, at the same time
    commands = [optimize(tmp_path, storage, "shared", 1, f"opt{i}") for i in range(2)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("SB3_DSAC_NO_ZOO_REGISTRATION", None)
    workers = [
        subprocess.Popen([sys.executable, *cmd], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for cmd in commands
    ]
    for worker in workers:
        output = worker.communicate(timeout=600)[0].decode()
        assert worker.returncode == 0, output[-3000:]
    study = optuna.load_study(storage=storage, study_name="shared")
    assert len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]) == 2
    assert {t.number for t in study.trials} == {0, 1}

    # Trial 0: rl-zoo3 itself skips it (``if self.trial_id:``); DSAC's registration replays it
    trial = study.trials[0]
    replay = [
        "-m",
        "rl_zoo3.train",
        "--algo",
        "dsac",
        "--env",
        "Pendulum-v1",
        "-n",
        "120",
        "-f",
        "replay",
        "--num-threads",
        "1",
    ]
    output = run([*replay, "--storage", storage, "--study-name", "shared", "--trial-id", "0"], tmp_path).stdout
    assert "Loading from Optuna study" in output
    data = saved_data(tmp_path / "replay" / "dsac" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    expected = convert_dsac_params(trial.params)
    assert data["alpha_controller"] == expected["alpha_controller"]
    assert data["learning_rate"](1.0) == pytest.approx(trial.params["learning_rate"])
    assert data["gamma"] == pytest.approx(1 - trial.params["one_minus_gamma"])
    assert data["batch_size"] == 2 ** trial.params["batch_size_pow"]


def env_entries() -> list[str]:
    entries = yaml.safe_load(default_config_path().read_text())
    return [key for key in entries if not key.endswith("-defaults") and not key.startswith("paper-")]


def test_the_yaml_lists_the_paper_and_mujoco_tasks():
    tasks = ["Humanoid", "Swimmer", "HalfCheetah", "Ant", "Hopper", "Walker2d", "InvertedDoublePendulum"]
    expected = {"Pendulum-v1"} | {f"{task}-v{v}" for task in tasks for v in (4, 5)}
    assert set(env_entries()) == expected


@pytest.mark.parametrize("env_id", env_entries())
def test_every_yaml_entry_builds_a_model(tmp_path, env_id):
    register_rl_zoo3()
    from rl_zoo3.exp_manager import ExperimentManager

    args = argparse.Namespace(algo="dsac", env=env_id)
    manager = ExperimentManager(args, "dsac", env_id, str(tmp_path), n_timesteps=10, seed=0, verbose=0)
    model, _ = manager.setup_experiment()
    try:
        assert isinstance(model, DSAC) and model.num_timesteps == 0
        if env_id.startswith(("Humanoid", "Swimmer")):
            # The paper's Table 2 set and its controller callback
            assert (model.tau, model.reward_scale, model.clip_bound, model.n_envs) == (0.001, 0.2, 10.0, 6)
            assert (model.gamma, model.batch_size, model.buffer_size, model.policy_delay) == (0.99, 256, 500_000, 2)
            assert (model.lr_schedule(1.0), model.ent_coef_learning_rate, model.learning_starts) == (1e-4, 3e-4, 10_000)
            assert model.policy.net_arch == [256] * 5 and model.policy.activation_fn is nn.GELU
            controllers = [cb for cb in manager.callbacks if type(cb).__name__ == "ExponentialAdaptiveAlpha"]
            assert len(controllers) == 1 and controllers[0].beta == 1.0
            assert (controllers[0].variance_source, controllers[0].variance_scale) == ("critic_loss", "relative")
            config = controllers[0].config
            assert (config["v_low"], config["v_high"], config["initial_alpha"]) == (0.05, 0.5, 0.2)
            assert (config["window"], config["epoch_length"]) == (1000, 1000)
            # -dim(A): in the env's units on Humanoid (actions in +-0.4: -17 - 17 log 0.4 in squashed units), else squashed
            space = model.action_space
            scale = np.log((space.high - space.low) / 2).sum() if env_id.startswith("Humanoid") else 0.0
            assert float(model.target_entropy) == pytest.approx(-space.shape[0] - scale)
    finally:
        model.env.close()


def test_a_sampled_controller_replaces_the_yaml_controller_and_keeps_its_settings(tmp_path):
    # As in an Optuna trial: rl-zoo3 rebuilds the YAML callback with fixed arguments, and the
    # sampled ones arrive as alpha_controller
    from stable_baselines3.common.callbacks import CallbackList

    from sb3_dsac.callbacks import ExponentialAdaptiveAlpha
    from sb3_dsac.zoo import ZooDSAC

    sampled = dict(kind="linear_adaptive", beta=0.3, v_low=0.1, v_high=2.0)
    model = ZooDSAC("MlpPolicy", "Pendulum-v1", alpha_controller=sampled, learning_starts=50, batch_size=32,
                    policy_kwargs=dict(net_arch=[32, 32]), seed=0)  # fmt: skip
    yaml_callback = ExponentialAdaptiveAlpha(beta=1.0, variance_source="reward", epoch_length=50, window=40, initial_alpha=0.2,
                                             variance_scale="absolute")  # fmt: skip
    with pytest.warns(UserWarning, match="replaces the ExponentialAdaptiveAlpha callback"):
        model.learn(150, callback=CallbackList([yaml_callback]))
    state = model.alpha_controller_state
    assert state["kind"] == "LinearAdaptiveAlpha" and state["epoch"] == 2
    assert state["config"] == dict(
        variance_source="reward", variance_scale="absolute", window=40, epoch_length=50, initial_alpha=0.2, alpha_min=1e-4,
        alpha_max=1.0, v_low=0.1, v_high=2.0, adjust_during_warmup=False, clamp_warning_epochs=10, beta=0.3,
    )  # fmt: skip
    assert model.alpha_controller == sampled  # the saved argument is the trial's sample
    # A later learn(), of the model or of its file, drives alpha with the same controller: no fresh start on
    # another signal (its warning would be an error here)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(100, reset_num_timesteps=False)
        assert model.alpha_controller_state["config"] == state["config"] and model.alpha_controller_state["epoch"] == 4
        model.save(tmp_path / "model.zip")
        for cls in (ZooDSAC, DSAC):  # also a plain DSAC.load of the file rl-zoo3 wrote
            loaded = cls.load(tmp_path / "model.zip", env=model.get_env())
            loaded.learn(50, reset_num_timesteps=False)
            assert loaded.alpha_controller_state["config"] == state["config"], cls
            assert loaded.alpha_controller_state["epoch"] == 5, cls
    assert not hasattr(yaml_callback, "model") or yaml_callback.model is None  # never started


def test_the_samplers_controller_parameters_are_all_in_the_space_that_tpe_models_jointly():
    """
    ``v_high``'s range moved with ``v_low`` (from 1.1 v_low to 20): Optuna left it out of the intersection search
    space, and rl-zoo3's multivariate TPE sampled it on its own in every trial. Its fraction of that range has one.
    """
    from optuna.search_space import IntersectionSearchSpace

    from sb3_dsac.zoo import sample_dsac_params, v_high_of

    study = optuna.create_study(sampler=optuna.samplers.TPESampler(multivariate=True, n_startup_trials=3, seed=0))
    bands = []

    def objective(trial: optuna.Trial) -> float:
        band = sample_dsac_params(trial, n_actions=1, n_envs=1, additional_args=dict(using_her_replay_buffer=False))[
            "alpha_controller"
        ]
        bands.append((band["v_low"], band["v_high"]))
        return -abs(np.log(band["v_high"] / band["v_low"]) - 2.0)

    study.optimize(objective, n_trials=6)
    assert [trial.user_attrs["v_high"] for trial in study.trials] == [high for _, high in bands]  # in the study's report
    assert {"controller", "beta", "v_low", "v_high_fraction"} <= IntersectionSearchSpace().calculate(study).keys()
    assert all(1e-3 <= low and 1.1 * low <= high <= 20.0 for low, high in bands)
    assert v_high_of(0.1, 0.0) == pytest.approx(0.11) and v_high_of(0.1, 1.0) == pytest.approx(20.0)
    assert v_high_of(0.1, 0.5) == pytest.approx(np.sqrt(0.11 * 20.0))  # log-uniform on the range, as before


def test_a_trial_of_a_study_that_sampled_v_high_itself_still_replays():
    """The committed Pendulum study (docs/results/tuning_pendulum.json) drew v_high itself: its best trial converts as then."""
    import json

    study = json.loads((ROOT / "docs" / "results" / "tuning_pendulum.json").read_text())
    converted = json.loads(json.dumps(convert_dsac_params(study["best_trial"]["params"])))
    assert converted == study["best_hyperparams"] and converted["alpha_controller"]["v_high"] == pytest.approx(
        8.6352, abs=1e-4
    )
