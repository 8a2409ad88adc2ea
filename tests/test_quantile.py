"""The quantile critic (Ma et al. 2020) and the risk-sensitive actor objectives."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_dsac import DSAC
from sb3_dsac.common import quantile
from sb3_dsac.common.distribution import SoftTDTarget
from sb3_dsac.common.gaussian import GaussianReturns
from sb3_dsac.common.quantile import QuantileReturns, quantile_huber_loss, quantile_td_targets
from sb3_dsac.common.risk import RiskMeasure
from tests.test_dsac import fill_constant_buffer

SMALL = dict(learning_starts=64, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0, critic_type="quantile")


def quantile_value(spec: str, quantiles: th.Tensor) -> th.Tensor:
    """The quantile critic type's risk value of one set of quantiles."""
    return QuantileReturns().risk_value(quantiles, RiskMeasure.parse(spec))


def td_target(next_log_prob, rewards, dones, discounts, alpha) -> SoftTDTarget:
    return SoftTDTarget(rewards, (1.0 - dones) * discounts, alpha * next_log_prob)


def test_quantile_huber_loss_equals_the_hand_value():
    # Levels tau_hat = (0.25, 0.75); u = target - current
    current = th.tensor([[[0.0, 1.0]]])
    target = th.tensor([[[0.5, 3.0]]])
    # tau 0.25: u = 0.5 (huber 0.125), 3.0 (huber 2.5), both u > 0: weight 0.25
    # tau 0.75: u = -0.5 (0.125, u < 0: weight |0.75 - 1| = 0.25), 2.0 (1.5, weight 0.75)
    per_target = [0.25 * 0.125 + 0.25 * 0.125, 0.25 * 2.5 + 0.75 * 1.5]
    expected = sum(per_target) / 2  # summed over the online quantiles, averaged over the targets
    assert quantile_huber_loss(current, target).item() == pytest.approx(expected)
    assert expected == pytest.approx(0.90625)


def test_quantile_huber_loss_value_and_gradient_equal_sb3_contrib():
    from sb3_contrib.common.utils import quantile_huber_loss as contrib_loss

    th.manual_seed(0)
    current = (3 * th.randn(16, 2, 7)).requires_grad_(True)
    reference = current.detach().clone().requires_grad_(True)
    target = 3 * th.randn(16, 1, 9)
    loss = quantile_huber_loss(current, target)
    expected = contrib_loss(reference, target, sum_over_quantiles=True)
    loss.backward()
    expected.backward()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    assert th.allclose(current.grad, reference.grad, atol=1e-6)


def pairwise_quantile_huber_loss(current: th.Tensor, target: th.Tensor) -> th.Tensor:
    """The formula term by term, on the ``(..., N, N')`` pairs, in float64 (the reference of the tests)."""
    current, target = current.double(), target.double()
    taus = (th.arange(current.shape[-1], dtype=th.float64) + 0.5) / current.shape[-1]
    u = target.unsqueeze(-2) - current.unsqueeze(-1)
    huber = th.where(u.abs() <= 1, 0.5 * u.square(), u.abs() - 0.5)
    weight = (taus.unsqueeze(-1) - (u < 0).double()).abs()
    return (weight * huber).sum(dim=-2).mean()


@pytest.mark.parametrize(
    "current_shape, target_shape, offset",
    [((256, 2, 25), (256, 1, 25), 0.0), ((64, 2, 25), (64, 1, 46), 2000.0), ((16, 2, 7), (16, 2, 9), -50.0),
     ((32, 25), (32, 30), 0.0), ((8, 3, 5), (8, 1, 12), 1e4)],
)  # fmt: skip
def test_quantile_huber_loss_matches_sb3_contrib_at_every_shape_and_scale(current_shape, target_shape, offset):
    """Targets of another count, per-critic targets, 2-D inputs, returns in the thousands."""
    from sb3_contrib.common.utils import quantile_huber_loss as contrib_loss

    th.manual_seed(1)
    # As the critics give it: a transposed view (n_critics first in memory)
    current = (offset + 3 * th.randn(*current_shape)).transpose(0, -2).contiguous().transpose(0, -2)
    current.requires_grad_(True)
    reference = current.detach().double().requires_grad_(True)
    target = offset + 3 * th.randn(*target_shape)
    loss = quantile_huber_loss(current, target)
    expected = contrib_loss(reference, target.double(), sum_over_quantiles=True)
    loss.backward()
    expected.backward()
    assert loss.dtype == th.float32 and current.grad.dtype == th.float32
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    assert th.allclose(current.grad.double(), reference.grad, rtol=1e-5, atol=1e-9)


def test_quantile_huber_loss_at_ties_and_run_boundaries():
    """Targets equal to each other and exactly at u = -1, 0 and 1 from the online quantiles."""
    current = th.tensor([[[0.0, 1.0, 2.0, 2.0, 3.5]]], requires_grad=True)
    target = th.tensor([[[-1.0, 0.0, 1.0, 1.0, 2.0, 3.0, 3.0, 4.5]]])
    reference = current.detach().double().requires_grad_(True)
    loss, expected = quantile_huber_loss(current, target), pairwise_quantile_huber_loss(reference, target)
    loss.backward()
    expected.backward()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-7)
    assert th.allclose(current.grad.double(), reference.grad, atol=1e-8)


@pytest.fixture
def compiled_loss(monkeypatch):
    """The quantile module as outside the tests: its loss compiled at the first call (fresh, in this test)."""
    monkeypatch.setenv(quantile.COMPILE_ENV, "1")
    monkeypatch.setattr(quantile, "_fused_sums", None)
    th._dynamo.reset()
    yield quantile
    th._dynamo.reset()


@pytest.mark.parametrize("current_shape, target_shape", [((256, 2, 25), (256, 1, 25)), ((64, 2, 25), (64, 1, 46))])
def test_the_compiled_quantile_loss_equals_the_eager_one(compiled_loss, current_shape, target_shape):
    th.manual_seed(2)
    current = 100 + 3 * th.randn(*current_shape)
    target = 100 + 3 * th.randn(*target_shape)
    fused = compiled_loss._sums(current, target)
    assert compiled_loss._fused_sums is not False, "torch.compile failed here: the default path is the eager one"
    for value, expected in zip(fused, compiled_loss._eager_sums(current, target), strict=True):
        assert th.allclose(value, expected, rtol=1e-5, atol=1e-5)
    reference = current.double().requires_grad_(True)
    current.requires_grad_(True)
    loss, expected = quantile_huber_loss(current, target), pairwise_quantile_huber_loss(reference, target)
    loss.backward()
    expected.backward()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    assert th.allclose(current.grad.double(), reference.grad, rtol=1e-5, atol=1e-9)


def test_a_failed_compilation_warns_and_leaves_the_loss_eager(compiled_loss, monkeypatch, tmp_path):
    """No C++ compiler (an empty inductor cache, so that nothing compiled before is reused)."""
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(th._inductor.config.cpp, "cxx", (None, str(tmp_path / "no-such-compiler")))
    monkeypatch.setattr(th._inductor.config, "fx_graph_cache", False)
    current, target = th.randn(8, 2, 5), th.randn(8, 1, 6)
    with pytest.warns(UserWarning, match="torch.compile of the quantile loss failed"):
        value = compiled_loss._sums(current, target)
    assert compiled_loss._fused_sums is False
    for got, expected in zip(value, compiled_loss._eager_sums(current, target), strict=True):
        assert th.equal(got, expected)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_target_makes_the_loss_non_finite(bad):
    """The training loop's finite check must see it, wherever the bad target sorts to."""
    target = th.zeros(4, 1, 6)
    target[2, 0, 3] = bad
    assert not th.isfinite(quantile_huber_loss(th.zeros(4, 2, 5), target))
    current = th.zeros(4, 2, 5)
    current[1, 1, 0] = bad
    assert not th.isfinite(quantile_huber_loss(current, th.zeros(4, 1, 6)))


def test_quantile_targets_take_the_per_quantile_twin_minimum_and_mask_terminals():
    next_quantiles = th.tensor([[[1.0, 5.0, 6.0], [2.0, 3.0, 9.0]], [[1.0, 2.0, 3.0], [0.0, 4.0, 4.0]]])
    next_log_prob = th.tensor([[1.0], [2.0]])
    rewards = th.tensor([[0.5], [1.0]])
    dones = th.tensor([[0.0], [1.0]])
    targets = quantile_td_targets(next_quantiles, td_target(next_log_prob, rewards, dones, 0.9, th.tensor(0.1)))
    assert targets.shape == (2, 1, 3)
    expected_first = 0.5 + 0.9 * (th.tensor([1.0, 3.0, 6.0]) - 0.1)
    assert th.allclose(targets[0, 0], expected_first)
    assert th.allclose(targets[1, 0], th.full((3,), 1.0))  # terminal: the reward alone


def test_quantile_targets_can_drop_the_top_quantiles_like_tqc():
    next_quantiles = th.tensor([[[1.0, 5.0, 6.0], [2.0, 3.0, 9.0]]])
    zeros = th.zeros(1, 1)
    targets = quantile_td_targets(next_quantiles, td_target(zeros, zeros, zeros, 1.0, th.tensor(0.0)), top_quantiles_to_drop=1)
    # Pooled and sorted: 1 2 3 5 6 9; drop the top 1 per critic (2 in all)
    assert th.equal(targets[0, 0], th.tensor([1.0, 2.0, 3.0, 5.0]))
    discounts = th.tensor([[0.5]])
    targets = quantile_td_targets(
        next_quantiles, td_target(zeros, zeros, zeros, discounts, th.tensor(0.0)), top_quantiles_to_drop=0
    )
    assert th.equal(targets[0, 0], 0.5 * th.tensor([1.0, 2.0, 3.0, 5.0, 6.0, 9.0]))


@pytest.mark.parametrize("top_quantiles_to_drop", [None, 2])
def test_quantile_critic_converges_to_the_scaled_reward(silent_logger, top_quantiles_to_drop):
    # Terminal transitions with reward 1 and reward_scale 0.2: every quantile's target is 0.2
    model = DSAC("MlpPolicy", "Pendulum-v1", reward_scale=0.2, learning_rate=3e-3, ent_coef=0.1,
                 top_quantiles_to_drop=top_quantiles_to_drop, **dict(SMALL, n_quantiles=5))  # fmt: skip
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=1.0, done=True)
    model.train(gradient_steps=600, batch_size=64)
    obs = th.as_tensor(model.replay_buffer.observations[:256, 0])
    actions = th.as_tensor(model.replay_buffer.actions[:256, 0])
    with th.no_grad():
        quantiles = model.critic(obs, actions)
    assert quantiles.shape == (256, 2, 5)
    assert quantiles.mean().item() == pytest.approx(0.2, abs=0.03)
    # The logged variance is the variance across quantiles, near 0 for a deterministic return
    assert model.update_stats.return_variance[-1] < 0.01


def test_cvar_of_uniform_quantiles_is_the_mean_of_the_lowest_fraction():
    quantiles = th.arange(1.0, 9.0)  # 8 quantiles: 1 .. 8
    assert quantile_value("cvar_0.25", quantiles).item() == pytest.approx(1.5)
    assert quantile_value("cvar_0.5", quantiles).item() == pytest.approx(2.5)
    assert quantile_value("cvar_1", quantiles).item() == pytest.approx(4.5)
    # A level between two quantiles weighs the partial one by its share: eta = 0.1875 = 1.5 / 8
    weights = RiskMeasure.parse("cvar_0.1875").quantile_weights(8)
    assert th.allclose(weights, th.tensor([2 / 3, 1 / 3, 0, 0, 0, 0, 0, 0]))


def test_neutral_wang_and_mean_std_weights():
    quantiles = th.tensor([[-2.0, 0.0, 1.0, 5.0]])
    assert quantile_value("neutral", quantiles).item() == pytest.approx(1.0)
    # Wang with eta = 0 is the mean; eta < 0 moves weight to the low quantiles, eta > 0 to the high
    assert quantile_value("wang_0", quantiles).item() == pytest.approx(1.0)
    averse = RiskMeasure.parse("wang_-0.75").quantile_weights(4)
    seeking = RiskMeasure.parse("wang_0.75").quantile_weights(4)
    assert averse.sum().item() == pytest.approx(1.0) and seeking.sum().item() == pytest.approx(1.0)
    assert th.all(averse[:-1] > averse[1:]) and th.all(seeking[:-1] < seeking[1:])
    # w_0 = Phi(Phi^-1(0.25) + 0.75)
    assert averse[0].item() == pytest.approx(0.5 * (1 + math.erf((-0.6744898 + 0.75) / math.sqrt(2))), abs=1e-5)
    assert quantile_value("wang_-0.75", quantiles).item() < 1.0
    std = quantiles.std(unbiased=False).item()
    assert quantile_value("mean_std_0.5", quantiles).item() == pytest.approx(1.0 - 0.5 * std)


@pytest.mark.parametrize("spec", ["neutral", "cvar_0.1", "cvar_0.5", "wang_-0.75", "wang_0.3", "mean_std_1.5"])
def test_gaussian_closed_forms_match_the_quantile_limit(spec):
    # Many exact quantiles of N(2, 3^2): the quantile form converges to the Gaussian closed form
    n = 20_000
    levels = (th.arange(n, dtype=th.float64) + 0.5) / n
    quantiles = 2.0 + 3.0 * math.sqrt(2) * th.erfinv(2 * levels - 1)
    risk = RiskMeasure.parse(spec)
    gaussian = th.tensor([2.0, math.log(math.expm1(3.0))])  # (mu, softplus^-1 sigma) as the critic outputs them
    closed = GaussianReturns().risk_value(gaussian, risk).item()
    for dtype in (th.float32, th.float64):  # the weights take the critic output's dtype (a float64 policy's too)
        value = QuantileReturns().risk_value(quantiles.to(dtype), risk)
        assert value.dtype == dtype and value.item() == pytest.approx(closed, abs=0.01)


@pytest.mark.parametrize("spec", ["risky", "cvar_0", "cvar_1.5", "cvar_x", "wang_", "mean_std_nan", "CVaR_0.1"])
def test_bad_risk_strings_list_what_is_allowed(spec):
    with pytest.raises(
        ValueError, match=r"risk must be one of \('neutral', 'cvar_<eta in \(0, 1\]>', 'wang_<eta>', 'mean_std_<lambda>'\)"
    ):
        DSAC("MlpPolicy", "Pendulum-v1", risk=spec)


def test_risk_changes_the_actor_objective(silent_logger):
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    obs = th.randn(16, 3)
    with th.no_grad():
        quantiles = model.critic(obs, th.zeros(16, 1))
        neutral = model.returns.policy_value(quantiles, model.risk_measure)
        averse = model.returns.policy_value(quantiles, RiskMeasure.parse("cvar_0.2"))
    assert th.allclose(neutral[:, 0], quantiles.mean(-1).min(-1).values)
    # CVaR_0.2 of 25 quantiles: the mean of the 5 lowest levels, then the twin minimum
    assert th.allclose(averse[:, 0], quantiles[..., :5].mean(-1).min(-1).values, atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(top_quantiles_to_drop=2), "top_quantiles_to_drop=2 needs critic_type='quantile'"),
        (
            dict(critic_type="quantile", top_quantiles_to_drop=25),
            r"top_quantiles_to_drop must be None or an integer in \[0, n_quantiles=25\)",
        ),
        (dict(critic_type="quantile", top_quantiles_to_drop=-1), r"top_quantiles_to_drop must be None or an integer"),
        (dict(critic_type="quantile", n_quantiles=1), "n_quantiles must be an integer >= 2"),
    ],
)
def test_bad_quantile_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DSAC("MlpPolicy", "Pendulum-v1", **kwargs)


def test_save_load_restores_the_quantile_critic(tmp_path):
    model = DSAC("MlpPolicy", "Pendulum-v1", **dict(SMALL, n_quantiles=7), risk="cvar_0.3")
    model.learn(200)
    obs = np.stack([model.observation_space.sample() for _ in range(8)])
    model.save(tmp_path / "model.zip")
    loaded = DSAC.load(tmp_path / "model.zip")
    assert (loaded.critic_type, loaded.n_quantiles, loaded.risk) == ("quantile", 7, "cvar_0.3")
    assert loaded.risk_measure == RiskMeasure("cvar", 0.3)
    assert loaded.critic.output_dim == 7
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    with th.no_grad():
        t_obs, t_act = th.as_tensor(obs), th.zeros(8, 1)
        assert th.equal(model.critic(t_obs, t_act), loaded.critic(t_obs, t_act))


@pytest.mark.slow
def test_quantile_dsac_learns_pendulum():
    # Same budget and threshold as the Gaussian critic's learning test
    model = DSAC("MlpPolicy", "Pendulum-v1", critic_type="quantile", learning_rate=1e-3, seed=0)
    model.learn(6000)
    evaluation = Monitor(gym.make("Pendulum-v1"))
    evaluation.reset(seed=100)  # the same ten start states on every run
    mean_return, _ = evaluate_policy(model, evaluation, n_eval_episodes=10, deterministic=True)
    assert mean_return > -400, mean_return
