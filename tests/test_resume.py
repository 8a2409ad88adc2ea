"""Resume loses nothing: save, load in a new process, continue."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sb3_dsac import DSAC
from sb3_dsac.callbacks import ExponentialDecayAlpha

ROOT = Path(__file__).resolve().parent.parent
CONTROLLER = dict(decay_rate=0.05, epoch_length=50, variance_source="reward", initial_alpha=0.5, window=400)

# Runs in a fresh interpreter: load, report what it found, train 200 more steps, report again
RESUME = """
import json, sys
import numpy as np
import torch as th
th.set_num_threads(1)
from sb3_dsac import DSAC
from sb3_dsac.callbacks import ExponentialDecayAlpha

folder, controller = sys.argv[1], json.loads(sys.argv[2])
model = DSAC.load(f"{folder}/model.zip", env=None)
from stable_baselines3.common.env_util import make_vec_env
model.set_env(make_vec_env("Pendulum-v1", n_envs=1, seed=1))
model.load_replay_buffer(f"{folder}/buffer.pkl")

def snapshot():
    state = model.alpha_controller_state
    return dict(num_timesteps=model.num_timesteps, n_updates=model._n_updates, alpha=model.ent_coef_value,
                std_bar=model.return_std_bar.tolist(), buffer_size=model.replay_buffer.size(),
                buffer_head=model.replay_buffer.observations[:300, 0].tolist(), epoch=state["epoch"],
                signal=list(state["signal"]), frozen=model.temperature.frozen)

loaded = snapshot()
model.learn(200, callback=ExponentialDecayAlpha(**controller), reset_num_timesteps=False)
json.dump(dict(loaded=loaded, after=snapshot()), open(f"{folder}/report.json", "w"))
"""


@pytest.mark.parametrize("critic_type", ["gaussian", "quantile"])
def test_resume_in_a_new_process_continues_exactly(tmp_path, critic_type):
    model = DSAC("MlpPolicy", "Pendulum-v1", critic_type=critic_type, learning_starts=50, batch_size=32,
                 policy_kwargs=dict(net_arch=[32, 32]), seed=0)  # fmt: skip
    model.learn(300, callback=ExponentialDecayAlpha(**CONTROLLER))
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    before = dict(
        num_timesteps=model.num_timesteps,
        n_updates=model._n_updates,
        alpha=model.ent_coef_value,
        std_bar=model.return_std_bar.tolist(),
        epoch=model.alpha_controller_state["epoch"],
        signal=list(model.alpha_controller_state["signal"]),
    )

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, "-c", RESUME, str(tmp_path), json.dumps(CONTROLLER)], check=True, env=env, timeout=600)
    report = json.loads((tmp_path / "report.json").read_text())
    loaded, after = report["loaded"], report["after"]

    # Loaded exactly as saved
    for key in ("num_timesteps", "n_updates", "alpha", "std_bar", "epoch", "signal"):
        assert loaded[key] == pytest.approx(before[key]), key
    assert loaded["buffer_size"] == 300 and loaded["frozen"] is True
    np.testing.assert_array_equal(np.array(loaded["buffer_head"]), model.replay_buffer.observations[:300, 0])

    # ...and continued from there
    assert after["num_timesteps"] == 500
    assert after["n_updates"] == before["n_updates"] + 200
    assert after["buffer_size"] == 500
    assert after["buffer_head"] == loaded["buffer_head"]
    assert after["epoch"] == before["epoch"] + 4
    # Eq. 18, plain form, from the alpha_0 of the first run: alpha_i = alpha_0 exp(-lambda i)
    assert before["alpha"] == pytest.approx(CONTROLLER["initial_alpha"] * np.exp(-CONTROLLER["decay_rate"] * before["epoch"]))
    assert after["alpha"] == pytest.approx(
        CONTROLLER["initial_alpha"] * np.exp(-CONTROLLER["decay_rate"] * after["epoch"]), rel=1e-5
    )
    # The reward window (400 values) kept the last 200 saved values and appended the 200 new ones
    assert len(before["signal"]) == 300 and len(after["signal"]) == 400
    assert after["signal"][:200] == pytest.approx(before["signal"][100:])
    if critic_type == "gaussian":
        assert after["std_bar"] != before["std_bar"]  # sigma_bar kept moving from its saved value


def test_a_mujoco_vec_env_put_back_from_its_saved_state_steps_on_as_the_one_that_went_on(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env

    from zoo_scripts.run_state import set_vec_env_state, vec_env_state

    def steps(venv, actions):
        out = [venv.step(action) for action in actions]  # (obs, rewards, dones, infos) per step
        return [np.stack([step[i] for step in out]) for i in range(3)]

    original = make_vec_env("Hopper-v4", n_envs=2, seed=0, monitor_dir=str(tmp_path / "a"))
    original.reset()
    rng = np.random.default_rng(0)
    steps(original, rng.uniform(-1, 1, (300, 2, 3)))  # past the first falls: mid-episode, after auto-resets
    saved = vec_env_state(original)
    actions = rng.uniform(-1, 1, (300, 2, 3))
    went_on = steps(original, actions)

    rebuilt = make_vec_env("Hopper-v4", n_envs=2, seed=5, monitor_dir=str(tmp_path / "b"))  # another seed: fresh state
    rebuilt.reset()
    set_vec_env_state(rebuilt, saved)
    put_back = steps(rebuilt, actions)
    assert went_on[2].any()  # episodes ended (and the envs reset from their generators) after the save
    for a, b in zip(went_on, put_back, strict=True):
        assert np.array_equal(a, b)
    assert rebuilt.envs[0].get_episode_rewards() == original.envs[0].get_episode_rewards()

    bare = make_vec_env("Hopper-v4", n_envs=1, seed=0)
    with pytest.raises(ValueError, match="the saved VecEnv has 3 layers and envs, this one 2"):
        set_vec_env_state(bare, saved)
