"""Numerical faults: non-finite inputs are refused, non-finite losses stop training with a name."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_dsac import DSAC

TINY = dict(learning_starts=30, batch_size=16, policy_kwargs=dict(net_arch=[16, 16]), seed=0)


class Corrupt(gym.Wrapper):
    """Pendulum whose observation or reward turns NaN from env step ``at`` on."""

    def __init__(self, what: str, at: int = 40, value: float = np.nan):
        super().__init__(gym.make("Pendulum-v1"))
        self.what, self.at, self.value, self.steps = what, at, value, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps >= self.at:
            if self.what == "observation":
                obs = obs.copy()
                obs[1] = self.value
            else:
                reward = self.value
        return obs, reward, terminated, truncated, info


class ScaleReward(gym.RewardWrapper):
    def __init__(self, env: gym.Env, scale: float):
        super().__init__(env)
        self.scale = scale

    def reward(self, reward: float) -> float:
        return reward * self.scale


@pytest.mark.parametrize("what", ["observation", "reward"])
def test_non_finite_inputs_are_refused_by_default(what):
    model = DSAC("MlpPolicy", Corrupt(what), **TINY)
    with pytest.raises(ValueError, match=f"non-finite {what} at env step 40:"):
        model.learn(100)
    # Nothing corrupt reached the buffer
    assert np.isfinite(model.replay_buffer.observations[: model.replay_buffer.size()]).all()
    assert np.isfinite(model.replay_buffer.rewards[: model.replay_buffer.size()]).all()


class NanAtTheEnd(gym.Wrapper):
    """Pendulum whose episodes end at step ``length`` on a NaN observation (the VecEnv resets to a finite one)."""

    def __init__(self, length: int = 40):
        super().__init__(gym.make("Pendulum-v1"))
        self.length, self.steps = length, 0

    def reset(self, **kwargs):
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps == self.length:
            obs, terminated = np.full_like(obs, np.nan), True
        return obs, reward, terminated, truncated, info


def test_a_non_finite_terminal_observation_is_refused():
    # The NaN reaches the buffer as next_obs through info["terminal_observation"], not new_obs
    model = DSAC("MlpPolicy", NanAtTheEnd(), **TINY)
    with pytest.raises(ValueError, match="non-finite terminal observation at env step 40:"):
        model.learn(100)
    assert model.replay_buffer.size() == 39
    assert np.isfinite(model.replay_buffer.next_observations[: model.replay_buffer.size()]).all()


def test_a_non_finite_loss_stops_training_and_names_the_step():
    # With the input check off, a NaN reward reaches the update: the loss is caught
    model = DSAC("MlpPolicy", Corrupt("reward", at=35), check_inputs=False, **TINY)
    with pytest.raises(
        FloatingPointError, match=r"DSAC: critic_loss became nan at gradient step \d+ \(env step \d+\)"
    ) as error:
        model.learn(200)
    # Also a ValueError: rl-zoo3's Optuna objective prunes such a trial instead of stopping the study
    assert isinstance(error.value, ValueError)


def test_a_non_finite_parameter_is_caught_at_the_next_update(silent_logger):
    model = DSAC("MlpPolicy", "Pendulum-v1", **TINY)
    model.learn(40)
    with th.no_grad():
        next(model.critic.parameters()).fill_(float("inf"))
    n_updates = model._n_updates
    with pytest.raises(FloatingPointError, match=f"at gradient step {n_updates + 1} "):
        model.train(gradient_steps=3, batch_size=16)


@pytest.mark.parametrize("critic_type", ["gaussian", "quantile"])
def test_huge_rewards_stay_finite(silent_logger, critic_type):
    # Pendulum rewards times 1e6 (per-step targets near -1e6): no NaN or inf within the budget.
    # Adam moves the weights by about the learning rate per step, so the critic heads towards
    # the scale slowly (q_mean about -1e2 after 570 updates, against about -8 unscaled)
    env = ScaleReward(gym.make("Pendulum-v1"), 1e6)
    model = DSAC("MlpPolicy", env, critic_type=critic_type, learning_rate=1e-3, **TINY)
    model.learn(600)
    logged = model.logger.name_to_value
    assert np.isfinite(logged["train/critic_loss"]) and np.isfinite(logged["train/actor_loss"])
    assert all(th.isfinite(p).all() for p in model.policy.parameters())
    assert np.isfinite(logged["train/return_std"])
    assert logged["train/q_mean"] < -50  # moving towards the (negative) scaled returns
