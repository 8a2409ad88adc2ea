"""DSAC as an SB3 algorithm: the update, its state, saving, vectorised envs, learning."""

import io
import math
import re
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_dsac import DSAC
from sb3_dsac.common.entropy import ENTROPY_UNITS, log_prob_shift
from sb3_dsac.dsac.policies import (
    DEFAULT_ACTIVATION_FN,
    DEFAULT_NET_ARCH,
    DSAC_T_ACTIVATION_FN,
    DSAC_T_NET_ARCH,
    DSACPolicy,
)


def small_dsac(env="Pendulum-v1", **kwargs) -> DSAC:
    params = dict(learning_starts=64, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0)
    params.update(kwargs)
    return DSAC("MlpPolicy", env, **params)


def fill_constant_buffer(model: DSAC, reward: float, done: bool, n: int = 256) -> None:
    """Store ``n`` transitions of one fixed reward and termination flag."""
    rng = np.random.default_rng(0)
    obs_dim = model.observation_space.shape[0]
    for _ in range(n):
        obs = rng.uniform(-1, 1, size=(1, obs_dim)).astype(np.float32)
        action = rng.uniform(-1, 1, size=(1, *model.action_space.shape)).astype(np.float32)
        model.replay_buffer.add(obs, obs, action, np.array([reward]), np.array([done]), [{}])


def params_of(module: th.nn.Module) -> list[th.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def changed(before: list[th.Tensor], module: th.nn.Module) -> bool:
    return any(not th.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))


@pytest.mark.parametrize(
    ("reward_scale", "done", "expected"),
    [
        # terminal: target = reward_scale * r, applied once
        (0.2, True, 0.2),
        (1.0, True, 1.0),
        # gamma = 0 without termination: the same fixed point
        (0.5, False, 0.5),
    ],
)
def test_critic_mean_converges_to_the_scaled_reward(silent_logger, reward_scale, done, expected):
    # With constant reward 1 the fixed point of the mean target is reward_scale (terminal) or
    # reward_scale / (1 - gamma); a missing (1 - done), a reward scale applied twice or
    # not at all each lands elsewhere (20, 0.04, 1).
    gamma = 0.99 if done else 0.0
    model = small_dsac(reward_scale=reward_scale, gamma=gamma, learning_rate=3e-3, ent_coef=0.1)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=1.0, done=done)
    # The buffer keeps raw rewards
    assert np.all(model.replay_buffer.rewards[:256] == 1.0)
    model.train(gradient_steps=600, batch_size=64)
    obs = th.as_tensor(model.replay_buffer.observations[:256, 0])
    actions = th.as_tensor(model.replay_buffer.actions[:256, 0])
    with th.no_grad():
        mean, _ = model.returns.moments(model.critic(obs, actions))
    assert mean.mean().item() == pytest.approx(expected, abs=0.05 * max(expected, 1.0))


def test_policy_delay_steps_actor_and_targets_every_second_update(silent_logger):
    model = small_dsac(policy_delay=2)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    for step in range(1, 7):
        actor, critic, target = params_of(model.actor), params_of(model.critic), params_of(model.critic_target)
        alpha = model.ent_coef_value
        model.train(gradient_steps=1, batch_size=32)
        assert changed(critic, model.critic), f"critic did not step at update {step}"
        assert changed(actor, model.actor) == (step % 2 == 0), f"actor at update {step}"
        assert changed(target, model.critic_target) == (step % 2 == 0), f"target at update {step}"
        assert (model.ent_coef_value != alpha) == (step % 2 == 0), f"alpha at update {step}"
    assert model._n_updates == 6


def test_actor_loss_leaves_the_critic_gradients_alone(silent_logger):
    model = small_dsac(policy_delay=1)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    model.train(gradient_steps=1, batch_size=32)
    critic_grads = [p.grad.clone() for p in model.critic.parameters()]
    model._actor_step(th.as_tensor(model.replay_buffer.observations[:32, 0]), th.tensor([0.1]))
    # The critic keeps the gradients of its own loss: the actor loss added nothing
    assert all(th.equal(g, p.grad) for g, p in zip(critic_grads, model.critic.parameters(), strict=True))


@pytest.mark.parametrize("tau", [0.005, 0.3])
def test_an_update_moves_each_target_parameter_by_tau_toward_the_online_one_and_gives_it_no_gradient(silent_logger, tau):
    """``target <- (1 - tau) target + tau online``, with the online critic as it is after its step: 1 - tau, 2 tau
    or the critic before its step would all move the targets, and a target computed with gradients would leave them."""
    model = small_dsac(policy_delay=1, tau=tau)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    model.train(gradient_steps=1, batch_size=32)  # the target critics now differ from the online ones
    target = params_of(model.critic_target)
    model.train(gradient_steps=1, batch_size=32)
    for before, online, after in zip(target, model.critic.parameters(), model.critic_target.parameters(), strict=True):
        assert th.allclose(after, before + tau * (online - before), atol=1e-7)
    assert all(parameter.grad is None for parameter in model.critic_target.parameters())


def test_the_soft_td_target_reads_the_target_critics_at_a_fresh_action_and_the_batch_discounts(silent_logger):
    """
    The next state's value comes from the target critics (an online critic there is a bug no convergence test at
    done=True or gamma=0 sees), at ``a' ~ pi(s')``; the discount is the batch's own where an n-step buffer gives
    one (gamma^k, k the steps it spans), gamma otherwise, and zero after a termination.
    """
    model = small_dsac(gamma=0.9)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    with th.no_grad():
        model.critic_target.q_net.layers[-1].bias.add_(5.0)  # the target critics differ from the online ones
    batch = model.replay_buffer.sample(4)
    batch = batch._replace(dones=th.tensor([[0.0], [1.0], [0.0], [1.0]]))
    ent_coef = th.tensor([0.1])
    th.manual_seed(3)
    next_out, target = model._soft_td_target(batch, ent_coef)
    th.manual_seed(3)
    with th.no_grad():
        actions, log_prob = model._policy_sample(batch.next_observations)
        assert th.equal(next_out, model.critic_target(batch.next_observations, actions))
        assert not th.allclose(next_out, model.critic(batch.next_observations, actions))
    assert th.equal(target.entropy_term, 0.1 * log_prob)
    assert th.allclose(target.not_done_discount, th.tensor([[0.9], [0.0], [0.9], [0.0]]))
    n_step = batch._replace(discounts=th.tensor([[0.5], [0.5], [0.25], [0.25]]))
    assert th.allclose(model._soft_td_target(n_step, ent_coef)[1].not_done_discount, th.tensor([[0.5], [0.0], [0.25], [0.0]]))


@pytest.mark.parametrize("update_order", ["sb3", "reference"])
@pytest.mark.parametrize("frozen", ["first layer", "whole actor"])
def test_frozen_actor_parameters_stay_and_the_rest_trains(silent_logger, update_order, frozen):
    # A user freezes part of the actor after construction (a pretrained layer), as SAC allows
    model = small_dsac(policy_delay=1, update_order=update_order)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    layers = model.actor.latent_pi[0] if frozen == "first layer" else model.actor
    for parameter in layers.parameters():
        parameter.requires_grad_(False)
    before = {name: p.detach().clone() for name, p in model.actor.named_parameters()}
    model.train(gradient_steps=3, batch_size=32)
    changed = {name for name, p in model.actor.named_parameters() if not th.equal(p, before[name])}
    frozen_names = {name for name, p in model.actor.named_parameters() if not p.requires_grad}
    assert not changed & frozen_names
    assert changed == set(before) - frozen_names  # every trainable one moved
    assert model.logger.name_to_value["train/n_updates"] == 3


def test_train_logs_the_sb3_keys(silent_logger):
    model = small_dsac()
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    model.train(gradient_steps=4, batch_size=32)
    logged = model.logger.name_to_value
    for key in ["train/ent_coef", "train/actor_loss", "train/critic_loss", "train/ent_coef_loss", "train/n_updates"]:
        assert key in logged, key
    assert logged["train/n_updates"] == 4
    assert logged["train/return_std"] > 0
    assert 0 < logged["train/return_std_min"] <= logged["train/return_std"]
    assert np.isfinite(logged["train/q_mean"])
    # The update statistics a controller reads: one value per gradient step
    assert len(model.update_stats.critic_loss) == 4
    assert len(model.update_stats.return_variance) == 4
    assert model.update_stats.return_variance[-1] > 0


def test_train_with_no_gradient_steps_changes_nothing(silent_logger):
    # SB3's learn() never calls train(0), a user may (SB3 SAC takes it): no step, no statistics, no error
    model = small_dsac()
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    actor, critic, alpha = params_of(model.actor), params_of(model.critic), model.ent_coef_value
    model.train(gradient_steps=0, batch_size=32)
    assert not changed(actor, model.actor) and not changed(critic, model.critic) and model.ent_coef_value == alpha
    assert model._n_updates == 0 and len(model.update_stats.critic_loss) == 0
    assert model.logger.name_to_value["train/n_updates"] == 0


def test_set_ent_coef_fixes_alpha_and_stops_the_dual_update(silent_logger):
    model = small_dsac(policy_delay=1)
    model.set_logger(silent_logger)
    assert model.learns_ent_coef
    tensor_before = model.log_ent_coef
    model.set_ent_coef(0.05)
    assert model.log_ent_coef is tensor_before  # filled in place: the optimiser still owns it
    assert not model.learns_ent_coef
    fill_constant_buffer(model, reward=0.5, done=False)
    model.train(gradient_steps=3, batch_size=32)
    assert model.ent_coef_value == pytest.approx(0.05)
    assert model.logger.name_to_value["train/ent_coef"] == pytest.approx(0.05)
    assert "train/ent_coef_loss" not in model.logger.name_to_value
    with pytest.raises(ValueError, match="ent_coef value must be a finite float > 0"):
        model.set_ent_coef(-1.0)


def test_unfreeze_ent_coef_gives_alpha_back_to_the_dual_update(silent_logger):
    model = small_dsac(policy_delay=1)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    model.set_ent_coef(0.2)
    model.unfreeze_ent_coef()
    assert model.learns_ent_coef
    model.train(gradient_steps=2, batch_size=32)
    assert model.ent_coef_value != pytest.approx(0.2, abs=1e-7)
    with pytest.raises(ValueError, match=r"ent_coef=0\.1 is fixed"):
        small_dsac(ent_coef=0.1).unfreeze_ent_coef()


def test_arguments_given_to_load_are_checked_and_take_effect(tmp_path):
    small_dsac().save(tmp_path / "model.zip")
    loaded = DSAC.load(tmp_path / "model.zip", risk="cvar_0.1", update_stats_window=7)
    assert loaded.risk_measure.kind == "cvar" and loaded.risk_measure.param == 0.1
    assert loaded.update_stats.critic_loss.maxlen == 7
    with pytest.raises(ValueError, match="risk must be one of"):
        DSAC.load(tmp_path / "model.zip", risk="bogus")


@pytest.mark.parametrize(
    ("saved", "given", "message"),
    [
        (
            dict(),
            dict(critic_type="quantile"),
            "critic_type='quantile', but this model's critic was built with critic_type='gaussian'",
        ),
        (dict(critic_type="quantile"), dict(critic_type="gaussian"), "built with critic_type='quantile'"),
        (
            dict(critic_type="quantile"),
            dict(n_quantiles=10),
            "n_quantiles=10, but this model's critic was built with n_quantiles=25",
        ),
    ],
)
def test_load_refuses_another_critic_than_the_saved_one(tmp_path, saved, given, message):
    # The critic is built from the saved policy_kwargs: a loss of another type would train it without an error
    small_dsac(**saved).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=re.escape(message)):
        DSAC.load(tmp_path / "model.zip", **given)


@pytest.mark.parametrize("saved_rate", [3e-4, None])
def test_an_alpha_learning_rate_given_to_load_takes_effect(tmp_path, silent_logger, saved_rate):
    small_dsac(ent_coef_learning_rate=saved_rate, learning_rate=5e-4).save(tmp_path / "model.zip")
    loaded = DSAC.load(tmp_path / "model.zip", ent_coef_learning_rate=1e-2)
    loaded.set_logger(silent_logger)
    fill_constant_buffer(loaded, reward=0.5, done=False)
    loaded.train(gradient_steps=1, batch_size=32)  # the loaded Adam state held the saved rate
    assert loaded.ent_coef_optimizer.param_groups[0]["lr"] == 1e-2


def test_std_bar_and_every_optimiser_survive_save_load(tmp_path):
    model = small_dsac()
    model.learn(300)
    model.set_ent_coef(0.3)
    model.save(tmp_path / "model.zip")
    loaded = DSAC.load(tmp_path / "model.zip")

    assert th.all(model.return_std_bar > 0)
    assert th.equal(loaded.return_std_bar, model.return_std_bar)
    assert loaded.ent_coef_value == pytest.approx(0.3)
    assert not loaded.learns_ent_coef
    for name in ["actor.optimizer", "critic.optimizer", "ent_coef_optimizer"]:
        original = model.get_parameters()[name]["state"]
        restored = loaded.get_parameters()[name]["state"]
        assert original.keys() == restored.keys() and len(original) > 0
        for key in original:
            for field in ("exp_avg", "exp_avg_sq", "step"):
                assert th.equal(original[key][field], restored[key][field]), (name, key, field)
    assert loaded.critic_type == "gaussian" and loaded.policy_delay == model.policy_delay


def test_save_load_gives_identical_predictions_and_resumes_with_the_buffer(tmp_path):
    model = small_dsac()
    model.learn(300)
    obs = np.stack([model.observation_space.sample() for _ in range(16)])
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    loaded = DSAC.load(tmp_path / "model.zip", env=make_vec_env("Pendulum-v1", n_envs=1))
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size() == 300
    np.testing.assert_array_equal(loaded.replay_buffer.observations[:300], model.replay_buffer.observations[:300])

    n_updates = loaded._n_updates
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == 400
    assert loaded._n_updates == n_updates + 100
    assert loaded.replay_buffer.size() == 400


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_two_envs_train(vec_env_cls):
    env = make_vec_env("Pendulum-v1", n_envs=2, vec_env_cls=vec_env_cls, seed=0)
    model = small_dsac(env)
    model.learn(200)
    assert model.num_timesteps == 200
    # Two transitions per env step land in the buffer, one per env
    assert model.replay_buffer.size() == 100 and model.replay_buffer.n_envs == 2
    assert model._n_updates > 0
    env.close()


def test_the_same_seed_gives_the_same_weights():
    def trained() -> dict[str, th.Tensor]:
        model = small_dsac(make_vec_env("Pendulum-v1", n_envs=2), seed=3)
        model.learn(300)
        return model.policy.state_dict()

    first, second = trained(), trained()
    assert first.keys() == second.keys()
    for key in first:
        assert th.equal(first[key], second[key]), key


def nets(model: DSAC) -> tuple[tuple[list[int], set[type]], tuple[list[int], set[type]]]:
    """The hidden widths and the activation types of the actor and of the critics."""

    def hidden(layers: th.nn.Module) -> tuple[list[int], set[type]]:
        widths = [layer.out_features for layer in layers if hasattr(layer, "out_features")]
        activations = {type(layer) for layer in layers if not hasattr(layer, "out_features")}
        return widths, activations

    return hidden(model.actor.latent_pi), hidden(model.critic.q_net.layers[:-1])


def test_the_default_nets_are_sacs_and_a_saved_model_names_them(tmp_path):
    model = DSAC("MlpPolicy", "Pendulum-v1")
    sac = ([256, 256], {th.nn.ReLU})
    assert nets(model) == (sac, sac)
    model.save(tmp_path / "model.zip")
    data, _, _ = load_from_zip_file(tmp_path / "model.zip")
    assert data["policy_kwargs"]["net_arch"] == [256, 256] and data["policy_kwargs"]["activation_fn"] is th.nn.ReLU
    assert nets(DSAC.load(tmp_path / "model.zip")) == (sac, sac)
    # What policy_kwargs leave out is SAC's, what they give is kept (None: the default)
    assert nets(DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[64]))) == (([64], {th.nn.ReLU}),) * 2
    tanh = DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(activation_fn=th.nn.Tanh, net_arch=None))
    assert nets(tanh) == (([256, 256], {th.nn.Tanh}),) * 2
    split = DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=dict(pi=[32], qf=[48, 48])))
    assert nets(split) == (([32], {th.nn.ReLU}), ([48, 48], {th.nn.ReLU}))


@pytest.mark.parametrize("left_out", [("net_arch", "activation_fn"), ("activation_fn",)])
def test_a_file_that_leaves_its_nets_out_loads_with_those_it_was_built_with(tmp_path, left_out):
    # Files saved while DSAC-T's nets were the default left out what they did not set (tests/data's name their
    # widths only: test_compat); such a file, written the way that version wrote it
    dsac_t = dict(net_arch=list(DSAC_T_NET_ARCH), activation_fn=DSAC_T_ACTIVATION_FN)
    model = DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dsac_t, seed=0)
    for name in left_out:
        del model.policy_kwargs[name]
    model.save(tmp_path / "model.zip")
    loaded = DSAC.load(tmp_path / "model.zip")
    assert nets(loaded) == ((list(DSAC_T_NET_ARCH), {DSAC_T_ACTIVATION_FN}),) * 2
    obs = np.array([[0.3, -0.2, 0.5]], dtype=np.float32)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    # Also when given the file's own policy_kwargs; others than the file's are refused, as SB3 refuses them
    stored = load_from_zip_file(tmp_path / "model.zip")[0]["policy_kwargs"]
    assert nets(DSAC.load(tmp_path / "model.zip", policy_kwargs=stored)) == nets(loaded)
    with pytest.raises(ValueError, match="policy kwargs"):
        DSAC.load(tmp_path / "model.zip", policy_kwargs={**stored, "net_arch": [64]})
    # Saved again, the file names them; a file object loads as a path does
    again = io.BytesIO()
    loaded.save(again)
    again.seek(0)
    assert load_from_zip_file(again)[0]["policy_kwargs"]["activation_fn"] is DSAC_T_ACTIVATION_FN
    again.seek(0)
    assert nets(DSAC.load(again)) == nets(loaded)


def test_a_policy_class_of_ones_own_keeps_its_own_default_nets():
    class Wide(DSACPolicy):
        def __init__(self, *args, net_arch=(512,), activation_fn=th.nn.ELU, **kwargs):
            super().__init__(*args, net_arch=list(net_arch), activation_fn=activation_fn, **kwargs)

    class Plain(DSACPolicy):
        pass

    assert nets(DSAC(Wide, "Pendulum-v1")) == (([512], {th.nn.ELU}),) * 2
    # DSACPolicy's own defaults are the same SAC nets
    assert nets(DSAC(Plain, "Pendulum-v1")) == ((list(DEFAULT_NET_ARCH), {DEFAULT_ACTIVATION_FN}),) * 2
    assert (list(DEFAULT_NET_ARCH), DEFAULT_ACTIVATION_FN) == ([256, 256], th.nn.ReLU)


def test_humanoid_runs():
    model = DSAC("MlpPolicy", "Humanoid-v4", learning_starts=100, seed=0)
    model.learn(300)
    assert model.num_timesteps == 300
    assert model._n_updates == 200
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])


@pytest.mark.slow
def test_dsac_learns_pendulum():
    # Random policies score about -1200 on Pendulum-v1; a working agent swings up (> -400).
    model = DSAC("MlpPolicy", "Pendulum-v1", learning_rate=1e-3, seed=0)
    model.learn(6000)
    evaluation = Monitor(gym.make("Pendulum-v1"))
    evaluation.reset(seed=100)  # the same ten start states on every run
    mean_return, _ = evaluate_policy(model, evaluation, n_eval_episodes=10, deterministic=True)
    assert mean_return > -400, mean_return


BAD_ARGUMENTS = [
    (dict(policy_delay=0), "policy_delay must be an integer >= 1"),
    (dict(policy_delay=1.5), "policy_delay must be an integer >= 1"),
    (dict(reward_scale=0.0), "reward_scale must be a finite float > 0"),
    (dict(reward_scale=-0.2), "reward_scale must be a finite float > 0"),
    (dict(tau_b=0.0), r"tau_b must be None \(= tau\) or in \(0, 1\]"),
    (dict(tau_b=1.5), r"tau_b must be None \(= tau\) or in \(0, 1\]"),
    (dict(clip_bound=-10.0), "clip_bound must be 'adaptive' or a float > 0"),
    (dict(clip_bound="fixed"), "clip_bound must be 'adaptive' or a float > 0"),
    (dict(critic_type="categorical"), r"critic_type must be one of \(.gaussian., .quantile.\)"),
    (dict(ent_coef="autox"), "ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>'"),
    (dict(ent_coef="auto_-1"), "ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>'"),
    (dict(ent_coef=0.0), "ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>'"),
    (dict(ent_coef="-0.1"), "ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>'"),
    (dict(ent_coef="nan"), "ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>'"),
    (dict(ent_coef="fixed"), "ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>'"),
    (dict(target_entropy="high"), r"target_entropy must be one of \('auto', 'reference'\) or a float"),
    (dict(entropy_units="nats"), r"entropy_units must be one of \('squashed', 'env'\)"),
    (dict(ent_coef_learning_rate=0), r"ent_coef_learning_rate must be None \(= learning_rate\) or a float > 0"),
    (dict(tau=-0.1), r"tau must be in \[0, 1\]"),
    (dict(tau=1.5), r"tau must be in \[0, 1\]"),
    (dict(gamma=1.01), r"gamma must be in \[0, 1\]"),
    (dict(batch_size=0), "batch_size must be an integer >= 1"),
    (dict(buffer_size=1e6), "buffer_size must be an integer >= 1"),
    (dict(learning_starts=-1), "learning_starts must be an integer >= 0"),
    (dict(gradient_steps=-2), r"gradient_steps must be an integer >= 0, or -1"),
    (dict(clip_bound=5.0, critic_type="quantile"), "clip_bound=5.0 needs critic_type='gaussian'"),
    (dict(critic_loss="dsac-t", critic_type="quantile"), "critic_loss='dsac-t' needs critic_type='gaussian'"),
    (dict(critic_loss="mse"), r"critic_loss must be one of \('dsac-t', 'dsac-t-2025'\)"),
    (dict(n_quantiles=10), "n_quantiles=10 needs critic_type='quantile'"),
    (dict(learning_rate=-1e-3), "learning_rate must be a float >= 0 or a schedule"),
    (dict(update_stats_window=0), "update_stats_window must be an integer >= 1"),
    (dict(matmul_precision="bf16"), r"matmul_precision must be one of \(None, 'highest', 'high', 'medium'\)"),
    (dict(update_order="dsac-t"), r"update_order must be one of \('sb3', 'reference'\)"),
    (dict(alpha_controller=dict(kind="cosine")), "alpha_controller must be None or a dict with kind in"),
    (dict(alpha_controller=dict(kind="linear_adaptive", v_low=1.0, v_high=0.5)), "v_low must be < v_high"),
    (
        dict(alpha_controller=dict(kind="linear_decay", gama_decay=0.1)),
        r"unknown argument\(s\) \['gama_decay'\] of linear_decay, allowed: \('gamma_decay', ",
    ),
    (
        dict(policy_kwargs=dict(critic_type="quantile")),
        r"critic_type='gaussian' and policy_kwargs\['critic_type'\]='quantile' disagree",
    ),
    (dict(policy_kwargs=dict(n_critics=0)), "n_critics must be an integer >= 1, got 0"),
    (dict(policy_kwargs=dict(n_critics=-1)), "n_critics must be an integer >= 1, got -1"),
    (dict(policy_kwargs=dict(n_critics=2.0)), "n_critics must be an integer >= 1, got 2.0"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD_ARGUMENTS)
def test_bad_arguments_raise_naming_them(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DSAC("MlpPolicy", "Pendulum-v1", **kwargs)


def test_ent_coef_as_text_is_read_as_sb3_sac_reads_it():
    """A float's text is a fixed alpha (SAC: ``float(ent_coef)``); ``"auto_<x>"`` is learned from x."""
    fixed = DSAC("MlpPolicy", "Pendulum-v1", ent_coef="0.1")
    assert fixed.ent_coef_value == pytest.approx(0.1) and not fixed.learns_ent_coef and fixed.ent_coef_optimizer is None
    learned = DSAC("MlpPolicy", "Pendulum-v1", ent_coef="auto_0.1")
    assert learned.ent_coef_value == pytest.approx(0.1) and learned.learns_ent_coef


def test_matmul_precision_holds_inside_the_update_only():
    model = DSAC("MlpPolicy", "Pendulum-v1", matmul_precision="medium", learning_starts=20, batch_size=16,
                 policy_kwargs=dict(net_arch=[16]), seed=0)  # fmt: skip
    seen: dict[str, set[str]] = {"critic": set(), "actor": set()}
    model.critic.register_forward_pre_hook(lambda *_: seen["critic"].add(th.get_float32_matmul_precision()))
    model.actor.latent_pi.register_forward_pre_hook(lambda *_: seen["actor"].add(th.get_float32_matmul_precision()))
    before = th.get_float32_matmul_precision()
    model.learn(40)
    assert seen["critic"] == {"medium"}  # the critic runs only in the update
    assert seen["actor"] == {"medium", before}  # the update, and the rollouts at the caller's precision
    assert th.get_float32_matmul_precision() == before
    assert DSAC("MlpPolicy", "Pendulum-v1").matmul_precision is None


def test_loading_a_file_of_another_algorithm_is_refused(tmp_path):
    from stable_baselines3 import SAC

    SAC("MlpPolicy", "Pendulum-v1").save(tmp_path / "sac.zip")
    with pytest.raises(
        TypeError, match="policy must be 'MlpPolicy', 'CnnPolicy', 'MultiInputPolicy' or a DSACPolicy subclass, got SACPolicy"
    ):
        DSAC.load(tmp_path / "sac.zip")
    (tmp_path / "notes.zip").write_text("not a model")
    with pytest.raises(ValueError, match="wasn't a zip-file"):
        DSAC.load(tmp_path / "notes.zip")


def test_a_discrete_action_space_is_refused_as_sb3_refuses_it():
    # Catchable as SB3's unsupported-space AssertionError, and as the TypeError of earlier versions
    for error in (AssertionError, TypeError):
        message = "DSAC needs a continuous action space: env.action_space must be a gymnasium.spaces.Box, got Discrete(2)"
        with pytest.raises(error, match=f"^{re.escape(message)}$"):
            DSAC("MlpPolicy", "CartPole-v1")


def test_reference_target_entropy_is_minus_dim_a_in_the_env_action_units(tmp_path):
    # Humanoid's 17 actions are bounded by +-0.4: -17 - 17 log(0.4) = -1.4231 in SB3's squashed units
    humanoid = DSAC("MlpPolicy", "Humanoid-v4", target_entropy="reference", buffer_size=1000, policy_kwargs=dict(net_arch=[8]))
    assert humanoid.temperature.target_entropy == pytest.approx(-17 - 17 * np.log(0.4)) == pytest.approx(-1.4231, abs=1e-4)
    # Pendulum's torque is bounded by +-2: -1 - log 2; the default stays SB3's -dim(A)
    assert small_dsac(target_entropy="reference").temperature.target_entropy == pytest.approx(-1 - np.log(2.0))
    assert small_dsac().temperature.target_entropy == -1.0
    model = small_dsac(target_entropy="reference")
    model.learn(80)
    assert model.logger.name_to_value["train/target_entropy"] == pytest.approx(-1 - np.log(2.0))
    model.save(tmp_path / "model.zip")
    assert DSAC.load(tmp_path / "model.zip").temperature.target_entropy == pytest.approx(-1 - np.log(2.0))
    humanoid.env.close()


@pytest.mark.parametrize(("tau", "tau_b", "follows_last_batch"), [(1.0, None, True), (1.0, 0.005, False), (0.005, 1.0, True)])
def test_tau_b_follows_tau_unless_given(silent_logger, tau, tau_b, follows_last_batch):
    # With an effective tau_b of 1, sigma_bar is the last batch's mean std, which train/return_std logs
    model = small_dsac(tau=tau, tau_b=tau_b)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    model.train(gradient_steps=3, batch_size=32)
    model.train(gradient_steps=1, batch_size=32)
    last_batch_std = model.logger.name_to_value["train/return_std"]
    assert (model.return_std_bar.mean().item() == pytest.approx(last_batch_std, rel=1e-5)) is follows_last_batch


@pytest.mark.parametrize("critic_loss", ["dsac-t", "dsac-t-2025"])
def test_the_critic_loss_reads_sigma_bar_after_it_took_in_the_batch(silent_logger, critic_loss):
    """DSAC-T's order (``dsac_v2.py``): the running std first takes in the batch's std, then weighs and bounds its loss."""
    from sb3_dsac.common.distribution import update_running_std

    model = small_dsac(tau_b=0.5, critic_loss=critic_loss)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=0.5, done=False)
    model.return_std_bar.copy_(th.tensor([3.0, 0.2]))  # far from the batch's std, which the net starts near 0.7
    batch = model.replay_buffer.sample(32)
    ent_coef = th.tensor([0.1])
    next_out, target = model._soft_td_target(batch, ent_coef)
    out = model.critic(batch.observations, batch.actions)
    before = model.return_std_bar.clone()
    after = update_running_std(before, model.returns.moments(out)[1].detach(), 0.5)

    def seeded(compute: Callable[[], th.Tensor]) -> float:
        th.manual_seed(5)  # the same draws of the sampled target
        return compute().item()

    loss = seeded(lambda: model._critic_loss(out, next_out, target, ent_coef)[0])
    assert th.allclose(model.return_std_bar, after)
    assert loss == pytest.approx(seeded(lambda: model.returns.loss(out, next_out, target, after)), rel=1e-6)
    assert loss != pytest.approx(seeded(lambda: model.returns.loss(out, next_out, target, before)), rel=1e-3)


def test_the_dual_step_equals_sb3_sacs_backpropagated_one():
    """The dual step is SB3 SAC's: the same loss and the same Adam steps as its ent_coef_loss."""
    from sb3_dsac.common.entropy import EntropyCoefficient

    ours = EntropyCoefficient("auto_0.5", target_entropy=-3.0, learning_rate=0.01)
    log_alpha = th.full((1,), math.log(0.5), requires_grad=True)
    optimizer = th.optim.Adam([log_alpha], lr=0.01)
    th.manual_seed(0)
    for _ in range(20):
        log_prob = th.randn(64, 1) * 2 - 1.0
        loss = ours.update(log_prob)
        expected = -(log_alpha * (log_prob + -3.0).detach()).mean()  # SB3 SAC's ent_coef_loss
        optimizer.zero_grad()
        expected.backward()
        optimizer.step()
        assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
        assert ours.log_ent_coef.item() == pytest.approx(log_alpha.item(), rel=1e-6)
    assert ours.log_ent_coef.requires_grad and ours.log_ent_coef.grad is not None


class LearningRateRecorder(BaseCallback):
    """After each ``train()``: the progress it ran at, and the learning rates of alpha's and the actor's optimisers."""

    def __init__(self):
        super().__init__()
        self.rows: list[tuple[float, float, float]] = []
        self._progress: float | None = None

    def _on_rollout_end(self) -> None:  # right before train(): the progress it will read
        self._progress = self.model._current_progress_remaining

    def _on_step(self) -> bool:
        if self._progress is not None and self.model._n_updates > 0:
            lrs = [self.model.ent_coef_optimizer.param_groups[0]["lr"], self.model.actor.optimizer.param_groups[0]["lr"]]
            self.rows.append((self._progress, *lrs))
            self._progress = None
        return True


def linear_schedule(start: float) -> Callable[[float], float]:
    """rl-zoo3's ``lin_<start>``: the learning rate falls linearly to 0 over the run."""
    return lambda progress_remaining: progress_remaining * start


@pytest.mark.parametrize("ent_coef_learning_rate", [None, 5e-4])
def test_the_alpha_optimiser_follows_the_learning_rate_schedule_unless_given_a_float(ent_coef_learning_rate):
    model = small_dsac(learning_rate=linear_schedule(1e-3), ent_coef_learning_rate=ent_coef_learning_rate)
    recorder = LearningRateRecorder()
    model.learn(300, callback=recorder)
    progress, alpha_lr, actor_lr = np.array(recorder.rows).T
    assert len(progress) == 300 - 64 - 1 and progress.max() > 0.75 and progress.min() < 0.01
    np.testing.assert_allclose(actor_lr, 1e-3 * progress, rtol=1e-12)
    expected = 1e-3 * progress if ent_coef_learning_rate is None else np.full_like(progress, 5e-4)
    np.testing.assert_allclose(alpha_lr, expected, rtol=1e-12)
    logged = model.logger.name_to_value
    assert logged["train/ent_coef_learning_rate"] == model.ent_coef_optimizer.param_groups[0]["lr"]
    assert logged["train/learning_rate"] == model.actor.optimizer.param_groups[0]["lr"]
    if ent_coef_learning_rate is None:  # SB3 SAC's alpha optimiser on the same schedule ends at the same rate
        sac = SAC("MlpPolicy", "Pendulum-v1", learning_rate=linear_schedule(1e-3), learning_starts=64, batch_size=32,
                  policy_kwargs=dict(net_arch=[32, 32]), seed=0)  # fmt: skip
        sac.learn(300)
        assert sac.ent_coef_optimizer.param_groups[0]["lr"] == model.ent_coef_optimizer.param_groups[0]["lr"]


def twin_models(silent_logger, **kwargs) -> dict[str, DSAC]:
    """The same model (weights, buffer) with ``entropy_units="squashed"`` and ``"env"``."""
    models = {}
    for units in ENTROPY_UNITS:
        models[units] = small_dsac(entropy_units=units, **kwargs)
        models[units].set_logger(silent_logger)
        fill_constant_buffer(models[units], reward=0.5, done=False)
    models["env"].set_parameters(models["squashed"].get_parameters())
    return models


def test_env_entropy_units_move_the_soft_td_target_by_alpha_times_the_log_half_widths(silent_logger):
    # Pendulum's torque is bounded by +-2: log pi in its units is SB3's [-1, 1] one minus log 2
    alpha, log_half_widths = 0.3, np.log(2.0)
    models = twin_models(silent_logger, ent_coef=alpha)
    assert models["env"]._log_prob_shift == pytest.approx(-log_half_widths)
    rng = np.random.default_rng(0)
    obs = th.as_tensor(rng.uniform(-1, 1, size=(32, 3)).astype(np.float32))
    done = th.as_tensor(rng.integers(0, 2, size=(32, 1)).astype(np.float32))
    batch = models["squashed"].replay_buffer.sample(32)._replace(next_observations=obs, dones=done)
    targets = {}
    for units, model in models.items():
        th.manual_seed(1)
        targets[units] = model._soft_td_target(batch, model.temperature.tensor())
    assert th.equal(targets["env"][0], targets["squashed"][0])  # the same a' and target critics
    entropy_env, entropy_squashed = targets["env"][1].entropy_term, targets["squashed"][1].entropy_term
    th.testing.assert_close(entropy_env - entropy_squashed, th.full_like(entropy_env, -alpha * log_half_widths))
    # y = r + gamma (1 - d) (next value - alpha log pi'): gamma * alpha * log 2 higher where not done, equal where done
    next_value = targets["env"][0][..., 0].min(dim=1, keepdim=True).values
    difference = targets["env"][1].of(next_value) - targets["squashed"][1].of(next_value)
    th.testing.assert_close(difference, 0.99 * (1 - done) * alpha * log_half_widths)


def test_env_entropy_units_move_the_actor_loss_by_alpha_times_the_log_half_widths(silent_logger):
    # The reference order reads the critics before their step: both actor losses see the same critics
    alpha, log_half_widths = 0.3, np.log(2.0)
    losses = {}
    for units, model in twin_models(silent_logger, ent_coef=alpha, update_order="reference").items():
        th.manual_seed(1), np.random.seed(1)
        model.train(gradient_steps=1, batch_size=32)
        losses[units] = model.logger.name_to_value["train/actor_loss"]
    assert losses["env"] - losses["squashed"] == pytest.approx(-alpha * log_half_widths, rel=1e-5)


@pytest.mark.parametrize(("target_entropy", "env_target"), [("reference", -1.0), ("auto", -1.0 + np.log(2.0))])
def test_env_entropy_units_give_the_dual_step_the_same_target_entropy_in_its_units(silent_logger, target_entropy, env_target):
    models = twin_models(silent_logger, target_entropy=target_entropy)
    assert models["env"].temperature.target_entropy == pytest.approx(env_target)
    assert models["squashed"].temperature.target_entropy == pytest.approx(env_target - np.log(2.0))
    for model in models.values():
        th.manual_seed(1), np.random.seed(1)
        model.train(gradient_steps=1, batch_size=32)
    # The same policy entropy asked for in both units: the same dual step
    assert models["env"].ent_coef_value == pytest.approx(models["squashed"].ent_coef_value, rel=1e-6)
    assert models["env"].ent_coef_value != 1.0


def test_humanoid_env_units_lower_the_entropy_bonus_by_15_6_alpha_per_step():
    humanoid_actions = gym.spaces.Box(-0.4, 0.4, shape=(17,), dtype=np.float32)
    assert log_prob_shift(humanoid_actions, "env") == pytest.approx(-17 * np.log(0.4)) == pytest.approx(15.58, abs=0.01)
    assert log_prob_shift(humanoid_actions, "squashed") == 0.0


def test_entropy_units_survive_save_load_and_older_files_load_with_sb3_units(tmp_path):
    small_dsac(entropy_units="env").save(tmp_path / "model.zip")
    loaded = DSAC.load(tmp_path / "model.zip")
    assert loaded.entropy_units == "env" and loaded._log_prob_shift == pytest.approx(-np.log(2.0))
    old = DSAC.load(Path(__file__).resolve().parent / "data" / "dsac-0.1.0-gaussian.zip")
    assert old.entropy_units == "squashed" and old._log_prob_shift == 0.0
    assert small_dsac().entropy_units == "squashed"


def test_a_load_with_other_entropy_units_converts_the_saved_target_entropy(tmp_path):
    # Pendulum's actions span +-2: in env units log pi is log 2 lower, the same target entropy log 2 higher
    small_dsac().save(tmp_path / "model.zip")  # target_entropy "auto": -1 in squashed units
    fresh = small_dsac(entropy_units="env").target_entropy
    assert fresh == pytest.approx(-1.0 + np.log(2.0))
    assert DSAC.load(tmp_path / "model.zip", entropy_units="env").target_entropy == pytest.approx(fresh)  # -1 before
    # A target given to load is in the units it loads with
    assert DSAC.load(tmp_path / "model.zip", entropy_units="env", target_entropy=-0.5).target_entropy == -0.5
    assert DSAC.load(tmp_path / "model.zip", entropy_units="env", target_entropy="auto").target_entropy == pytest.approx(fresh)
    assert DSAC.load(tmp_path / "model.zip", custom_objects=dict(target_entropy=-0.5)).target_entropy == -0.5
    assert DSAC.load(tmp_path / "model.zip").target_entropy == -1.0


def test_the_dual_update_switch_is_a_plain_saved_flag_and_learns_reads_no_tensor(tmp_path, monkeypatch):
    model = small_dsac()
    model.set_ent_coef(0.3)
    model.save(tmp_path / "model.zip")
    data, _, tensors = load_from_zip_file(tmp_path / "model.zip")
    assert data["ent_coef_frozen"] is True and "temperature.frozen_flag" not in tensors
    loaded = DSAC.load(tmp_path / "model.zip", device="cpu")
    assert type(loaded.temperature.frozen) is bool and loaded.temperature.frozen
    assert "ent_coef_frozen" not in loaded.__dict__  # held by the temperature only

    def read_a_tensor(*_args):
        raise AssertionError("learns read a tensor")

    monkeypatch.setattr(th.Tensor, "__bool__", read_a_tensor)
    monkeypatch.setattr(th.Tensor, "item", read_a_tensor)
    assert loaded.learns_ent_coef is False
    loaded.unfreeze_ent_coef()
    assert loaded.learns_ent_coef is True


def test_checking_the_arguments_sets_nothing():
    model = small_dsac(critic_type="quantile", n_quantiles=5, risk="cvar_0.5", alpha_controller=dict(kind="linear_decay"))
    before = dict(model.__dict__)
    model._check_arguments()
    assert model.__dict__.keys() == before.keys() and all(model.__dict__[k] is v for k, v in before.items())
    # What the arguments build is built once, with the model: the controller learn() attaches included
    assert model._make_alpha_controller() is model._make_alpha_controller()
