"""The DSAC-T formulas of sb3_dsac.common.gaussian on hand-made tensors."""

import io

import pytest
import torch as th

from sb3_dsac.common.distribution import SoftTDTarget, update_running_std
from sb3_dsac.common.gaussian import (
    LOSS_EPS,
    GaussianReturns,
    clip_target_sample,
    gaussian_critic_loss,
    gaussian_critic_loss_2025,
    gaussian_td_targets,
)


def td_target(next_log_prob, rewards, dones, discounts, alpha) -> SoftTDTarget:
    return SoftTDTarget(rewards, (1.0 - dones) * discounts, alpha * next_log_prob)


def test_critic_loss_gradients_equal_closed_forms():
    mean = th.tensor([[1.0, -0.5], [2.0, 0.3], [0.0, 4.0]], requires_grad=True)
    std = th.tensor([[0.5, 1.5], [2.0, 0.2], [1.0, 3.0]], requires_grad=True)
    target_mean = th.tensor([[1.5], [-1.0], [2.0]])
    target_clipped = th.tensor([[0.2, 1.0], [2.5, 0.0], [-1.0, 5.0]])
    std_bar = th.tensor([0.8, 1.7])
    loss = gaussian_critic_loss(mean, std, target_mean, target_clipped, std_bar)
    loss.backward()

    batch = mean.shape[0]
    w = std_bar.square() + LOSS_EPS
    m, s = mean.detach(), std.detach()
    expected_dmu = w * (m - target_mean) / (s.square() + LOSS_EPS) / batch
    expected_dsigma = w * (s.square() - (m - target_clipped).square()) / (s.pow(3) + LOSS_EPS) / batch
    assert th.allclose(mean.grad, expected_dmu, atol=1e-6)
    assert th.allclose(std.grad, expected_dsigma, atol=1e-6)
    # The weights w are constants: no gradient flows into sigma_bar or the targets
    assert not std_bar.requires_grad


def test_targets_take_the_twin_with_the_smaller_mean_and_mask_terminals():
    th.manual_seed(0)
    next_mean = th.tensor([[5.0, 3.0], [-1.0, 2.0], [4.0, 7.0]])
    # The twin with the larger mean has a huge std: a sample from it would be far from its mean
    next_std = th.tensor([[1e6, 0.0], [0.0, 1e6], [0.0, 1e6]])
    next_log_prob = th.tensor([[-1.0], [0.5], [2.0]])
    rewards = th.tensor([[1.0], [2.0], [3.0]])
    dones = th.tensor([[0.0], [0.0], [1.0]])
    alpha = th.tensor(0.5)
    target_mean, target_sample = gaussian_td_targets(next_mean, next_std, td_target(next_log_prob, rewards, dones, 0.9, alpha))

    soft_next = th.tensor([[3.0], [-1.0], [4.0]]) - 0.5 * next_log_prob
    expected = rewards + 0.9 * th.tensor([[1.0], [1.0], [0.0]]) * soft_next
    assert th.allclose(target_mean, expected)
    # std 0 on the chosen twin: the sample equals the mean target
    assert th.allclose(target_sample, expected)
    # A terminal transition is the reward alone
    assert target_mean[2, 0] == 3.0


def test_targets_use_per_transition_discounts():
    next_mean = th.tensor([[2.0, 2.0], [2.0, 2.0]])
    next_std = th.zeros(2, 2)
    zeros = th.zeros(2, 1)
    discounts = th.tensor([[0.5], [0.25]])
    target_mean, _ = gaussian_td_targets(
        next_mean, next_std, td_target(zeros, th.ones(2, 1), zeros, discounts, th.tensor(1.0))
    )
    assert th.allclose(target_mean, th.tensor([[2.0], [1.5]]))


def test_sampled_target_noise_is_clipped_to_three_std():
    th.manual_seed(0)
    n = 200_000
    next_mean = th.zeros(n, 2)
    next_std = th.ones(n, 2)
    zeros = th.zeros(n, 1)
    _, target_sample = gaussian_td_targets(next_mean, next_std, td_target(zeros, zeros, zeros, 1.0, th.tensor(0.0)))
    assert target_sample.abs().max() <= 3.0
    assert target_sample.abs().max() > 2.9  # the clip is reached, not a smaller spread
    assert abs(target_sample.std().item() - 0.9975) < 0.005  # std of N(0,1) clamped at +-3


@pytest.mark.parametrize("bound", [0.5, th.tensor([0.5, 2.0])])
def test_clipping_keeps_the_sample_within_b_of_the_mean(bound):
    mean = th.tensor([[0.0, 10.0], [1.0, -1.0]])
    target_sample = th.tensor([[3.0], [0.8]])
    clipped = clip_target_sample(target_sample, mean, bound)
    b = bound if isinstance(bound, th.Tensor) else th.full((2,), bound)
    assert th.all((clipped - mean).abs() <= b + 1e-6)
    # Inside the bound the sample is kept as it is
    assert clipped[1, 0] == pytest.approx(0.8)
    assert clipped[0, 0] == pytest.approx(0.5)
    assert clipped[0, 1] == pytest.approx(10.0 - b[1].item())


@pytest.mark.parametrize("critic_loss", ["dsac-t", "dsac-t-2025"])
@pytest.mark.parametrize("clip_bound", ["adaptive", 10.0])
def test_the_loss_clips_the_sampled_target_at_the_bound_of_sigma_bar_around_the_detached_mean(critic_loss, clip_bound):
    """
    The critic type's loss, not only its parts: the sampled target is clipped to ``mean +- 3 sigma_bar`` (each
    critic's running std, not the sample's own std, which differs here) or ``+- b`` for a fixed bound, around the
    critic's mean without its gradient.
    """
    mean = th.tensor([[1.0, -2.0], [0.5, 3.0], [-1.0, 0.0]])
    std = th.tensor([[0.5, 6.0], [2.0, 0.3], [1.0, 1.5]])  # far from std_bar: both ends of the 2025 weight clamp
    raw = th.log(th.expm1(std))  # softplus(raw) = std
    out = th.stack([mean, raw], dim=-1).requires_grad_(True)
    # The twin with the smaller mean has std 0, so the sampled target is the mean target: 40 or -40, out of the bound
    next_out = th.stack([th.tensor([[20.0, 30.0], [-20.0, -10.0], [20.0, 25.0]]), th.full((3, 2), -30.0)], dim=-1)
    zeros = th.zeros(3, 1)
    target = td_target(zeros, th.tensor([[20.0], [-20.0], [20.0]]), zeros, 1.0, th.tensor(0.0))
    std_bar = th.tensor([0.8, 1.7])
    returns = GaussianReturns(clip_bound=clip_bound, critic_loss=critic_loss)
    loss = returns.loss(out, next_out, target, std_bar)
    loss.backward()

    m, s = mean.clone().requires_grad_(True), std.clone().requires_grad_(True)
    target_mean = th.tensor([[40.0], [-40.0], [40.0]])
    bound = 3.0 * std_bar if clip_bound == "adaptive" else th.full((2,), 10.0)
    target_clipped = th.minimum(th.maximum(target_mean, m.detach() - bound), m.detach() + bound)
    loss_fn = gaussian_critic_loss if critic_loss == "dsac-t" else gaussian_critic_loss_2025
    expected = loss_fn(m, s, target_mean, target_clipped, std_bar)
    expected.backward()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    assert th.allclose(out.grad[..., 0], m.grad, rtol=1e-5, atol=1e-7)
    assert th.allclose(out.grad[..., 1], s.grad * th.sigmoid(raw), rtol=1e-5, atol=1e-7)  # d softplus = sigmoid


def test_running_std_starts_at_the_first_batch_then_follows_its_running_mean():
    std_bar = th.tensor([-1.0, -1.0])
    batch1 = th.tensor([[1.0, 2.0], [3.0, 4.0]])
    std_bar = update_running_std(std_bar, batch1, 0.1)
    assert th.allclose(std_bar, th.tensor([2.0, 3.0]))
    batch2 = th.tensor([[5.0, 0.0], [7.0, 0.0]])
    std_bar = update_running_std(std_bar, batch2, 0.1)
    assert th.allclose(std_bar, th.tensor([0.9 * 2.0 + 0.1 * 6.0, 0.9 * 3.0]))


def test_actor_log_prob_matches_sb3_squashed_gaussian():
    from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

    from sb3_dsac import DSAC

    model = DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[16]), seed=0)
    obs = th.randn(64, 3)
    th.manual_seed(1)
    actions, log_prob = model.actor.action_log_prob(obs)
    mean, log_std, _ = model.actor.get_action_dist_params(obs)
    reference = SquashedDiagGaussianDistribution(1).proba_distribution(mean, log_std)
    th.manual_seed(1)
    expected_actions = reference.sample()
    assert th.allclose(actions, expected_actions)
    assert th.allclose(log_prob, reference.log_prob(expected_actions, reference.gaussian_actions), atol=1e-5)


def test_batched_mlp_equals_separate_mlps_on_the_concatenated_input():
    from sb3_dsac.common.torch_layers import BatchedMLP

    th.manual_seed(0)
    net = BatchedMLP(2, 7, 3, [16, 8], th.nn.ReLU)
    obs, act = th.randn(5, 4), th.randn(5, 3)
    out = net(obs, act)
    assert out.shape == (5, 2, 3)
    x = th.cat([obs, act], dim=1)
    for i in range(2):
        h = x
        layers = [m for m in net.layers if hasattr(m, "weight")]
        for k, layer in enumerate(layers):
            h = h @ layer.weight[i] + layer.bias[i]
            h = th.relu(h) if k < len(layers) - 1 else h
        assert th.allclose(out[:, i], h, atol=1e-6)
    with pytest.raises(ValueError, match="inputs have 4 features in all, the layer expects 7"):
        net(obs)


def test_batched_mlp_gradients_equal_those_of_the_concatenated_input():
    """Weights and both inputs (the first layer takes its row blocks by split, adds the second in place)."""
    from sb3_dsac.common.torch_layers import BatchedMLP

    th.manual_seed(1)
    net = BatchedMLP(2, 7, 3, [16, 8], th.nn.GELU)
    obs, act = th.randn(5, 4, requires_grad=True), th.randn(5, 3, requires_grad=True)
    net(obs, act).square().sum().backward()
    weights = [m.weight.detach().clone().requires_grad_(True) for m in net.layers if hasattr(m, "weight")]
    biases = [m.bias.detach().clone().requires_grad_(True) for m in net.layers if hasattr(m, "weight")]
    obs_ref, act_ref = obs.detach().clone().requires_grad_(True), act.detach().clone().requires_grad_(True)
    h = th.cat([obs_ref, act_ref], dim=1).expand(2, 5, 7)
    for k, (weight, bias) in enumerate(zip(weights, biases, strict=True)):
        h = th.nn.functional.gelu(h @ weight + bias) if k < len(weights) - 1 else h @ weight + bias
    h.square().sum().backward()
    layers = [m for m in net.layers if hasattr(m, "weight")]
    for layer, weight, bias in zip(layers, weights, biases, strict=True):
        assert th.allclose(layer.weight.grad, weight.grad, atol=1e-5) and th.allclose(layer.bias.grad, bias.grad, atol=1e-5)
    assert th.allclose(obs.grad, obs_ref.grad, atol=1e-5) and th.allclose(act.grad, act_ref.grad, atol=1e-5)


@pytest.mark.parametrize(
    ("mean", "std", "target_mean", "target_clipped", "std_bar", "loss", "dmu", "dsigma"),
    [
        # ratio 0.64 / (0.25 + 0.1) = 1.828571; H(-2) = 2; H(1) = 0.5; std term 0.5 (0.25 - 0.5) / 0.6
        (1.0, 0.5, 3.0, 0.0, 0.8, 1.828571 * (2.0 - 0.208333), 1.828571 * -2.0, 1.828571 * -0.25 / 0.6),
        # Huber's linear part (|100| > 50: H = 50 (100 - 25)) and the weight clamped at 10
        (100.0, 0.05, 0.0, 100.0, 2.0, 10 * (3750 + 0.05 * 0.0025 / 0.15), 10 * 50.0, 10 * 0.0025 / 0.15),
        # the weight clamped at 0.1 (0.25 / 9.1 = 0.027); std term 3 (9 - 0.5) / 3.1
        (1.0, 3.0, 3.0, 0.0, 0.5, 0.1 * (2.0 + 3 * 8.5 / 3.1), 0.1 * -2.0, 0.1 * 8.5 / 3.1),
    ],
)
def test_the_2025_loss_equals_hand_computed_values_and_gradients(
    mean, std, target_mean, target_clipped, std_bar, loss, dmu, dsigma
):
    mean_t = th.tensor([[mean]], requires_grad=True)
    std_t = th.tensor([[std]], requires_grad=True)
    value = gaussian_critic_loss_2025(
        mean_t, std_t, th.tensor([[target_mean]]), th.tensor([[target_clipped]]), th.tensor([std_bar])
    )
    value.backward()
    assert value.item() == pytest.approx(loss, rel=1e-5)
    assert mean_t.grad.item() == pytest.approx(dmu, rel=1e-5)
    assert std_t.grad.item() == pytest.approx(dsigma, rel=1e-5)


def test_the_2025_loss_averages_the_batch_and_sums_the_critics():
    mean = th.tensor([[1.0, 100.0], [1.0, 100.0]])
    std = th.tensor([[0.5, 0.05], [0.5, 0.05]])
    both = gaussian_critic_loss_2025(
        mean, std, th.tensor([[3.0], [3.0]]), th.tensor([[0.0, 100.0], [0.0, 100.0]]), th.tensor([0.8, 2.0])
    )
    first = gaussian_critic_loss_2025(mean[:1, :1], std[:1, :1], th.tensor([[3.0]]), th.tensor([[0.0]]), th.tensor([0.8]))
    second = gaussian_critic_loss_2025(mean[:1, 1:], std[:1, 1:], th.tensor([[3.0]]), th.tensor([[100.0]]), th.tensor([2.0]))
    assert both.item() == pytest.approx(first.item() + second.item(), rel=1e-6)


@pytest.mark.parametrize("critic_loss", ["dsac-t", "dsac-t-2025"])
def test_each_critic_loss_trains_the_mean_to_the_terminal_reward(silent_logger, critic_loss):
    from tests.test_dsac import fill_constant_buffer, small_dsac

    model = small_dsac(critic_loss=critic_loss, reward_scale=0.5, gamma=0.0, learning_rate=3e-3, ent_coef=0.1)
    model.set_logger(silent_logger)
    fill_constant_buffer(model, reward=1.0, done=True)
    model.train(gradient_steps=500, batch_size=64)
    obs = th.as_tensor(model.replay_buffer.observations[:256, 0])
    with th.no_grad():
        mean, _ = model.returns.moments(model.critic(obs, th.as_tensor(model.replay_buffer.actions[:256, 0])))
    assert mean.mean().item() == pytest.approx(0.5, abs=0.03)


@pytest.mark.parametrize("critic_loss", ["dsac-t", "dsac-t-2025", None])
def test_the_critic_loss_choice_is_saved_and_loaded(tmp_path, critic_loss):
    from sb3_dsac import DSAC
    from sb3_dsac.common.gaussian import gaussian_critic_loss, gaussian_critic_loss_2025

    chosen = {} if critic_loss is None else dict(critic_loss=critic_loss)
    model = DSAC("MlpPolicy", "Pendulum-v1", tau=0.02, learning_starts=50, policy_kwargs=dict(net_arch=[8]), **chosen)
    expected = critic_loss or "dsac-t-2025"  # the default
    assert model.critic_loss == expected
    model.learn(80)
    model.save(tmp_path / "model.zip")
    # From the path (without its suffix, as SB3 finds it) and from a file object
    for source in (tmp_path / "model", io.BytesIO((tmp_path / "model.zip").read_bytes())):
        loaded = DSAC.load(source)
        assert loaded.critic_loss == expected
        assert loaded.returns.loss_fn is (gaussian_critic_loss_2025 if expected == "dsac-t-2025" else gaussian_critic_loss)
        assert loaded.tau_b is None and loaded.tau == 0.02
    # An argument of load wins over the file's
    assert DSAC.load(tmp_path / "model.zip", critic_loss="dsac-t").returns.loss_fn is gaussian_critic_loss


def learned_return(critic_loss: str, gamma: float, steps: int = 3000, batch: int = 256) -> tuple[float, float]:
    """
    The mean and std one critic learns on a one-state chain with rewards ``1 + N(0, 1)`` and no end, trained as
    DSAC trains it (sampled targets from a Polyak target, ``sigma_bar``, the 3-sigma clips), from free parameters.
    """
    th.manual_seed(0)
    returns = GaussianReturns(critic_loss=critic_loss)
    params = th.nn.Parameter(th.tensor([[0.0, 0.5]]))  # (mu, raw) of one critic
    target = params.detach().clone()
    optimizer = th.optim.Adam([params], lr=1e-2)
    std_bar = th.tensor([-1.0])
    for _ in range(steps):
        out = params.expand(batch, 1, 2)
        std_bar = update_running_std(std_bar, returns.moments(out)[1], tau_b=0.005)
        td = SoftTDTarget(1.0 + th.randn(batch, 1), th.full((batch, 1), gamma), th.zeros(batch, 1))
        loss = returns.loss(out, target.expand(batch, 1, 2), td, std_bar)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        target.lerp_(params.detach(), 0.05)
    mean, std = returns.moments(params.detach())
    return mean.item(), std.item()


def test_the_papers_loss_learns_the_returns_std_and_the_2025_loss_a_damped_one():
    """
    The distributional Bellman fixpoint on a chain whose return has mean 1 / (1 - gamma) and variance
    Var(r) / (1 - gamma^2): the paper's std term settles at sigma^2 = E[(mu - yhat)^2] = Var(r) + gamma^2 c sigma^2
    (c = 0.995, the variance of a standard normal clipped to +-3), the 2025 one below its Huber threshold at half
    that, sigma^2 = Var(r) / (2 - gamma^2 c): a std that tracks one step's noise, not the return's.
    """
    gamma, c = 0.9, 0.995
    mean, std = learned_return("dsac-t", gamma)
    assert mean == pytest.approx(1 / (1 - gamma), rel=0.01)
    assert std == pytest.approx((1 / (1 - gamma**2 * c)) ** 0.5, rel=0.04)  # 2.27; the 3-sigma_bar clip takes ~1 %
    mean, std_2025 = learned_return("dsac-t-2025", gamma)
    assert mean == pytest.approx(1 / (1 - gamma), rel=0.01)
    assert std_2025 == pytest.approx((1 / (2 - gamma**2 * c)) ** 0.5, rel=0.1)  # 0.92; its tighter clip takes ~7 %
    assert std_2025 < 0.45 * std
