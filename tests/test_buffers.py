"""DSAC's default replay buffer and the rollout path's shortcuts: the same values as SB3's, less work."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.sac.policies import Actor

from sb3_dsac import DSAC
from sb3_dsac.common.buffers import DSACReplayBuffer

OBS = spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float64)
ACT = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def fill(buffer: ReplayBuffer, n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(n):
        obs, next_obs = rng.normal(size=(2, 1, 5)) * 1e3  # float64 values that float32 rounds
        buffer.add(obs, next_obs, rng.uniform(-1, 1, (1, 2)), rng.normal(size=1), rng.uniform(size=1) < 0.1, [{}])


@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_float64_observations_are_stored_as_float32_and_sample_as_sb3_then_cast(optimize_memory_usage):
    kwargs = dict(optimize_memory_usage=optimize_memory_usage, handle_timeout_termination=not optimize_memory_usage)
    ours, sb3 = DSACReplayBuffer(100, OBS, ACT, **kwargs), ReplayBuffer(100, OBS, ACT, **kwargs)
    fill(ours, 150), fill(sb3, 150)  # wraps around
    assert ours.observations.dtype == np.float32 and sb3.observations.dtype == np.float64
    assert ours.observations.nbytes * 2 == sb3.observations.nbytes
    np.random.seed(3)
    mine = ours.sample(64)
    np.random.seed(3)
    theirs = sb3.sample(64)
    assert mine.observations.dtype == th.float32
    th.testing.assert_close(mine.observations, theirs.observations.float(), rtol=0, atol=0)
    th.testing.assert_close(mine.next_observations, theirs.next_observations.float(), rtol=0, atol=0)
    for name in ("actions", "rewards", "dones"):
        th.testing.assert_close(getattr(mine, name), getattr(theirs, name), rtol=0, atol=0)


def test_a_sampled_batch_does_not_share_memory_with_the_buffer():
    buffer = DSACReplayBuffer(10, OBS, ACT)
    fill(buffer, 10)
    batch = buffer.sample(10)
    before = batch.observations.clone()
    buffer.observations[:] = 0.0
    buffer.actions[:] = 0.0
    th.testing.assert_close(batch.observations, before)
    assert batch.actions.abs().sum() > 0


def test_dsac_takes_it_for_box_observations_and_keeps_every_other_choice(tmp_path):
    model = DSAC("MlpPolicy", "InvertedPendulum-v4", buffer_size=500, learning_starts=50, seed=0)
    assert type(model.replay_buffer) is DSACReplayBuffer and model.replay_buffer.observations.dtype == np.float32
    model.learn(80)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    fresh = DSAC("MlpPolicy", "InvertedPendulum-v4", buffer_size=500, seed=1)
    fresh.load_replay_buffer(tmp_path / "buffer.pkl")
    assert type(fresh.replay_buffer) is DSACReplayBuffer and fresh.replay_buffer.pos == 80
    np.testing.assert_array_equal(fresh.replay_buffer.observations, model.replay_buffer.observations)
    model.save(tmp_path / "model")
    assert type(DSAC.load(tmp_path / "model", env=model.get_env()).replay_buffer) is DSACReplayBuffer

    # VecNormalize normalises the stored raw observations in float64: they stay float64, also in a model saved
    # without it and loaded with it (float32 before); the choice is not saved, so SB3's buffer loads a model of it
    env = VecNormalize(make_vec_env("InvertedPendulum-v4", n_envs=1, seed=0))
    normalised = DSAC("MlpPolicy", env, buffer_size=100)
    assert normalised.replay_buffer.observations.dtype == np.float64 and normalised.replay_buffer_kwargs == {}
    assert DSAC.load(tmp_path / "model", env=env).replay_buffer.observations.dtype == np.float64
    normalised.save(tmp_path / "normalised")
    loaded = DSAC.load(tmp_path / "normalised", env=env, replay_buffer_class=ReplayBuffer)  # a TypeError before
    assert type(loaded.replay_buffer) is ReplayBuffer
    # What the user asked for, and SB3's n-step buffer, are kept
    assert type(DSAC("MlpPolicy", "Pendulum-v1", replay_buffer_class=ReplayBuffer).replay_buffer) is ReplayBuffer
    assert type(DSAC("MlpPolicy", "Pendulum-v1", n_steps=3).replay_buffer) is NStepReplayBuffer


def test_the_actor_draws_the_actions_of_sb3s_actor():
    model = DSAC("MlpPolicy", "Pendulum-v1", seed=0)
    obs = th.randn(32, 3)
    for deterministic in (True, False):
        th.manual_seed(7)
        ours = model.actor(obs, deterministic=deterministic)
        th.manual_seed(7)
        theirs = Actor.forward(model.actor, obs, deterministic=deterministic)  # SB3's, through torch.distributions
        th.testing.assert_close(ours, theirs)
    assert not th.equal(model.actor(obs), model.actor(obs))  # stochastic


class CountingNorm(th.nn.BatchNorm1d):
    """A module with its own ``train()``, which must still be called."""

    calls = 0

    def train(self, mode: bool = True):
        CountingNorm.calls += 1
        return super().train(mode)


def test_training_mode_reaches_every_module_and_a_batch_norm_follows_it():
    model = DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), seed=0)
    model.actor.latent_pi.append(CountingNorm(8))
    for mode in (False, False, True, True, False):
        model.policy.set_training_mode(mode)
        assert model.policy.training == mode
        assert all(module.training == mode for module in [*model.actor.modules(), *model.critic.modules()])
    assert CountingNorm.calls == 3  # only the three changes of mode
    assert not any(module.training for module in model.critic_target.modules())
    # Evaluation mode uses the running statistics: the same actions for one observation alone or in a batch
    model.policy.set_training_mode(False)
    obs = th.randn(16, 3)
    th.testing.assert_close(model.actor(obs, deterministic=True)[:1], model.actor(obs[:1], deterministic=True))


def test_a_float64_env_trains_to_the_same_parameters_as_before_the_buffer_change():
    """The float32 storage casts where the batch cast was: a seeded run is the same with SB3's buffer."""

    def train(replay_buffer_class):
        model = DSAC(
            "MlpPolicy", gym.make("InvertedPendulum-v4"), buffer_size=300, learning_starts=40, batch_size=16,
            policy_kwargs=dict(net_arch=[16]), replay_buffer_class=replay_buffer_class, seed=4,
        )  # fmt: skip
        model.learn(120)
        return th.nn.utils.parameters_to_vector(model.policy.parameters())

    th.testing.assert_close(train(None), train(ReplayBuffer), rtol=0, atol=0)
