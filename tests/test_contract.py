"""The black-box contract SB3 holds its algorithms to, applied to DSAC with both critics."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv, IdentityEnvBox, SimpleMultiObsEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_dsac import DSAC
from sb3_dsac.dsac import DSACPolicy

CRITICS = [dict(critic_type="gaussian"), dict(critic_type="quantile", n_quantiles=5)]
TINY = dict(learning_starts=30, batch_size=16, policy_kwargs=dict(net_arch=[16, 16]), seed=0)


def tiny(env="Pendulum-v1", critic=None, **kwargs) -> DSAC:
    params = {**TINY, **(critic or {}), **kwargs}
    return DSAC("MlpPolicy", env, **params)


@pytest.fixture(params=CRITICS, ids=["gaussian", "quantile"])
def critic(request):
    return request.param


def critic_output(model: DSAC, obs: np.ndarray) -> th.Tensor:
    with th.no_grad():
        out = model.critic(th.as_tensor(obs), th.zeros(len(obs), 1))
    return out


def test_save_load_restores_every_tensor(tmp_path, critic):
    model = tiny(critic=critic)
    model.learn(120)
    obs = np.stack([model.observation_space.sample() for _ in range(4)])
    model.save(tmp_path / "m.zip")
    loaded = DSAC.load(tmp_path / "m.zip", env=make_vec_env("Pendulum-v1"))
    params, restored = model.get_parameters(), loaded.get_parameters()
    assert params.keys() == restored.keys() >= {"policy", "actor.optimizer", "critic.optimizer", "ent_coef_optimizer"}
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, loaded.policy.state_dict()[key]), key
    for name in ("log_ent_coef", "return_std_bar"):
        assert th.equal(getattr(model, name), getattr(loaded, name)), name
    assert th.equal(critic_output(model, obs), critic_output(loaded, obs))
    # The loaded optimisers hold the loaded parameters (not stale copies)
    assert loaded.critic.optimizer.param_groups[0]["params"][0] is next(loaded.critic.parameters())
    assert loaded.ent_coef_optimizer.param_groups[0]["params"][0] is loaded.log_ent_coef


def test_the_policy_alone_saves_and_loads(tmp_path, critic):
    model = tiny(critic=critic)
    model.learn(60)
    obs = np.stack([model.observation_space.sample() for _ in range(4)])
    model.policy.save(tmp_path / "policy.pt")
    policy = DSACPolicy.load(tmp_path / "policy.pt")
    assert policy.critic_type == critic["critic_type"]
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], policy.predict(obs, deterministic=True)[0])


def test_exclude_and_include_saved_parameters(tmp_path):
    model = tiny()
    model.save(tmp_path / "m.zip", exclude=["reward_scale"], include=["_last_obs"])
    loaded = DSAC.load(tmp_path / "m.zip")
    assert loaded.reward_scale == 1.0  # the constructor default: reward_scale was not saved
    assert hasattr(loaded, "_last_obs")
    custom = DSAC.load(tmp_path / "m.zip", custom_objects={"gamma": 0.5})
    assert custom.gamma == 0.5


def test_set_env_continues_on_a_new_env():
    model = tiny()
    model.learn(60)
    model.set_env(make_vec_env("Pendulum-v1", n_envs=1, seed=3))
    model.learn(60, reset_num_timesteps=False)
    assert model.num_timesteps == 120
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        model.set_env(make_vec_env("MountainCarContinuous-v0"))


def test_predict_single_and_vectorised_deterministic_and_not():
    model = tiny()
    single = model.observation_space.sample()
    action, state = model.predict(single, deterministic=True)
    assert action.shape == (1,) and state is None
    batch = np.stack([model.observation_space.sample() for _ in range(5)])
    actions, _ = model.predict(batch, deterministic=True)
    assert actions.shape == (5, 1)
    assert np.all(np.abs(actions) <= 2.0)  # rescaled to Pendulum's [-2, 2]
    np.testing.assert_array_equal(actions, model.predict(batch, deterministic=True)[0])
    th.manual_seed(0)
    stochastic = [model.predict(batch, deterministic=False)[0] for _ in range(3)]
    assert not np.allclose(stochastic[0], stochastic[1])


def test_a_plain_env_is_wrapped_automatically():
    model = tiny(gym.make("Pendulum-v1"))
    assert isinstance(model.get_env(), DummyVecEnv) and model.n_envs == 1
    model.learn(40)
    assert model.num_timesteps == 40


def test_training_with_a_seed_is_deterministic(critic):
    def weights() -> list[th.Tensor]:
        model = tiny(critic=critic, seed=7)
        model.learn(120)
        return [p.detach().clone() for p in model.policy.parameters()]

    assert all(th.equal(a, b) for a, b in zip(weights(), weights(), strict=True))


class StopAt(BaseCallback):
    def __init__(self, step: int):
        super().__init__()
        self.step = step
        self.calls = 0

    def _on_step(self) -> bool:
        self.calls += 1
        return self.num_timesteps < self.step


def test_a_callback_returning_false_stops_training(tmp_path):
    model = tiny()
    stop = StopAt(75)
    checkpoint = CheckpointCallback(save_freq=25, save_path=str(tmp_path))
    model.learn(1000, callback=[stop, checkpoint])
    assert model.num_timesteps == 75 and stop.calls == 75
    assert sorted(p.name for p in tmp_path.glob("*.zip")) == [
        "rl_model_25_steps.zip",
        "rl_model_50_steps.zip",
        "rl_model_75_steps.zip",
    ]


@pytest.mark.parametrize(
    ("train_freq", "gradient_steps", "expected_updates"),
    [
        # rollouts of 2 steps x 2 envs = 4 timesteps; the first update at 32 > learning_starts
        (2, 1, (800 - 32) // 4 + 1),
        # gradient_steps=-1: as many gradient steps as transitions collected (4 steps x 2 envs)
        (4, -1, 8 * ((800 - 32) // 8 + 1)),
    ],
)
def test_multi_env_train_freq_and_gradient_steps(train_freq, gradient_steps, expected_updates):
    model = tiny(make_vec_env("Pendulum-v1", n_envs=2, seed=0), train_freq=train_freq, gradient_steps=gradient_steps)
    model.learn(800)
    assert model.num_timesteps == 800 and model.replay_buffer.size() == 400
    assert model._n_updates == expected_updates


def test_episodic_train_freq():
    # Pendulum episodes last 200 steps: 4 rollouts, 2 gradient steps after each
    model = tiny(train_freq=(1, "episode"), gradient_steps=2)
    model.learn(800)
    assert model._n_updates == 8
    # SB3 itself refuses episodic rollouts with several envs
    with pytest.raises(AssertionError, match="only one env when doing episodic training"):
        tiny(make_vec_env("Pendulum-v1", n_envs=2), train_freq=(1, "episode")).learn(10)


def test_dict_observations_with_multi_input_policy(critic):
    env = SimpleMultiObsEnv(random_start=False, discrete_actions=False)
    model = DSAC("MultiInputPolicy", env, **{**TINY, **critic})
    model.learn(60)
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == env.action_space.shape and model._n_updates == 30


def test_image_observations_with_cnn_policy():
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)
    model = DSAC("CnnPolicy", env, buffer_size=200, **TINY)
    assert type(model.actor.features_extractor).__name__ == "NatureCNN"
    model.learn(50)
    assert model._n_updates == 20
    obs, _ = env.reset()
    assert model.predict(obs)[0].shape == env.action_space.shape


def test_vec_normalize_trains_and_saves_statistics(tmp_path):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0), gamma=0.99)
    model = tiny(env)
    model.learn(200)
    assert env.obs_rms.count > 100
    env.save(tmp_path / "vecnormalize.pkl")
    restored = VecNormalize.load(tmp_path / "vecnormalize.pkl", make_vec_env("Pendulum-v1", n_envs=2))
    np.testing.assert_allclose(restored.obs_rms.mean, env.obs_rms.mean)


def test_her_with_a_goal_env(critic):
    env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)
    model = DSAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
        **{**TINY, **critic},
    )
    model.learn(100)
    assert isinstance(model.replay_buffer, HerReplayBuffer) and model._n_updates == 70


class Float64Actions(gym.ActionWrapper):
    """Pendulum with a float64 action space."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.action_space = gym.spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float64)

    def action(self, action: np.ndarray) -> np.ndarray:
        assert action.dtype == np.float64
        return action.astype(np.float32)


def test_float64_box_actions():
    model = tiny(Float64Actions(gym.make("Pendulum-v1")))
    model.learn(60)
    action, _ = model.predict(model.observation_space.sample())
    assert action.dtype == np.float64 and model._n_updates == 30


def test_gsde_trains_and_resamples_noise(critic):
    model = tiny(IdentityEnvBox(ep_length=20), critic=critic, use_sde=True, sde_sample_freq=4)
    model.learn(80)
    assert model.actor.use_sde and model._n_updates == 50
    obs = model.observation_space.sample()
    assert np.isfinite(model.predict(obs, deterministic=False)[0]).all()


def test_n_step_returns_use_the_buffer_discounts():
    model = tiny(n_steps=3, gamma=0.9)
    model.learn(100)
    assert type(model.replay_buffer).__name__ == "NStepReplayBuffer" and model._n_updates == 70
    discounts = model.replay_buffer.sample(256).discounts.flatten()
    # gamma^3, or a lower power for the newest transitions whose 3 steps are not all collected yet
    powers = th.log(discounts) / np.log(0.9)
    assert th.allclose(powers, powers.round(), atol=1e-4) and set(powers.round().tolist()) <= {1.0, 2.0, 3.0}
    assert (powers.round() == 3).float().mean() > 0.9


def test_tau_zero_freezes_the_target_critics_as_sac_allows():
    model = tiny(tau=0.0)
    before = [p.clone() for p in model.critic_target.parameters()]
    model.learn(120)
    assert model._n_updates > 0
    assert all(th.equal(a, b) for a, b in zip(before, model.critic_target.parameters(), strict=True))
    assert not all(th.equal(a, b) for a, b in zip(before, model.critic.parameters(), strict=True))


def test_gradient_steps_zero_collects_without_training():
    model = tiny(gradient_steps=0)
    weights = [p.clone() for p in model.policy.parameters()]
    model.learn(150)
    assert model._n_updates == 0 and model.replay_buffer.size() == 150
    assert all(th.equal(a, b) for a, b in zip(weights, model.policy.parameters(), strict=True))


def test_tqc_spellings_of_the_quantile_settings_are_accepted():
    # TQC(..., policy_kwargs=dict(n_quantiles=10), top_quantiles_to_drop_per_net=2) as DSAC's quantile critic
    model = tiny(critic_type="quantile", policy_kwargs=dict(net_arch=[16], n_quantiles=10), top_quantiles_to_drop_per_net=2)
    assert (model.n_quantiles, model.top_quantiles_to_drop, model.critic.output_dim) == (10, 2, 10)
    agreeing = tiny(critic_type="quantile", n_quantiles=10, policy_kwargs=dict(net_arch=[16], n_quantiles=10))
    assert agreeing.n_quantiles == 10
    with pytest.raises(ValueError, match=r"n_quantiles=7 and policy_kwargs\['n_quantiles'\]=10 disagree"):
        tiny(critic_type="quantile", n_quantiles=7, policy_kwargs=dict(net_arch=[16], n_quantiles=10))
    with pytest.raises(ValueError, match="top_quantiles_to_drop=1 and top_quantiles_to_drop_per_net=2 disagree"):
        tiny(critic_type="quantile", top_quantiles_to_drop=1, top_quantiles_to_drop_per_net=2)
    with pytest.raises(ValueError, match="top_quantiles_to_drop=2 needs critic_type='quantile'"):
        tiny(top_quantiles_to_drop_per_net=2)
