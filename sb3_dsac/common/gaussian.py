"""
The Gaussian critic of DSAC-T: its formulas, each written once, and its :class:`GaussianReturns` type.

DSAC-T: Duan et al. 2023, "Distributional Soft Actor-Critic with Three Refinements",
https://arxiv.org/abs/2310.05858; the loss forms follow the authors' code (DSAC-v2 ``dsac_v2.py``).
Shapes follow the critics: ``(batch, n_critics)`` for per-critic quantities, ``(batch, 1)`` for
quantities shared by the critics.
"""

from typing import ClassVar

import torch as th
from torch.nn import functional as F

from sb3_dsac.common.distribution import ReturnDistribution, SoftTDTarget
from sb3_dsac.common.risk import RiskMeasure

#: The standard normal noise of a return sample is clipped to this many standard deviations.
SAMPLE_NOISE_CLIP = 3.0
#: ``b = CLIP_BOUND_STDS * sigma_bar`` when the clipping boundary is adaptive.
CLIP_BOUND_STDS = 3.0
#: The ``epsilon`` (DSAC-T's ``bias = 0.1``) that keeps the loss weights finite as sigma -> 0.
LOSS_EPS = 0.1
#: The 2025 loss: Huber threshold of its mean and std terms, and the clamp of its weight.
HUBER_DELTA = 50.0
WEIGHT_CLAMP = (0.1, 10.0)
#: The critic losses :class:`GaussianReturns` offers.
CRITIC_LOSSES = ("dsac-t", "dsac-t-2025")
#: The default critic loss (DSAC's and :class:`GaussianReturns`')
DEFAULT_CRITIC_LOSS = "dsac-t-2025"
#: The default before it: what the Gaussian critics of files that name no loss (0.1.0's) trained with
LEGACY_CRITIC_LOSS = "dsac-t"


def sample_returns(mean: th.Tensor, std: th.Tensor) -> th.Tensor:
    """
    One sample ``z = mean + clip(noise, -3, 3) * std`` of each Gaussian return, ``noise ~ N(0, 1)``.

    :param mean: Means of the return distributions
    :param std: Standard deviations, same shape as ``mean``
    :return: Samples, same shape as ``mean``
    """
    noise = th.randn_like(mean).clamp_(-SAMPLE_NOISE_CLIP, SAMPLE_NOISE_CLIP)
    return mean + noise * std


def gaussian_td_targets(next_mean: th.Tensor, next_std: th.Tensor, target: SoftTDTarget) -> tuple[th.Tensor, th.Tensor]:
    """
    The two soft TD targets of DSAC-T from the target critics at ``(s', a')``.

    The twin with the smaller mean is chosen per transition: its mean gives the
    expected-value substitution ``y_q = r + gamma (1 - d) (mu' - alpha log pi(a'|s'))``
    and a sample ``z'`` of its distribution gives ``y_z = r + gamma (1 - d) (z' - alpha log pi(a'|s'))``.

    :param next_mean: Target critics' means at the next state, ``(batch, n_critics)``
    :param next_std: Target critics' standard deviations, ``(batch, n_critics)``
    :param target: The shared parts of the soft TD target
    :return: ``(y_q, y_z)``, each ``(batch, 1)``
    """
    min_mean, min_idx = next_mean.min(dim=1, keepdim=True)
    sample = sample_returns(min_mean, next_std.gather(1, min_idx))
    return target.of(min_mean), target.of(sample)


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


def huber(x: th.Tensor, delta: float = HUBER_DELTA) -> th.Tensor:
    """``0.5 x^2`` for ``|x| < delta``, else ``delta (|x| - delta / 2)`` (``torch.nn.functional.huber_loss``)."""
    return F.huber_loss(x, th.zeros_like(x), reduction="none", delta=delta)


def gaussian_critic_loss_2025(
    mean: th.Tensor,
    std: th.Tensor,
    target_mean: th.Tensor,
    target_clipped: th.Tensor,
    std_bar: th.Tensor,
    eps: float = LOSS_EPS,
    delta: float = HUBER_DELTA,
) -> th.Tensor:
    """
    The July-2025 revision of DSAC-T's critic loss (DSAC-v2 ``dsac_v2.py``, "for complex tasks"),
    summed over the critics.

    With ``sd = stopgrad(sigma_i)``, ``r_i = clamp(sigma_bar_i^2 / (sd^2 + eps), 0.1, 10)`` per
    sample and ``H`` the Huber function of threshold ``delta``::

        L_i = mean[ r_i * ( H(mu_i - y_q) + sigma_i (sd^2 - H(stopgrad(mu_i) - yhat_i)) / (sd + eps) ) ]

    so that ``dL/dmu = r clamp(mu - y_q, -delta, delta)`` and
    ``dL/dsigma = r (sigma^2 - H(mu - yhat)) / (sigma + eps)`` per sample (divided by the batch size).
    Below ``delta`` the std term settles where ``sigma^2 = E[(mu - yhat)^2] / 2``, half the paper's loss's
    fixpoint: on a chain of i.i.d. rewards ``sigma^2 = Var(r) / (2 - gamma^2)`` instead of the return's
    ``Var(r) / (1 - gamma^2)``, a std 7x smaller at ``gamma = 0.99`` (docs: "What one update computes").

    :param mean: Online critics' means, ``(batch, n_critics)``
    :param std: Online critics' standard deviations, ``(batch, n_critics)``
    :param target_mean: ``y_q``, ``(batch, 1)``
    :param target_clipped: ``yhat``, ``(batch, n_critics)``
    :param std_bar: Running mean of each critic's standard deviation, ``(n_critics,)``
    :param eps: The stabilising ``epsilon``
    :param delta: Huber threshold
    :return: Scalar loss
    """
    sd = std.detach()
    ratio = (std_bar.square() / (sd.square() + eps)).clamp(*WEIGHT_CLAMP)
    mean_term = huber(mean - target_mean, delta)
    std_term = std * (sd.square() - huber(mean.detach() - target_clipped, delta)) / (sd + eps)
    return (ratio * (mean_term + std_term)).mean(dim=0).sum()


class GaussianReturns(ReturnDistribution):
    """
    DSAC-T's critic type: each critic outputs ``(mu, raw)``, ``sigma = softplus(raw)`` (DSAC-T's
    reference), and is trained against the expected-value and the clipped sampled targets.

    :param clip_bound: Clipping boundary b of the sampled target: ``"adaptive"``
        (``b_i = 3 sigma_bar_i``, DSAC-T) or a float (fixed, the older DSAC's ``b = 10``)
    :param critic_loss: ``"dsac-t-2025"`` (:func:`gaussian_critic_loss_2025`, the default) or ``"dsac-t"``
        (:func:`gaussian_critic_loss`, the loss of the DSAC-T paper and of the reference code before July 2025)
    """

    options: ClassVar[tuple[str, ...]] = ("clip_bound", "critic_loss")

    def __init__(self, clip_bound: str | float = "adaptive", critic_loss: str = DEFAULT_CRITIC_LOSS) -> None:
        if critic_loss not in CRITIC_LOSSES:
            raise ValueError(f"critic_loss must be one of {CRITIC_LOSSES} with the Gaussian critic, got {critic_loss!r}")
        self.clip_bound = clip_bound
        self.loss_fn = gaussian_critic_loss if critic_loss == "dsac-t" else gaussian_critic_loss_2025

    @staticmethod
    def output_dim(n_quantiles: int) -> int:
        return 2

    def moments(self, out: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return out[..., 0], F.softplus(out[..., 1])

    def loss(self, out: th.Tensor, next_out: th.Tensor, target: SoftTDTarget, std_bar: th.Tensor) -> th.Tensor:
        mean, std = self.moments(out)
        with th.no_grad():
            target_mean, target_sample = gaussian_td_targets(*self.moments(next_out), target)
            bound = CLIP_BOUND_STDS * std_bar if self.clip_bound == "adaptive" else float(self.clip_bound)
            target_clipped = clip_target_sample(target_sample, mean.detach(), bound)
        return self.loss_fn(mean, std, target_mean, target_clipped, std_bar)

    def risk_value(self, out: th.Tensor, risk: RiskMeasure) -> th.Tensor:
        """Every measure in closed form for a Gaussian: ``mu + c sigma`` (:attr:`RiskMeasure.std_coefficient`)."""
        if risk.kind == "neutral":
            return out[..., 0]
        mean, std = self.moments(out)
        return mean + risk.std_coefficient * std
