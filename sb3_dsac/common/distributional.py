"""
The Gaussian return-distribution formulas of DSAC-T, each written once.

DSAC-T: Duan et al. 2023, "Distributional Soft Actor-Critic with Three Refinements",
https://arxiv.org/abs/2310.05858. Shapes follow the critics: ``(batch, n_critics)`` for
per-critic quantities, ``(batch, 1)`` for quantities shared by the critics.
"""

import torch as th

#: The standard normal noise of a return sample is clipped to this many standard deviations.
SAMPLE_NOISE_CLIP = 3.0
#: ``b = CLIP_BOUND_STDS * sigma_bar`` when the clipping boundary is adaptive.
CLIP_BOUND_STDS = 3.0
#: The ``epsilon`` (DSAC-T's ``bias = 0.1``) that keeps the loss weights finite as sigma -> 0.
LOSS_EPS = 0.1


def sample_returns(mean: th.Tensor, std: th.Tensor) -> th.Tensor:
    """
    One sample ``z = mean + clip(noise, -3, 3) * std`` of each Gaussian return, ``noise ~ N(0, 1)``.

    :param mean: Means of the return distributions
    :param std: Standard deviations, same shape as ``mean``
    :return: Samples, same shape as ``mean``
    """
    noise = th.randn_like(mean).clamp_(-SAMPLE_NOISE_CLIP, SAMPLE_NOISE_CLIP)
    return mean + noise * std


def gaussian_td_targets(
    next_mean: th.Tensor,
    next_std: th.Tensor,
    next_log_prob: th.Tensor,
    rewards: th.Tensor,
    dones: th.Tensor,
    discounts: th.Tensor | float,
    ent_coef: th.Tensor,
) -> tuple[th.Tensor, th.Tensor]:
    """
    The two soft TD targets of DSAC-T from the target critics at ``(s', a')``.

    The twin with the smaller mean is chosen per transition: its mean gives the
    expected-value substitution ``y_q = r + gamma (1 - d) (mu' - alpha log pi(a'|s'))``
    and a sample ``z'`` of its distribution gives ``y_z = r + gamma (1 - d) (z' - alpha log pi(a'|s'))``.

    :param next_mean: Target critics' means at the next state, ``(batch, n_critics)``
    :param next_std: Target critics' standard deviations, ``(batch, n_critics)``
    :param next_log_prob: ``log pi(a'|s')``, ``(batch, 1)``
    :param rewards: Rewards, already multiplied by the reward scale, ``(batch, 1)``
    :param dones: Terminal flags (1 for a true termination), ``(batch, 1)``
    :param discounts: ``gamma`` or the per-transition discounts of an n-step buffer, ``(batch, 1)``
    :param ent_coef: The entropy coefficient alpha (no gradient)
    :return: ``(y_q, y_z)``, each ``(batch, 1)``
    """
    min_mean, min_idx = next_mean.min(dim=1, keepdim=True)
    sample = sample_returns(min_mean, next_std.gather(1, min_idx))
    not_done_discount = (1.0 - dones) * discounts
    entropy_term = ent_coef * next_log_prob
    target_mean = rewards + not_done_discount * (min_mean - entropy_term)
    target_sample = rewards + not_done_discount * (sample - entropy_term)
    return target_mean, target_sample


def clip_target_sample(target_sample: th.Tensor, mean: th.Tensor, bound: th.Tensor | float) -> th.Tensor:
    """
    The clipped sampled target ``yhat_i = mu_i + clip(y_z - mu_i, -b_i, b_i)``.

    :param target_sample: ``y_z``, ``(batch, 1)``
    :param mean: The online critics' means, detached, ``(batch, n_critics)``
    :param bound: The clipping boundary ``b``, a float or one value per critic ``(n_critics,)``
    :return: ``(batch, n_critics)``
    """
    if isinstance(bound, th.Tensor):
        return mean + th.maximum(th.minimum(target_sample - mean, bound), -bound)
    return mean + (target_sample - mean).clamp(-bound, bound)


def update_running_std(std_bar: th.Tensor, std: th.Tensor, tau_b: float) -> th.Tensor:
    """
    ``sigma_bar_i <- (1 - tau_b) sigma_bar_i + tau_b mean_batch(sigma_i)``; a negative ``sigma_bar``
    means "not yet initialised" and takes the first batch mean, as DSAC-T does.

    :param std_bar: Running mean per critic, ``(n_critics,)``
    :param std: The online critics' standard deviations, ``(batch, n_critics)``
    :param tau_b: Smoothing coefficient in (0, 1]
    :return: The new running mean, ``(n_critics,)``
    """
    batch_mean = std.detach().mean(dim=0)
    return th.where(std_bar < 0, batch_mean, th.lerp(std_bar, batch_mean, tau_b))


def gaussian_critic_loss(
    mean: th.Tensor,
    std: th.Tensor,
    target_mean: th.Tensor,
    target_clipped: th.Tensor,
    std_bar: th.Tensor,
    eps: float = LOSS_EPS,
) -> th.Tensor:
    """
    DSAC-T's variance-weighted critic loss, summed over the critics.

    With ``sd = stopgrad(sigma_i)`` and ``w_i = sigma_bar_i^2 + eps``::

        L_i = w_i * mean[ -(y_q - mu_i) mu_i / (sd^2 + eps)
                          - ((stopgrad(mu_i) - yhat_i)^2 - sd^2) sigma_i / (sd^3 + eps) ]

    so that ``dL/dmu = w (mu - y_q) / (sigma^2 + eps)`` and
    ``dL/dsigma = w (sigma^2 - (mu - yhat)^2) / (sigma^3 + eps)`` per sample (divided by the batch size).

    :param mean: Online critics' means, ``(batch, n_critics)``
    :param std: Online critics' standard deviations, ``(batch, n_critics)``
    :param target_mean: ``y_q``, ``(batch, 1)``
    :param target_clipped: ``yhat``, ``(batch, n_critics)``
    :param std_bar: Running mean of each critic's standard deviation, ``(n_critics,)``
    :param eps: The stabilising ``epsilon``
    :return: Scalar loss
    """
    sd = std.detach()
    mean_d = mean.detach()
    mean_term = -(target_mean - mean_d) / (sd.square() + eps) * mean
    std_term = -((mean_d - target_clipped).square() - sd.square()) / (sd.pow(3) + eps) * std
    per_critic = (mean_term + std_term).mean(dim=0)
    return ((std_bar.square() + eps) * per_critic).sum()
