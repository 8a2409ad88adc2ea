"""The overestimation meter on constructed cases and on real SAC / TQC / DSAC models."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import TQC
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

from sb3_dsac import DSAC
from sb3_dsac.callbacks import QBiasCallback, soft_returns
from sb3_dsac.callbacks.q_bias import q_estimate

TINY = dict(learning_starts=30, batch_size=16, policy_kwargs=dict(net_arch=[16, 16]), seed=0)


class ThreeSteps(gym.Env):
    """Reward 1 at every step; terminates (or is truncated) after three steps."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def __init__(self, truncate: bool = False):
        self.truncate, self.t = truncate, 0

    def reset(self, seed=None, options=None):
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        end = self.t == 3
        return np.full(2, self.t / 3, dtype=np.float32), 1.0, end and not self.truncate, end and self.truncate, {}


def test_soft_returns_equal_the_hand_values():
    returns = soft_returns(np.array([1.0, 2.0, 3.0]), np.array([0.5, -1.0, 2.0]), gamma=0.9, alpha=0.1)
    # G2 = 3; G1 = 2 + 0.9 (3 - 0.1 * 2) = 4.52; G0 = 1 + 0.9 (4.52 - 0.1 * -1) = 5.158
    np.testing.assert_allclose(returns, [5.158, 4.52, 3.0])
    bootstrapped = soft_returns(np.array([1.0]), np.array([0.0]), gamma=0.5, alpha=0.1, bootstrap=4.0)
    np.testing.assert_allclose(bootstrapped, [3.0])


@pytest.mark.parametrize("n_steps", [1, 2, 3])
@pytest.mark.parametrize("truncate", [False, True])
def test_soft_returns_are_the_fixed_point_of_sb3s_n_step_target(n_steps, truncate):
    """G_t = R + discount (1 - done) (G_next - alpha log pi_next), with R, discount, done from SB3's NStepReplayBuffer."""
    gamma, alpha, length, bootstrap = 0.9, 0.3, 7, 5.0 if truncate else 0.0
    rng = np.random.default_rng(0)
    rewards, log_probs = rng.normal(size=length), rng.normal(size=length)
    space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    buffer = NStepReplayBuffer(length + 1, space, space, n_steps=n_steps, gamma=gamma)
    for t in range(length):
        end = t == length - 1
        info = {"TimeLimit.truncated": end and truncate}
        obs, next_obs = np.array([[t]], dtype=np.float32), np.array([[t + 1]], dtype=np.float32)
        buffer.add(obs, next_obs, np.zeros((1, 1)), np.array([rewards[t]]), np.array([end]), [info])
    samples = buffer._get_samples(np.arange(length))
    following = samples.next_observations[:, 0].long().numpy()  # the step the target bootstraps at
    returns = soft_returns(rewards, log_probs, gamma, alpha, bootstrap, n_steps)
    soft_values = np.append(returns - alpha * log_probs, bootstrap)  # at steps 0 .. T
    target = samples.rewards[:, 0].numpy() + (
        samples.discounts[:, 0].numpy() * (1 - samples.dones[:, 0].numpy()) * soft_values[following]
    )
    np.testing.assert_allclose(returns, target, rtol=1e-5)
    assert np.all(following <= length) and (n_steps == 1 or np.any(following - np.arange(length) > 1))


@pytest.mark.parametrize("truncate", [False, True])
def test_q_bias_of_a_known_critic_equals_the_hand_value(silent_logger, truncate):
    # Both critics output the mean 2.0 everywhere; alpha ~ 0; rewards 1 scaled by 0.5; gamma 0.9
    model = DSAC("MlpPolicy", ThreeSteps(), gamma=0.9, reward_scale=0.5, ent_coef=1e-12, **TINY)
    last = [m for m in model.critic.q_net.layers if hasattr(m, "weight")][-1]
    with th.no_grad():
        last.weight.zero_()
        last.bias[:, 0, 0] = 2.0
    model.set_logger(silent_logger)
    meter = QBiasCallback(ThreeSteps(truncate), n_episodes=2)
    meter.init_callback(model)
    biases = meter.evaluate()
    returns = np.array([0.5 * (1 + 0.9 + 0.81), 0.5 * (1 + 0.9), 0.5])
    if truncate:  # bootstrapped with the critic's value 2.0 at the last state
        returns += 2.0 * 0.9 ** np.array([3, 2, 1])
    expected = np.tile(2.0 - returns, 2)
    np.testing.assert_allclose(biases, expected, atol=1e-6)
    assert model.logger.name_to_value["eval/q_bias"] == pytest.approx(expected.mean())
    assert model.logger.name_to_value["eval/q_bias_std"] == pytest.approx(expected.std())
    if truncate:  # the critic is off by 2 - 0.5 / (1 - 0.9) = -3 everywhere; the meter reads the documented share
        gamma, horizon = 0.9, 3
        share = 1 - gamma * (1 - gamma**horizon) / ((1 - gamma) * horizon)
        assert biases.mean() == pytest.approx(-3.0 * share, abs=1e-5)  # 0.187 of it


def test_the_meter_reads_the_models_n_step_target(silent_logger):
    # n_steps 3 on three-step episodes: the target never takes the entropy term, whatever alpha and log pi are
    model = DSAC("MlpPolicy", ThreeSteps(), gamma=0.9, reward_scale=0.5, ent_coef=0.5, n_steps=3, **TINY)
    assert model.replay_buffer.n_steps == 3
    last = [m for m in model.critic.q_net.layers if hasattr(m, "weight")][-1]
    with th.no_grad():
        last.weight.zero_()
        last.bias[:, 0, 0] = 2.0
    model.set_logger(silent_logger)
    meter = QBiasCallback(ThreeSteps(), n_episodes=2)
    meter.init_callback(model)
    returns = np.array([0.5 * (1 + 0.9 + 0.81), 0.5 * (1 + 0.9), 0.5])
    np.testing.assert_allclose(meter.evaluate(), np.tile(2.0 - returns, 2), atol=1e-6)


@pytest.mark.parametrize("top_quantiles_to_drop, expected", [(None, 1.0), (1, 3.0)])
def test_the_quantile_critics_estimate_is_the_value_its_actor_takes(top_quantiles_to_drop, expected):
    # Critic 0 predicts the quantiles 0, 1, 2 and critic 1 predicts 4, 5, 6 everywhere. The actor takes the twin
    # minimum of the means (1), or with truncation the mean over the critics (3), as TQC, which the meter reads so
    model = DSAC(
        "MlpPolicy", ThreeSteps(), critic_type="quantile", n_quantiles=3, top_quantiles_to_drop=top_quantiles_to_drop, **TINY
    )
    last = [m for m in model.critic.q_net.layers if hasattr(m, "weight")][-1]
    with th.no_grad():
        last.weight.zero_()
        last.bias[:, 0, :] = th.tensor([[0.0, 1.0, 2.0], [4.0, 5.0, 6.0]])
    obs, actions = th.zeros(4, 2), th.zeros(4, 1)
    np.testing.assert_allclose(q_estimate(model, obs, actions).numpy(), [expected] * 4)
    with th.no_grad():
        value = model.returns.policy_value(model.critic(obs, actions), model.risk_measure)
    np.testing.assert_allclose(value.squeeze(1).numpy(), [expected] * 4)


@pytest.mark.parametrize("algo", [DSAC, SAC, TQC])
def test_the_meter_runs_during_training_of_each_algorithm(tmp_path, algo):
    kwargs = dict(TINY)
    if algo is TQC:
        kwargs["policy_kwargs"] = dict(net_arch=[16, 16], n_quantiles=5)
    model = algo("MlpPolicy", "Pendulum-v1", **kwargs)
    meter = QBiasCallback(gym.make("Pendulum-v1"), eval_freq=100, n_episodes=1, log_path=str(tmp_path))
    model.learn(200, callback=meter)
    assert [step for step, _, _ in meter.history] == [100, 200]
    saved = np.load(tmp_path / "q_bias.npz")
    np.testing.assert_array_equal(saved["arr_0"], [100, 200])
    assert np.all(np.isfinite(saved["arr_1"])) and np.all(saved["arr_2"] >= 0)


@pytest.mark.parametrize("algo", [DSAC, SAC])
def test_a_run_with_the_meter_is_the_run_without_it(algo):
    """The meter's action draws must not shift the training's random stream (the same seed, the same networks)."""
    params = []
    for meter in (None, QBiasCallback(gym.make("Pendulum-v1"), eval_freq=50, n_episodes=1)):
        model = algo("MlpPolicy", "Pendulum-v1", **TINY)
        model.learn(120, callback=meter)
        params.append(th.nn.utils.parameters_to_vector(model.policy.parameters()))
    assert meter.history  # it evaluated
    th.testing.assert_close(params[0], params[1], rtol=0, atol=0)


def test_the_meter_counts_env_steps_of_all_envs_and_of_the_run_it_resumes():
    model = DSAC("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=3, seed=0), **TINY)
    meter = QBiasCallback(gym.make("Pendulum-v1"), eval_freq=100, n_episodes=1)
    model.learn(240, callback=meter)  # steps 3, 6, ..., 240: crosses 100 at 102, 200 at 201
    assert [step for step, _, _ in meter.history] == [102, 201]
    model.learn(120, callback=meter, reset_num_timesteps=False)  # 243, ..., 360: 300 at 300
    assert [step for step, _, _ in meter.history] == [102, 201, 300]


class ThreeStepsWideActions(ThreeSteps):
    """ThreeSteps with actions bounded by +-2: log pi in its units is SB3's minus log 2."""

    action_space = gym.spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32)


def test_the_meter_reads_log_pi_in_the_models_entropy_units(silent_logger):
    alpha, gamma, shift = 0.5, 0.9, -np.log(2.0)
    biases = {}
    for units in ("squashed", "env"):
        model = DSAC("MlpPolicy", ThreeStepsWideActions(), gamma=gamma, ent_coef=alpha, entropy_units=units, **TINY)
        model.set_logger(silent_logger)
        meter = QBiasCallback(ThreeStepsWideActions(), n_episodes=1)
        meter.init_callback(model)
        th.manual_seed(3)
        biases[units] = meter.evaluate()
    # G_t holds -alpha gamma^k log pi for k >= 1: shifted by -alpha shift sum_k gamma^k, so Q - G by +alpha shift ...
    expected = alpha * shift * np.array([gamma + gamma**2, gamma, 0.0])
    np.testing.assert_allclose(biases["env"] - biases["squashed"], expected, atol=1e-5)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        (dict(eval_freq=0), ValueError, r"eval_freq must be an integer >= 1 \(env steps\), got 0"),
        (dict(eval_freq=-5), ValueError, "eval_freq must be an integer >= 1"),
        (dict(eval_freq=2.5), ValueError, "eval_freq must be an integer >= 1"),
        (dict(n_episodes=0), ValueError, "n_episodes must be an integer >= 1, got 0"),
        (dict(eval_env="Pendulum-v1"), TypeError, r"eval_env must be a single gymnasium.Env \(not vectorised\), got str"),
        (dict(eval_env=make_vec_env("Pendulum-v1")), TypeError, "eval_env must be a single gymnasium.Env .* got DummyVecEnv"),
    ],
)
def test_bad_meter_arguments_raise_naming_them(kwargs, error, message):
    # Before: a ZeroDivisionError at the first step, no evaluation ever, or an error from numpy or the env
    with pytest.raises(error, match=message):
        QBiasCallback(**{"eval_env": gym.make("Pendulum-v1"), **kwargs})


def test_a_model_on_vecnormalize_is_refused():
    # Its critic learns normalised rewards from normalised observations, which the single eval_env does not give
    from stable_baselines3.common.vec_env import VecNormalize

    model = DSAC("MlpPolicy", VecNormalize(make_vec_env("Pendulum-v1")), **TINY)
    with pytest.raises(ValueError, match="QBiasCallback: the model trains on a VecNormalize env"):
        model.learn(10, callback=QBiasCallback(gym.make("Pendulum-v1")))
